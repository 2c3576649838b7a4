"""The procedural motion library (totalcap.sim.studio.motions): determinism, the T-pose start, walking that looks like
walking (alternating feet, arm swing, forward knees, planted feet, pelvis bob), joint limits and
self-collisions for every generator, on skeletons of several sizes; the ``motions`` command."""
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.joint_limits import JOINT_LIMITS, limits_array
from totalcap.sim.studio.motions import library, random_smooth, range_of_motion
from totalcap.sim.studio.motions import acting
from totalcap.sim.studio.motions import walking
from totalcap.sim.studio.motions._common import body_of, joint_angles, leg_gap, min_leg_gap, torso_penetration
from totalcap.sim.core.topology import default_skeleton

LIMIT_TOL = 1e-6        # rad: generators draw inside the boxes; only round-off may poke out
GENS = {"walking": walking, "rom": range_of_motion, "freestyle": random_smooth, "acting": acting}


def _contacts(m):
    """Per foot ``(T, 2, 3)``: toe tip and heel (ankle lowered by its rest height), as in totalcap.sim.studio.retarget."""
    pos, _ = m.fk()
    sk = m.skeleton
    rest = sk.rest_positions()
    out = {}
    for s in ("Left", "Right"):
        f, t = sk.index(f"{s}Foot"), sk.index(f"{s}Toe_End")
        ah = rest[f, 2] - rest[t, 2]
        out[s] = np.stack([pos[:, t], pos[:, f] - [0, 0, ah]], 1)
    return out


def _check_body(m, name):
    sk = m.skeleton
    body = body_of(sk)
    for j in JOINT_LIMITS:
        e = joint_angles(m.local_quat[:, sk.index(j)], j)
        b = limits_array(j)
        assert np.all(e >= b[:, 0] - LIMIT_TOL) and np.all(e <= b[:, 1] + LIMIT_TOL), (name, j, e.min(0), e.max(0))
    pos, gq = m.fk()
    pen = torso_penetration(body, pos, gq)
    assert pen.max() <= 0, (name, "arm in torso", np.flatnonzero(pen > 0)[:5])
    gap = leg_gap(body, pos)
    assert gap.min() >= min_leg_gap(body), (name, "legs collide", gap.min())
    # feet never go through the floor (a few mm for blends)
    for s, c in _contacts(m).items():
        assert c[..., 2].min() > -0.006, (name, s, c[..., 2].min())
    # smooth: no joint turns faster than 15 rad/s, the root moves slower than 4 m/s
    w = cv.quat_angle(m.local_quat[1:], m.local_quat[:-1]) * m.fps
    assert w.max() < 15.0, (name, sk.names[int(np.argmax(w.max(0)))], w.max())
    assert np.linalg.norm(np.diff(m.root_pos, axis=0), axis=-1).max() * m.fps < 4.0


@pytest.fixture(scope="module")
def lib():
    return library(7, 6.0)


def test_library_names_and_determinism(lib):
    assert sorted(lib) == sorted(f"{k}{i}" for k in ("rom", "walking", "freestyle", "acting") for i in (1, 2, 3))
    again = library(7, 6.0, names=["walking2", "acting3"])
    for n in ("walking2", "acting3"):
        np.testing.assert_array_equal(again[n].local_quat, lib[n].local_quat)
        np.testing.assert_array_equal(again[n].root_pos, lib[n].root_pos)
    # different names, different motions; another seed, another motion
    assert not np.allclose(lib["walking1"].root_pos, lib["walking2"].root_pos)
    other = library(8, 6.0, names=["walking1"])["walking1"]
    assert not np.allclose(other.root_pos, lib["walking1"].root_pos)
    for n, m in lib.items():
        assert m.fps == 60.0 and m.num_frames == 361 and m.name == n


def test_every_motion_starts_with_a_tpose_hold(lib):
    for n, m in lib.items():
        hold = m.local_quat[: int(0.95 * m.fps), 1:]
        assert cv.quat_angle(hold).max() < 1e-9, n
        # the root only turns about the vertical in the hold, and stands at the T-pose height
        up = cv.quat_rotate(m.local_quat[: int(0.95 * m.fps), 0], np.array([0, 0, 1.0]))
        np.testing.assert_allclose(up, np.broadcast_to([0, 0, 1.0], up.shape), atol=1e-9)
        # then it blends away from the T-pose
        assert cv.quat_angle(m.local_quat[int(2.5 * m.fps), 1:]).max() > 0.3, n


