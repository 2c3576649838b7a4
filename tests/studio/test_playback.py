"""Kinematic playback against the skeleton FK, analytic trajectories and MuJoCo's sensors."""
import mujoco
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.playback import (
    body_positions,
    differentiate_qpos,
    foot_points,
    foot_skate,
    ground_penetration,
    iter_playback,
    kinematic_trajectory,
    motion_to_qpos,
)
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.core.topology import TC_SENSORS

G = np.array([0.0, 0.0, 9.81])


@pytest.fixture(scope="module")
def hum():
    return compile_humanoid(floor=True)


def smooth_motion(skel: Skeleton, rng, seconds=2.0, fps=60.0, amp=0.5) -> Motion:
    """Random smooth motion: sums of sinusoids on every joint's rotation vector and the root."""
    t = np.arange(int(round(seconds * fps))) / fps
    J = skel.num_joints
    rv = np.zeros((len(t), J, 3))
    for k in range(3):
        a = rng.normal(0, amp / 2, (J, 3))
        w = rng.uniform(0.3, 1.5, (J, 3)) * 2 * np.pi
        ph = rng.uniform(0, 2 * np.pi, (J, 3))
        rv += a * np.sin(w * t[:, None, None] + ph)
    rv[:, 0] += np.stack([0 * t, 0 * t, 1.2 * t], 1)          # turning about z: large root rotations
    root = np.stack([0.8 * t, 0.3 * np.sin(1.3 * t), 1.0 + 0.05 * np.sin(4 * t)], 1)
    return Motion(skel, root, cv.rotvec_to_quat(rv), fps, "smooth")


@pytest.mark.parametrize("shape", ["default", "petite_slim", "tall_slim"])
def test_mujoco_kinematics_equals_skeleton_fk(shape):
    """Oracle: MuJoCo's xpos (bodies) and site_xpos (end sites) = totalcap.sim.core.skeleton FK, < 1 mm (in fact ~1e-12)."""
    h = compile_humanoid(SUBJECT_SHAPES[shape], floor=False)
    sk = h.skeleton
    mo = smooth_motion(sk, np.random.default_rng(1))
    pos, gq = mo.fk()
    qpos = motion_to_qpos(h, mo)
    d = mujoco.MjData(h.model)
    err = 0.0
    for i in range(mo.num_frames):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(h.model, d)
        x = body_positions(h, d)
        err = max(err, np.abs(x - pos[i, [sk.index(n) for n in h.joint_names]]).max())
        for e in sk.end_sites:
            err = max(err, np.abs(d.site_xpos[h.model.site(e).id] - pos[i, sk.index(e)]).max())
        for n in h.joint_names:
            assert cv.quat_angle(d.xquat[h.body_ids[n]], gq[i, sk.index(n)]) < 1e-9
    assert err < 1e-9


def test_extra_joints_ignored_and_missing_joint_rejected(hum):
    sk = hum.skeleton
    # a source skeleton with an extra joint (a finger under LeftHand) and joints in another order
    names = list(sk.names) + ["LeftFinger"]
    parents = list(sk.parents) + [sk.index("LeftHand")]
    offsets = np.vstack([sk.offsets, [[0, 0.05, 0]]])
    big = Skeleton(tuple(names), np.array(parents), offsets, sk.end_sites)
    mo = smooth_motion(big, np.random.default_rng(2), seconds=0.5)
    small = Motion(sk, mo.root_pos, mo.local_quat[:, :-1], mo.fps)
    np.testing.assert_array_equal(motion_to_qpos(hum, mo), motion_to_qpos(hum, small))
    no_foot = sk.subset([n for n in sk.names if n not in ("LeftFoot", "LeftToe_End")])
    bad = Motion(no_foot, mo.root_pos, mo.local_quat[:, :no_foot.num_joints], mo.fps)
    with pytest.raises(ValueError, match="LeftFoot"):
        motion_to_qpos(hum, bad)


def _root_only_motion(sk, root_pos, root_quat, fps):
    T = len(root_pos)
    lq = np.tile([1.0, 0, 0, 0], (T, sk.num_joints, 1))
    lq[:, 0] = root_quat
    return Motion(sk, root_pos, lq, fps)


def test_static_pose_accelerometer_reads_gravity(hum):
    """At rest the accelerometer reads +9.81 m/s² along the site's world-up axis; gyro 0."""
    sk = hum.skeleton
    mo = smooth_motion(sk, np.random.default_rng(4))
    static = Motion(sk, np.repeat(mo.root_pos[:1], 5, 0), np.repeat(mo.local_quat[17:18], 5, 0), mo.fps)
    for i, d in iter_playback(hum, static):
        for s in TC_SENSORS:
            R = d.site_xmat[hum.site_ids[s]].reshape(3, 3)
            np.testing.assert_allclose(hum.sensor(d, s, "acc"), R.T @ G, atol=1e-9)
            np.testing.assert_allclose(hum.sensor(d, s, "gyro"), 0.0, atol=1e-12)
            assert np.linalg.norm(hum.sensor(d, s, "acc")) == pytest.approx(9.81, abs=1e-9)


