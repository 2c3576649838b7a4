"""Motion augmentation (totalcap.sim.studio.augment): mirror (an exact involution, left and right
swapped), time warp (a monotone map, the frame rate kept, slerp between source frames), splice
(root aligned in position and heading, the second motion's pose after the blend), joint
perturbation inside the limits, and augment_clip's seeded variants."""
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.topology import default_skeleton
from totalcap.sim.studio import augment as A
from totalcap.sim.studio.augment import _excess
from totalcap.sim.studio.joint_limits import JOINT_LIMITS
from totalcap.sim.studio.motions import library


@pytest.fixture(scope="module")
def lib():
    return library(11, 6.0, names=["walking1", "acting2", "rom1"])


def _yaw_motion(T=121, rate=1.0, fps=60.0):
    """The default skeleton turning about Z at ``rate`` rad/s, walking 1 m/s along +X: an analytic oracle."""
    sk = default_skeleton(1.75)
    t = np.arange(T) / fps
    q = np.tile([1.0, 0, 0, 0], (T, sk.num_joints, 1))
    q[:, 0] = cv.axis_angle_to_quat(np.array([0.0, 0, 1]), rate * t)
    root = np.stack([t, np.zeros(T), np.full(T, 0.98)], -1)
    return Motion(sk, root, q, fps, "yaw")


def test_mirror_twice_is_the_identity_and_swaps_the_feet(lib):
    w = lib["walking1"]
    back = A.mirror(A.mirror(w))
    np.testing.assert_allclose(back.local_quat, w.local_quat, atol=1e-12)
    np.testing.assert_allclose(back.root_pos, w.root_pos, atol=1e-12)
    m = A.mirror(w)
    p, _ = w.fk()
    pm, _ = m.fk()
    i = w.skeleton.index
    refl = np.array([1.0, -1.0, 1.0])
    # the mirrored walk's left foot walks the reflected path of the original right foot
    for a, b in (("LeftFoot", "RightFoot"), ("RightToe_End", "LeftToe_End"), ("LeftHand", "RightHand")):
        np.testing.assert_allclose(pm[:, i(a)], p[:, i(b)] * refl, atol=1e-9)
    assert m.meta["augmentation"][-1] == {"op": "mirror", "skeleton_asymmetry_m": 0.0}
    for j in JOINT_LIMITS:                  # the limit boxes are mirror images
        assert _excess(m.local_quat[:, i(j)], j).max() <= _excess(w.local_quat[:, i(A.mirror_name(j))],
                                                                    A.mirror_name(j)).max() + 1e-9


def test_time_warp_is_monotone_and_slerps_the_source():
    src = _yaw_motion()
    out = A.time_warp(src, np.random.default_rng(3), range=(0.8, 1.25))
    op = out.meta["augmentation"][-1]
    assert out.fps == src.fps and 0.8 - 1e-9 <= op["rate_min"] <= op["rate_max"] <= 1.25 + 1e-9
    assert src.duration / 1.25 - 2 / 60 <= out.duration <= src.duration / 0.8
    # oracle: the yaw is the source time (rate 1 rad/s) and the root x too (1 m/s); both rise monotonically
    yaw = np.unwrap(A.heading(out.local_quat[:, 0]))
    np.testing.assert_allclose(yaw, out.root_pos[:, 0], atol=1e-4)     # slerp on a uniform turn is exact
    step = np.diff(yaw) * out.fps
    assert step.min() >= 0.8 - 1e-3 and step.max() <= 1.25 + 1e-3
    # smooth: the rate changes slowly (PCHIP between keyframes 0.8-2 s apart)
    assert np.abs(np.diff(step)).max() < 0.013       # measured 0.006
    again = A.time_warp(src, np.random.default_rng(3))
    np.testing.assert_array_equal(again.local_quat, out.local_quat)


