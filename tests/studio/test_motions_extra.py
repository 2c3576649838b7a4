"""The extra procedural motions (totalcap.sim.studio.motions.extra: crouch, kneel, jump, turn,
overhead, floorsit): names and determinism, the T-pose start, joint limits, self-collisions,
smoothness, the body on or above the floor on the humanoid (knees and pelvis touching it where
the motion kneels or sits), reachable as ``procedural:crouch1`` and as ``--motions
procedural-extra`` while ``procedural`` keeps the TotalCapture sequences."""
import mujoco
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import default_skeleton
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid
from totalcap.sim.studio.motions import EXTRA_GENERATORS, EXTRA_NAMES, extra_library, library
from totalcap.sim.studio.motions._common import body_of, leg_gap, limit_excess, min_leg_gap, torso_penetration
from totalcap.sim.studio.playback import geom_lowest_z, motion_to_qpos

LIMIT_TOL = 1e-6        # rad: keys are inside the boxes, PCHIP does not overshoot
SECONDS = 10.0          # long enough for one action of every generator (floorsit needs ~9 s)


@pytest.fixture(scope="module")
def lib():
    return extra_library(5, SECONDS)


def test_names_determinism_and_the_tpose_start(lib):
    assert tuple(lib) == EXTRA_NAMES and len(EXTRA_NAMES) == 2 * len(EXTRA_GENERATORS)
    assert {"crouch1", "kneel1", "jump1", "turn1", "overhead1", "floorsit1"} <= set(EXTRA_NAMES)
    again = extra_library(5, SECONDS, names=["kneel2", "jump1"])
    for n in ("kneel2", "jump1"):
        np.testing.assert_array_equal(again[n].local_quat, lib[n].local_quat)
        np.testing.assert_array_equal(again[n].root_pos, lib[n].root_pos)
    assert not np.allclose(lib["jump1"].root_pos, lib["jump2"].root_pos)
    assert not np.allclose(extra_library(6, SECONDS, names=["jump1"])["jump1"].root_pos, lib["jump1"].root_pos)
    for n, m in lib.items():
        assert m.fps == 60.0 and m.num_frames == 601 and m.name == n and m.meta["sequence"] == n
        assert cv.quat_angle(m.local_quat[:57, 1:]).max() < 1e-9, n             # the ~1 s T-pose hold
        assert cv.quat_angle(m.local_quat[int(3.5 * m.fps):, 1:]).max() > 0.3, n  # then it moves


@pytest.mark.parametrize("name", EXTRA_NAMES)
def test_limits_collisions_smoothness(lib, name):
    m = lib[name]
    ex = limit_excess(m)
    assert max(ex.values()) <= LIMIT_TOL, {j: v for j, v in ex.items() if v > LIMIT_TOL}
    body = body_of(m.skeleton)
    pos, gq = m.fk()
    assert torso_penetration(body, pos, gq).max() <= 0
    assert leg_gap(body, pos).min() >= min_leg_gap(body)
    w = cv.quat_angle(m.local_quat[1:], m.local_quat[:-1]) * m.fps
    assert w.max() < 15.0, (m.skeleton.names[int(np.argmax(w.max(0)))], w.max())   # measured ≤ 12 (jump)
    # the root never jumps: its speed changes smoothly (acceleration measured ≤ 8 m/s², landings 32)
    acc = np.linalg.norm(np.diff(m.root_pos, 2, axis=0), axis=1) * m.fps ** 2
    assert acc.max() < (65.0 if name.startswith("jump") else 16.0), acc.max()
    assert np.linalg.norm(np.diff(m.root_pos, axis=0), axis=1).max() * m.fps < 4.0