def test_constant_rate_root_rotation_gyro(hum):
    """Root spinning at a constant rate about a tilted axis while translating with constant
    acceleration: gyro = Rᵀ ω in every sensor; root qacc = the analytic acceleration."""
    sk = hum.skeleton
    fps = 60.0
    t = np.arange(90) / fps
    w = np.array([0.4, -0.7, 2.5])                      # rad/s, world frame
    q0 = cv.rotvec_to_quat(np.array([0.2, 0.1, -0.3]))
    quat = cv.quat_mul(cv.rotvec_to_quat(w * t[:, None]), q0)
    acc = np.array([0.5, -0.2, 0.3])
    root = np.array([0.0, 0.0, 1.0]) + 0.5 * acc * t[:, None] ** 2
    mo = _root_only_motion(sk, root, quat, fps)
    qpos, qvel, qacc = kinematic_trajectory(hum, mo)
    np.testing.assert_allclose(qacc[:, :3], np.tile(acc, (len(t), 1)), atol=1e-9)
    R_root = cv.quat_to_mat(quat)
    np.testing.assert_allclose(qvel[:, 3:6], np.einsum("tji,j->ti", R_root, w), atol=1e-9)   # body-frame rate
    np.testing.assert_allclose(qacc[:, 3:6], 0.0, atol=1e-7)
    for i, d in iter_playback(hum, mo):
        for s in TC_SENSORS:
            R = d.site_xmat[hum.site_ids[s]].reshape(3, 3)
            np.testing.assert_allclose(hum.sensor(d, s, "gyro"), R.T @ w, atol=1e-9)


def test_accelerometer_matches_site_trajectory(hum):
    """Oracle: MuJoCo's accelerometer = Rᵀ (p̈ + g) with p̈ the second difference of the
    site's world position sampled 50x finer (tolerance 0.1 m/s²: the finite-difference
    error of 120 fps playback on this motion, measured 0.024 m/s²)."""
    sk = hum.skeleton
    rng = np.random.default_rng(5)
    fine = smooth_motion(sk, rng, seconds=1.0, fps=6000.0, amp=0.3)
    coarse = Motion(sk, fine.root_pos[::50], fine.local_quat[::50], 120.0)
    d = mujoco.MjData(hum.model)
    qpos_f = motion_to_qpos(hum, fine)
    sites = [hum.site_ids[s] for s in TC_SENSORS]
    def site_pos(k):
        d.qpos[:] = qpos_f[k]
        mujoco.mj_kinematics(hum.model, d)
        return d.site_xpos[sites].copy()
    dt = 1.0 / 6000.0
    errs, rng_sig = [], []
    d2 = mujoco.MjData(hum.model)
    for i, dd in iter_playback(hum, coarse, d2):
        if i in (0, coarse.num_frames - 1):
            continue
        k = 50 * i
        pdd = (site_pos(k + 1) - 2 * site_pos(k) + site_pos(k - 1)) / dt**2
        for n, s in enumerate(TC_SENSORS):
            R = dd.site_xmat[sites[n]].reshape(3, 3)
            expect = R.T @ (pdd[n] + G)
            got = hum.sensor(dd, s, "acc")
            errs.append(np.abs(got - expect).max())
            rng_sig.append(np.abs(expect).max())
    assert max(rng_sig) > 20.0                     # a demanding motion (measured 43 m/s²) ...
    assert max(errs) < 0.05, (max(errs), max(rng_sig))  # ... read within 0.05 m/s² (measured 0.024)


def test_free_fall_without_inverse(hum):
    """Documents why playback needs mj_inverse: mj_forward on qpos alone reads free fall."""
    d = mujoco.MjData(hum.model)
    d.qpos[2] += 0.5                        # in the air: no floor contact
    mujoco.mj_forward(hum.model, d)
    assert np.linalg.norm(hum.sensor(d, "Pelvis", "acc")) < 1e-6
    _, d2 = next(iter_playback(hum, _root_only_motion(hum.skeleton, np.array([[0, 0, 1.0]] * 3),
                                                      np.array([[1.0, 0, 0, 0]] * 3), 60.0)))
    assert np.linalg.norm(hum.sensor(d2, "Pelvis", "acc")) == pytest.approx(9.81)