def test_splice_aligns_the_root_and_blends(lib):
    a, b = lib["walking1"], lib["acting2"]
    out = A.splice(a, b, np.random.default_rng(5), blend_s=0.3)
    op = out.meta["augmentation"][-1]
    i0, j0, nb = op["cut_frame"], op["second_start_frame"], op["blend_frames"]
    assert nb == 18 and out.num_frames == i0 + nb + (b.num_frames - j0 - nb)
    np.testing.assert_array_equal(out.local_quat[:i0], a.local_quat[:i0])
    # after the blend: b's pose, its root turned by the heading difference about the join
    turn = op["heading_turn_rad"]
    Rz = cv.quat_to_mat(cv.axis_angle_to_quat(np.array([0.0, 0, 1]), np.array(turn)))
    k = i0 + nb + 10
    np.testing.assert_allclose(cv.quat_angle(out.local_quat[k, 1:], b.local_quat[j0 + nb + 10, 1:]), 0, atol=1e-9)
    exp = Rz @ (b.root_pos[j0 + nb + 10] - b.root_pos[j0] * [1, 1, 0]) + a.root_pos[i0] * [1, 1, 0]
    np.testing.assert_allclose(out.root_pos[k], exp, atol=1e-9)
    h_a, h_b = A.heading(a.local_quat[i0, 0]), A.heading(b.local_quat[j0, 0]) + turn
    assert abs((h_a - h_b + np.pi) % (2 * np.pi) - np.pi) < 1e-9
    # no jump at the join: the root moves no faster than in either motion, rotations turn smoothly
    v = np.linalg.norm(np.diff(out.root_pos, axis=0), axis=1)
    vmax = max(np.linalg.norm(np.diff(m.root_pos, axis=0), axis=1).max() for m in (a, b))
    assert v[i0 - 2:i0 + nb + 2].max() <= vmax * 1.5 + 1e-3
    w = cv.quat_angle(out.local_quat[1:], out.local_quat[:-1]) * out.fps
    assert w[i0 - 2:i0 + nb + 2].max() < 8.5        # measured 4.2 rad/s
    with pytest.raises(ValueError, match="same skeleton"):
        A.splice(a, Motion(default_skeleton(1.6), b.root_pos, b.local_quat, 60.0), np.random.default_rng(0))


def test_perturb_joints_stays_inside_the_limits(lib):
    for name in ("rom1", "acting2"):         # rom1 goes out near its limits
        m = lib[name]
        out = A.perturb_joints(m, np.random.default_rng(2), sigma_deg=6.0)
        i = m.skeleton.index
        for j in JOINT_LIMITS:
            assert _excess(out.local_quat[:, i(j)], j).max() <= 1e-6, (name, j)
        np.testing.assert_array_equal(out.root_pos, m.root_pos)
        np.testing.assert_array_equal(out.local_quat[:, 0], m.local_quat[:, 0])
        d = np.rad2deg(cv.quat_angle(out.local_quat[:, i("LeftArm")], m.local_quat[:, i("LeftArm")]))
        assert 3.5 < d.mean() < 16.0, d.mean()      # measured 7.2-8.2 deg
        # smooth: the offset's angular speed stays small (σ 0.4 s)
        off = cv.quat_mul(cv.quat_conj(m.local_quat[:, i("Neck")]), out.local_quat[:, i("Neck")])
        assert (cv.quat_angle(off[1:], off[:-1]) * 60).max() < 1.1     # measured 0.55 rad/s
        assert set(out.meta["augmentation"][-1]["mean_scale"]) == set(JOINT_LIMITS)


def test_perturb_joints_outside_the_box_adds_at_most_the_slack():
    m = _yaw_motion(T=90)
    q = m.local_quat.copy()
    j = m.skeleton.index("RightLeg")
    q[:, j] = cv.euler_to_quat(np.array([-0.1, 0.0, 0.0]), "yxz")      # knee hyperextended 0.1 rad
    m = Motion(m.skeleton, m.root_pos, q, m.fps)
    out = A.perturb_joints(m, np.random.default_rng(0), sigma_deg=4.0, joints=["RightLeg"])
    assert _excess(out.local_quat[:, j], "RightLeg").max() <= 0.1 + 0.5 * np.deg2rad(4.0) + 1e-6


def test_augment_clip_variants_are_seeded(lib):
    w = lib["walking1"]
    v3 = list(A.augment_clip(w, np.random.default_rng(9), 3, others=[lib["acting2"]], p_splice=0.5))
    v2 = list(A.augment_clip(w, np.random.default_rng(9), 2, others=[lib["acting2"]], p_splice=0.5))
    assert [v.name for v in v3] == ["walking1_aug1", "walking1_aug2", "walking1_aug3"]
    for a, b in zip(v2, v3):                 # variant k does not depend on how many follow it
        np.testing.assert_array_equal(a.local_quat, b.local_quat)
    for v in v3:
        ops = [o["op"] for o in v.meta["augmentation"]]
        assert "time_warp" in ops and v.fps == 60.0
    assert not np.allclose(v3[0].root_pos[:100], v3[1].root_pos[:100])


def test_augment_clip_plants_the_feet_with_a_humanoid():
    from totalcap.sim.studio.humanoid import compile_humanoid

    h = compile_humanoid()
    m = library(2, 3.0, h.skeleton, names=["walking2"])["walking2"]
    (v,) = A.augment_clip(m, np.random.default_rng(1), 1, humanoid=h)
    assert "ground_contact" in v.meta and v.meta["augmentation"]