def test_jumps_fly_and_turns_turn(lib):
    from totalcap.sim.studio.augment import heading

    for n in ("jump1", "jump2"):
        m = lib[n]
        pos, _ = m.fk()
        toes = pos[:, [m.skeleton.index("LeftToe_End"), m.skeleton.index("RightToe_End")], 2].min(1)
        assert toes.max() > 0.05, n                     # both feet off the floor in flight
        for j in m.meta["jumps"]:                        # the Hips follow the ballistic parabola
            k = int(np.ceil(j["takeoff_s"] * 60)) + 1
            seg = m.root_pos[k:k + int(j["flight_s"] * 60) - 1, 2]
            np.testing.assert_allclose(np.diff(seg, 2) * 3600, -9.81, atol=0.05)
    yaw = np.unwrap(heading(lib["turn1"].local_quat[:, 0]))
    assert np.ptp(yaw) > 1.0
    assert np.ptp(lib["turn1"].root_pos[:, :2], axis=0).max() < 0.05             # on the spot


def _lowest(h, m, geoms, stride=3):
    """``(T/stride,)`` lowest point (m) of ``geoms`` in every ``stride``-th frame, by MuJoCo's kinematics."""
    q = motion_to_qpos(h, m)[::stride]
    d = mujoco.MjData(h.model)
    out = np.empty(len(q))
    for i in range(len(q)):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(h.model, d)
        out[i] = geom_lowest_z(h.model, d, geoms).min()
    return out


@pytest.mark.parametrize("shape", ["heavy_male", "petite_slim"])
def test_floor_contact_on_the_humanoid(shape):
    """Penetration as the kinematic playback measures it (any body geom below z = 0) ≤ 10 mm on the
    heaviest and the slimmest named body; kneeling knees and a sitting pelvis within 15 mm of the
    floor (measured: shank -4..8 mm, pelvis -5..9 mm)."""
    h = compile_humanoid(SUBJECT_SHAPES[shape])
    ms = extra_library(5, SECONDS, h.skeleton, names=["kneel1", "kneel2", "floorsit1", "jump1", "crouch1"])
    mdl = h.model

    def geoms(*bodies):
        return [g for g in h.body_geom_ids if mdl.body(int(mdl.geom_bodyid[g])).name in bodies]

    for n, m in ms.items():
        assert _lowest(h, m, h.body_geom_ids).min() > -0.010, n
    for n in ("kneel1", "kneel2"):
        assert abs(_lowest(h, ms[n], geoms("LeftLeg", "RightLeg")).min()) < 0.015, n
    assert abs(_lowest(h, ms["floorsit1"], geoms("Hips")).min()) < 0.015


@pytest.mark.parametrize("height", [1.55, 1.95])
def test_other_body_sizes(height):
    sk = default_skeleton(height)
    for kind, gen in EXTRA_GENERATORS.items():
        m = gen(sk, np.random.default_rng(1), SECONDS)
        assert max(limit_excess(m).values()) <= LIMIT_TOL, kind


def test_reachable_by_name_and_group():
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards
    from totalcap.sim.studio.sources import load_motion

    sk = default_skeleton(1.75)
    m, rep = load_motion("procedural:kneel1", sk, seed=5, seconds=SECONDS)
    assert rep is None
    np.testing.assert_array_equal(m.local_quat, extra_library(5, SECONDS, names=["kneel1"])["kneel1"].local_quat)
    g, _ = load_motion("procedural:floorsit", sk, seed=1, seconds=SECONDS)      # a generator by kind
    assert g.meta["generator"] == "floor_sit"
    with pytest.raises(ValueError, match="crouch1"):
        load_motion("procedural:crouch9", sk)
    # 'procedural' is still exactly the TotalCapture library; the extras are their own group
    tc = [f"{k}{i}" for k in ("rom", "walking", "freestyle", "acting") for i in (1, 2, 3)]
    assert sorted(library(0, 1.0)) == sorted(tc)
    shards, _ = plan_shards(GenerateConfig(motions=("procedural",), subjects=1))
    assert [s.seq for s in shards] == tc
    shards, _ = plan_shards(GenerateConfig(motions=("procedural-extra",), subjects=1))
    assert [s.seq for s in shards] == list(EXTRA_NAMES)
    assert all(s.source == f"procedural:{s.seq}" for s in shards)