def test_quaternion_sign_and_end_differences(hum):
    sk = hum.skeleton
    mo = smooth_motion(sk, np.random.default_rng(6), seconds=1.0)
    flipped = mo.local_quat.copy()
    flipped[1::2] *= -1.0                                   # q and -q are the same rotation
    mo2 = Motion(sk, mo.root_pos, flipped, mo.fps)
    _, v1, a1 = kinematic_trajectory(hum, mo)
    _, v2, a2 = kinematic_trajectory(hum, mo2)
    np.testing.assert_allclose(v1, v2, atol=1e-9)
    np.testing.assert_allclose(a1, a2, atol=1e-6)
    # one-sided differences at the ends are second order: on a quadratic root path they are exact
    t = np.arange(5) / 60.0
    root = np.stack([t**2, -3 * t, 0 * t + 1], 1)
    qp = motion_to_qpos(hum, _root_only_motion(sk, root, np.tile([1.0, 0, 0, 0], (5, 1)), 60.0))
    v, a = differentiate_qpos(hum.model, qp, 1 / 60.0)
    np.testing.assert_allclose(v[:, 0], 2 * t, atol=1e-9)
    np.testing.assert_allclose(v[:, 1], -3.0, atol=1e-9)
    np.testing.assert_allclose(a[:, 0], 2.0, atol=1e-7)
    v, a = differentiate_qpos(hum.model, qp[:1], 1 / 60.0)
    assert not v.any() and not a.any()
    v, a = differentiate_qpos(hum.model, qp[:2], 1 / 60.0)
    np.testing.assert_allclose(v[:, 0], 1 / 60.0, atol=1e-9)


def test_ground_penetration(hum):
    sk = hum.skeleton
    rest = _root_only_motion(sk, np.repeat(sk.offsets[:1], 2, 0), np.tile([1.0, 0, 0, 0], (2, 1)), 60.0)
    _, d = next(iter_playback(hum, rest))
    assert ground_penetration(hum, d) < 1e-3          # mm; the foot mesh is float32
    sunk = _root_only_motion(sk, np.repeat(sk.offsets[:1] - [0, 0, 0.05], 2, 0), np.tile([1.0, 0, 0, 0], (2, 1)), 60.0)
    _, d = next(iter_playback(hum, sunk))
    assert ground_penetration(hum, d) == pytest.approx(50.0, abs=1e-3)
    # lying face down at 5 cm: the trunk, not the feet, is lowest; tilted boxes use their corners
    q = cv.rotvec_to_quat(np.array([0, np.pi / 2, 0]))
    lying = _root_only_motion(sk, np.array([[0, 0, 0.05]] * 2), np.tile(q, (2, 1)), 60.0)
    _, d = next(iter_playback(hum, lying))
    # brute-force oracle: sample points on every geom surface via its lowest-z formula's extremes
    low = _sampled_lowest(hum, d)
    assert ground_penetration(hum, d) == pytest.approx(max(0.0, -low) * 1000, abs=0.5)
    assert ground_penetration(hum, d) > 10.0
    # heel and toe points at rest lie on the floor, toe forward of heel
    fp = foot_points(hum, next(iter_playback(hum, rest))[1])
    np.testing.assert_allclose(fp[:, 2], 0.0, atol=1e-9)
    assert fp[1, 0] > fp[0, 0] and fp[0, 1] > 0 > fp[2, 1]


def _sampled_lowest(h, d, n=40):
    m = h.model
    u = np.random.default_rng(0).normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    low = np.inf
    for g in h.body_geom_ids:
        c, R, s, t = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g], m.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            pts = np.concatenate([u * s[0] + [0, 0, z] for z in np.linspace(-s[1], s[1], n)])
        elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            pts = u * s
        elif t == mujoco.mjtGeom.mjGEOM_MESH:
            a, k = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
            pts = m.mesh_vert[a:a + k]
        else:
            pts = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * s
        low = min(low, (pts @ R.T + c)[:, 2].min())
    return low


def test_foot_skate_analytic():
    fps = 60.0
    T = 60
    p = np.zeros((T, 2, 3))
    # point 0: planted for frames 0..29 sliding 0.1 m/s, then lifted; point 1: planted, still
    p[:30, 0, 0] = 0.1 * np.arange(30) / fps
    p[30:, 0, 0] = p[29, 0, 0]
    p[30:, 0, 2] = 0.2
    p[:, 1, 1] = 0.3
    skate = foot_skate(p, fps)
    # phases: point 0 frames 0..28 (frame 29 has a large vertical speed from the lift), point 1 all frames
    expect = (0.1 * 28 / fps * 1000 + 0.0) / 2
    assert skate == pytest.approx(expect, rel=1e-9)
    assert foot_skate(p + [0, 0, 1.0], fps) == 0.0        # never in contact
    with pytest.raises(ValueError):
        foot_skate(np.zeros((10, 3)), fps)