@pytest.mark.parametrize("name", ["rom", "freestyle", "acting", "walking"])
def test_limits_collisions_floor(lib, name):
    for i in (1, 2, 3):
        _check_body(lib[f"{name}{i}"], f"{name}{i}")


@pytest.mark.parametrize("height,seed", [(1.55, 1), (1.95, 2)])
def test_other_body_sizes(height, seed):
    sk = default_skeleton(height, {"thigh": 0.26, "upper_arm": 0.19} if height > 1.9 else None)
    for name, gen in GENS.items():
        m = gen(sk, np.random.default_rng(seed), 8.0)
        assert m.skeleton is sk
        _check_body(m, f"{name} H={height}")


def _walk_stats(m):
    """Feet, arms, knees and pelvis figures over the walking bouts of a procedural walk."""
    pos, gq = m.fk()
    n = m.skeleton.names
    P = lambda j: pos[:, n.index(j)]                          # noqa: E731
    t = np.arange(m.num_frames) / m.fps
    walk = np.zeros(m.num_frames, bool)
    for a, b in m.meta["bouts"]:
        walk |= (t > a + 1.0) & (t < b - 0.5)
    fwd = cv.quat_rotate(gq[:, 0], np.array([1.0, 0, 0]))[:, :2]
    fwd /= np.linalg.norm(fwd, axis=-1, keepdims=True)
    feet = np.sum((P("LeftFoot")[:, :2] - P("RightFoot")[:, :2]) * fwd, -1)
    hands = np.sum((P("LeftHand")[:, :2] - P("RightHand")[:, :2]) * fwd, -1)
    out = {"walk": walk, "feet": feet, "hands": hands}
    fw = feet[walk]
    out["alternations"] = int(np.sum(np.diff(np.sign(fw[np.abs(fw) > 0.05])) != 0))
    out["corr"] = float(np.corrcoef(feet[walk], hands[walk])[0, 1])
    ahead = []
    for s in ("Left", "Right"):
        h, k, a = P(f"{s}UpLeg"), P(f"{s}Leg"), P(f"{s}Foot")
        u = (a - h) / np.linalg.norm(a - h, axis=-1, keepdims=True)
        off = (k - h) - np.sum((k - h) * u, -1, keepdims=True) * u
        flexed = walk & (np.linalg.norm(off, axis=-1) > 0.03)
        f3 = np.concatenate([fwd, np.zeros((len(fwd), 1))], -1)
        ahead.append(np.sum(off * f3, -1)[flexed] > 0)
    out["knee_ahead"] = float(np.mean(np.concatenate(ahead)))
    # foot skate: speed of each foot's lowest contact point while it is on the floor (< 5 mm)
    sk = []
    for s, c in _contacts(m).items():
        k = np.argmin(c[..., 2], 1)
        low = c[np.arange(len(k)), k]
        on = (low[:, 2] < 0.005)
        same = on[1:] & on[:-1] & (k[1:] == k[:-1])
        sk.append(np.linalg.norm(np.diff(low[:, :2], axis=0), axis=-1)[same] * m.fps)
    sk = np.concatenate(sk)
    out["skate_median"], out["skate_p95"], out["skate_mean"] = np.median(sk), np.percentile(sk, 95), sk.mean()
    z = P("Hips")[walk, 2]
    out["bob"] = float(np.percentile(z, 95) - np.percentile(z, 5))
    speed = np.linalg.norm(np.diff(P("Hips")[:, :2], axis=0), axis=-1) * m.fps
    out["speed"] = float(np.median(speed[walk[1:]]))
    return out


@pytest.mark.parametrize("height,seed", [(1.75, 0), (1.6, 3), (1.9, 4)])
def test_walking_looks_like_walking(height, seed):
    m = walking(default_skeleton(height), np.random.default_rng(seed), 14.0)
    s = _walk_stats(m)
    dur = s["walk"].sum() / m.fps
    assert dur > 4.0
    cadence = m.meta["speed_mps"] / m.meta["step_length_m"]          # steps per second
    assert s["alternations"] >= 0.8 * cadence * dur - 2, (s["alternations"], cadence * dur)
    assert s["corr"] < -0.8                                         # arms swing against the legs
    assert s["knee_ahead"] > 0.99
    assert s["skate_median"] < 1e-3 and s["skate_p95"] < 0.05 and s["skate_mean"] < 0.02, s
    assert 0.01 < s["bob"] < 0.08                                   # the pelvis rises and falls
    assert s["speed"] == pytest.approx(m.meta["speed_mps"], rel=0.015)     # measured 0.7 %


@pytest.mark.parametrize("height,seed", [(1.75, 0), (1.75, 1), (1.6, 3), (1.95, 2)])
def test_walking_ankles_have_no_kinks(height, seed):
    """The ankles' acceleration (second differences of the FK positions, 60 fps) stays that of a
    minimum-jerk swing: below 8 g on every walk (the swing's own peak is 3-6 g). The feet-apart push
    once put 20-34 g one-frame kinks into every inner-foot swing of a turning walk."""
    m = walking(default_skeleton(height), np.random.default_rng(seed), 12.0)
    pos = m.fk()[0]
    sk = m.skeleton
    for s in ("Left", "Right"):
        a = np.linalg.norm(np.diff(pos[:, sk.index(f"{s}Foot")], 2, axis=0), axis=-1) * m.fps ** 2
        assert a.max() < 80.0, (s, float(a.max()), int(np.argmax(a)))


def _local_angular_acceleration(q: np.ndarray, fps: float) -> np.ndarray:
    """|angular acceleration| (rad/s², T - 2) of local rotations ``q (T, 4)`` w x y z: the difference of
    the neighbouring body-frame angular velocities (rotation vectors of q_i⁻¹ q_i+1 times fps)."""
    w = cv.quat_to_rotvec(cv.quat_mul(cv.quat_conj(q[:-1]), q[1:])) * fps
    return np.linalg.norm(np.diff(w, axis=0), axis=-1) * fps


@pytest.mark.parametrize("height,seed", [(1.75, 0), (1.75, 1), (1.6, 3), (1.95, 2)])
def test_walking_knees_and_ankles_have_no_kinks(height, seed):
    """The knee and ankle joints turn without kinks: angular accelerations below 400 (knee) and 300
    (ankle) rad/s² on every walk. What is left is the swing's own: the knee stopping its extension
    before heel strike (up to 330) and the foot rolling flat after it (up to 250). The walker had
    three kinks before, and this fails on that code (ankle 4/4, knee 2/4):
    - the pelvis-height clamp held the leading leg at 99.7 % of its length for a few frames at each
      landing (knee up to 650 rad/s²);
    - the toe clearance switched on in full in the first swing frame (ankle up to 410);
    - the foot rolled flat in 0.15 of a step (now 0.2, the loading response's 10 % of a stride)."""
    m = walking(default_skeleton(height), np.random.default_rng(seed), 12.0)
    sk = m.skeleton
    for s in ("Left", "Right"):
        for j, bound in (("Leg", 400.0), ("Foot", 300.0)):
            a = _local_angular_acceleration(m.local_quat[:, sk.index(f"{s}{j}")], m.fps)
            assert a.max() < bound, (s + j, float(a.max()), int(np.argmax(a)) + 1)


def test_walking_parameters_are_obeyed():
    sk = default_skeleton(1.75)
    slow = walking(sk, np.random.default_rng(5), 12.0, speed=0.8, step_length=0.55, arm_swing=0.1, stops=False)
    fast = walking(sk, np.random.default_rng(5), 12.0, speed=1.5, step_length=0.7, arm_swing=0.45, stops=False)
    a, b = _walk_stats(slow), _walk_stats(fast)
    assert a["speed"] == pytest.approx(0.8, rel=0.035) and b["speed"] == pytest.approx(1.5, rel=0.035)  # measured 1.7 %, 1.1 %
    assert np.ptp(a["hands"][a["walk"]]) < 0.6 * np.ptp(b["hands"][b["walk"]])
    assert len(slow.meta["bouts"]) == 1
    # the walker turns to stay near its area (radius 2 m by default; turns take room)
    assert np.linalg.norm(fast.root_pos[:, :2], axis=-1).max() < 4.0


def test_rom_covers_the_joint_ranges():
    m = range_of_motion(default_skeleton(1.75), np.random.default_rng(0), 300.0)   # every item at least once
    sk = m.skeleton
    reached = []
    for j in JOINT_LIMITS:
        e = joint_angles(m.local_quat[:, sk.index(j)], j)
        b = limits_array(j)
        # the larger side of each major axis reached to at least half its limit
        for ax in range(3):
            side = 0 if abs(b[ax, 0]) > abs(b[ax, 1]) else 1
            lim = b[ax, side]
            got = e[:, ax].min() if side == 0 else e[:, ax].max()
            if abs(lim) > 0.35:                   # the major axes (not knee twist, forearm ab/adduction)
                reached.append(got / lim)
    reached = np.array(reached)
    assert np.all(reached > 0.5), np.round(reached, 2)
    # the root does not move after the hold
    np.testing.assert_allclose(np.ptp(m.root_pos, axis=0), 0.0, atol=1e-9)


def test_freestyle_feet_planted():
    """Standing on a toe or heel most of the time, and a toe or heel on the floor does not slide
    (the sole's corners: tests/studio/test_freestyle.py)."""
    m = random_smooth(default_skeleton(1.75), np.random.default_rng(3), 10.0)
    c = np.concatenate(list(_contacts(m).values()), 1)             # (T, 4, 3)
    low = c[..., 2].min(1)
    # the toe tip or the point below the ankle on the floor (measured 91 % of the frames: a foot rolled
    # onto its sole's edge has neither there; the sole's corners: tests/studio/test_freestyle.py)
    assert np.mean(low[int(2 * m.fps):] < 0.005) > 0.82 and low.min() > -0.006
    on = c[..., 2] < 1e-3
    slide = np.linalg.norm(np.diff(c[..., :2], axis=0), axis=-1)[on[1:] & on[:-1]] * m.fps
    assert on.any(axis=1).mean() > 0.7                               # measured 0.86
    assert np.percentile(slide, 95) < 1e-3 and np.mean(slide > 0.05) < 0.013


def test_acting_moves_the_arms_and_takes_steps():
    m = acting(default_skeleton(1.75), np.random.default_rng(1), 16.0)
    assert len(m.meta["bouts"]) >= 2
    pos, _ = m.fk()
    sk = m.skeleton
    rel = pos[:, sk.index("RightHand")] - pos[:, sk.index("Spine3")]
    assert np.ptp(rel, axis=0).max() > 0.5                          # gestures reach around
    assert np.linalg.norm(np.ptp(m.root_pos[:, :2], axis=0)) > 0.5   # and it walks somewhere


def test_needs_an_explicit_rng():
    for gen in GENS.values():
        with pytest.raises(ValueError, match="rng"):
            gen(default_skeleton(1.75), None, 5.0)


def test_motions_command_writes_bvh(tmp_path):
    from totalcap.cli import main
    from totalcap.sim.formats.bvh import read_bvh
    from totalcap.sim.studio.retarget import retarget

    assert main(["motions", "--out", str(tmp_path), "--seconds", "4", "--seed", "2", "--only", "walking1",
                 "rom2"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rom2.bvh", "walking1.bvh"]
    back = read_bvh(tmp_path / "walking1.bvh")
    ref = library(2, 4.0, names=["walking1"])["walking1"]
    out, rep = retarget(back, default_skeleton(1.75))
    assert rep.scheme == "totalcapture" and not rep.missing
    np.testing.assert_allclose(out.fk()[0], ref.fk()[0], atol=1e-6)
    assert main(["motions", "--out", str(tmp_path), "--only", "walking9"]) == 2
    assert main(["motions", "--out", str(tmp_path), "--seconds", "1"]) == 2
