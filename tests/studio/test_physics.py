"""Physics playback: a standing pose holds, walking is tracked with ground contact and heel strikes,
an untrackable motion (flying root, backflip) fails clearly or falls back to kinematic with a
warning, sensors read gravity at rest, the simulated body is the ground truth.

Default run (~30 s): ``python -m pytest -q tests/studio/test_physics.py`` (the real walks skip without
``../shared``). The issue's figures on the library walks, other shapes and the generator are
``@pytest.mark.slow`` (~3 min on a loaded core):
``python -m pytest -q -m slow tests/studio/test_physics.py``."""
from pathlib import Path

import mujoco
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.humanoid import compile_humanoid
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.physics import (
    PhysicsConfig,
    PhysicsPlayback,
    PhysicsTrackingError,
    clear_gliding_heels,
    landing_windows,
    physics_report,
    plant_stance_feet,
    reference_floor_shift,
    reference_landings,
    touchdowns,
)
from totalcap.sim.studio.playback import foot_skate
from heel_strike import accelerometer_traces_at, heel_strike_ratios, strapdown  # benchmarks/ (conftest)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bvh"
SENSORS = ("L_Foot", "L_LowLeg", "R_Foot", "R_LowLeg")


def _static_motion(h, seconds, root_z_offset=0.0):
    sk = h.skeleton
    T = int(seconds * 60)
    lq = np.tile([1.0, 0, 0, 0], (T, sk.num_joints, 1))
    root = np.tile(sk.offsets[0], (T, 1)) + [0, 0, root_z_offset]
    return Motion(sk, root, lq, 60.0, "stand")


def _ratios(kin, phys, pb):
    """Heel-strike peak ratios physics / kinematic ``(foot, shank)``, mean of the two sides."""
    r = heel_strike_ratios(kin, phys, pb.log, (0, 0, 1, 1))          # SENSORS: L foot, L shank, R ...
    return float(np.nanmean(r[[0, 2]])), float(np.nanmean(r[[1, 3]]))


def test_standing_pose_holds_for_5_seconds_with_tiny_residual():
    h = compile_humanoid()
    rep = physics_report(h, _static_motion(h, 5.0))
    assert "error" not in rep
    assert not rep["fell"]
    assert rep["tracking_error_mm"] < 5.0            # mm, mean over joints and frames
    assert rep["ground_penetration_max_mm"] < 3.0    # stiff contact: the body sinks ~1 mm
    assert rep["foot_skate_mm"] < 1.0                # standing feet do not creep
    weight = float(np.sum(h.model.body_mass) * 9.81)
    assert rep["residual_force_mean_n"] < 0.01 * weight   # the floor carries the body, not the residual


def test_accelerometers_read_gravity_at_rest():
    h = compile_humanoid()
    pb = PhysicsPlayback(h, _static_motion(h, 1.0))
    for i, d in pb:
        if i == 50:
            for s in ("Pelvis", "L_Foot", "Head"):
                acc = h.sensor(d, s, "acc")
                R = cv.quat_to_mat(h.sensor(d, s, "quat"))
                np.testing.assert_allclose(R @ acc, [0, 0, 9.81], atol=0.05)   # m/s², world frame
                assert np.linalg.norm(h.sensor(d, s, "gyro")) < 0.02            # rad/s


def test_flying_root_fails_with_a_clear_message():
    h = compile_humanoid()
    mo = _static_motion(h, 3.0)
    t = np.arange(mo.num_frames) / 60.0
    root = mo.root_pos.copy()
    root[:, 2] += np.clip(t - 0.5, 0, None) * 1.5          # rises steadily into the air
    flying = Motion(mo.skeleton, root, mo.local_quat, 60.0, "flying")
    with pytest.raises(PhysicsTrackingError, match="not physically trackable"):
        for _ in PhysicsPlayback(h, flying, PhysicsConfig()):
            pass


def _backflip(h, seconds=3.0):
    """Stand, then a jump with one full rotation of the root about the lateral (y) axis in the air."""
    mo = _static_motion(h, seconds)
    t = np.arange(mo.num_frames) / 60.0
    s = np.clip((t - 1.0) / 0.8, 0.0, 1.0)                       # 0.8 s in the air from t = 1 s
    root = mo.root_pos.copy()
    root[:, 2] += 4.0 * 0.6 * s * (1 - s)                          # 0.6 m high arc
    lq = mo.local_quat.copy()
    lq[:, 0] = cv.axis_angle_to_quat(np.tile([0.0, -1.0, 0.0], (len(t), 1)), 2 * np.pi * s)
    return Motion(mo.skeleton, root, lq, 60.0, "backflip")


def test_backflip_fails_with_a_clear_message():
    h = compile_humanoid()
    with pytest.raises(PhysicsTrackingError, match="not physically trackable") as e:
        for _ in PhysicsPlayback(h, _backflip(h)):
            pass
    assert "'backflip'" in str(e.value) and "frame" in str(e.value)


def test_walking_is_tracked_with_ground_contact(walk_run):
    _, _, rep, pb = walk_run
    assert rep["frames"] == 240
    assert not rep["fell"]
    assert rep["tracking_error_mm"] < 30.0          # mean joint position error vs the reference, mm
    assert rep["foot_skate_mm"] < 20.0              # stance-foot slide per contact phase, mm
    assert rep["ground_penetration_max_mm"] < 10.0
    assert rep["residual_force_mean_n"] < 0.15 * pb.weight
    assert len(pb.log.per_frame()["residual_force_n"]) == 240
    assert abs(rep["reference_shift_mm"]) < 5.0     # the procedural reference already stands on the floor
    assert rep["heel_lift_frames"] == 0             # and puts its heels down slowly


def test_walking_lands_cleanly(walk_run):
    """Each foot lands once per step of the reference (no chatter, no bounce)."""
    kin, phys, rep, pb = walk_run
    c = np.array(pb.log.foot_contact, bool)
    for f in (0, 1):
        n = len(touchdowns(c[:, f]))
        assert 2 <= n <= 4                                    # 4 s of walking at ~1 step/s per foot
        assert np.sum(c[1:, f] != c[:-1, f]) <= 4 * n            # on/off toggles (support_gap 5 mm: 24)
    assert rep["extra_touchdowns"] == 0                       # every touchdown is a reference landing's
    assert rep["airborne_frames"] == 0                        # a walk: always a foot on the floor
    assert rep["landings"] >= 4


def test_substep_accelerometers_and_strapdown_at_rest():
    """Standing still, every substep's accelerometer reads gravity, and the strap-down means of
    ``substeps`` of them are the frames' readings (the vectors, bit for bit up to rounding)."""
    h = compile_humanoid()
    pb = PhysicsPlayback(h, _static_motion(h, 0.5), record_substeps=True)
    frames = np.array([[h.sensor(d, s, "acc") for s in SENSORS] for _, d in pb])
    t0, sub = pb.substep_accelerometers(SENSORS)
    k = pb.substeps
    # the half window before the first frame, then every frame's k (the last one's second half
    # is played once the playback is asked for the frame after it)
    assert sub.shape == (len(frames) * k + k // 2, 4, 3) and t0 == pytest.approx(-0.5 / 60.0)
    np.testing.assert_allclose(strapdown(sub, k), frames, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(sub[k:], axis=-1), 9.81, atol=0.05)   # past the first frame
    with pytest.raises(ValueError, match="unknown sensor"):
        pb.substep_accelerometers(["L_Hoof"])
    with pytest.raises(ValueError, match="record_substeps"):
        PhysicsPlayback(compile_humanoid(), _static_motion(h, 0.1)).substep_accelerometers(SENSORS)
    with pytest.raises(ValueError, match="must divide"):
        accelerometer_traces_at(_static_motion(h, 0.1), SENSORS, (100,))


def test_simulated_motion_is_the_simulated_body(walk_run):
    """The ground-truth motion of physics mode reproduces MuJoCo's simulated joint positions: its
    forward kinematics is as far from the reference it tracked (re-grounded, feet planted) as the
    per-frame tracking errors measured on MuJoCo's ``xpos`` say."""
    _, _, rep, pb = walk_run
    sim = pb.simulated_motion()
    assert sim.num_frames == rep["frames"] and sim.fps == pb.motion.fps
    names = pb.h.joint_names
    idx = [sim.skeleton.index(n) for n in names]
    pos, _ = sim.fk()
    m = pb.h.model
    d = mujoco.MjData(m)
    ref = np.zeros_like(pos)
    for i, q in enumerate(pb.qpos_ref):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        ref[i, idx] = [d.xpos[pb.h.body_ids[n]] for n in names]
    err = np.linalg.norm(pos[:, idx] - ref[:, idx], axis=-1).mean(axis=1)         # (T,) m
    np.testing.assert_allclose(err, pb.log.joint_error_m, atol=1e-9)
    assert err.max() > 1e-3                                                        # not the reference


def test_gliding_heels_are_lifted_clear():
    """A reference that glides its heels along the floor at 2 m/s, toes up (a landing that never
    stops), gets its feet pitched toe-down until the whole foot clears the floor; one that moves
    them slower is left alone, and so is a flat foot that no pitch can clear."""
    from totalcap.sim.studio.physics import reference_floor_shift
    from totalcap.sim.studio.playback import motion_to_qpos

    h = compile_humanoid()
    m = h.model

    def gliding(toe_up_deg):
        mo = _static_motion(h, 1.0)
        root = mo.root_pos.copy()
        root[:, 0] += 2.0 * np.arange(mo.num_frames) / 60.0            # the whole body glides at 2 m/s
        lq = mo.local_quat.copy()
        for foot in ("LeftFoot", "RightFoot"):
            lq[:, mo.skeleton.index(foot)] = cv.axis_angle_to_quat(np.array([0.0, -1.0, 0.0]), np.deg2rad(toe_up_deg))
        q = motion_to_qpos(h, Motion(mo.skeleton, root, lq, 60.0, "glide"))
        q[:, 2] += reference_floor_shift(h, q)                          # the heels on the floor
        return q

    q = gliding(15.0)
    slow = q.copy()
    assert not clear_gliding_heels(h, slow, 60.0, glide_speed=2.5).any()
    np.testing.assert_array_equal(slow, q)
    pitch = clear_gliding_heels(h, q, 60.0, glide_speed=1.0, clearance=0.003)
    assert np.all(pitch[5:-5] > np.deg2rad(0.5)) and np.all(pitch < np.deg2rad(15.0))
    d = mujoco.MjData(m)
    for i in range(5, len(q) - 5):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        for foot in ("LeftFoot", "RightFoot"):
            g = [g for g in h.body_geom_ids if m.geom_bodyid[g] == h.body_ids[foot]][0]
            a = m.mesh_vertadr[m.geom_dataid[g]]
            V = d.geom_xpos[g] + m.mesh_vert[a:a + m.mesh_vertnum[m.geom_dataid[g]]] @ d.geom_xmat[g].reshape(3, 3).T
            assert V[:, 2].min() > 0.003 - 1e-9                          # the whole foot is clear, m
    flat = gliding(0.0)
    assert not clear_gliding_heels(h, flat, 60.0, glide_speed=1.0).any()


def test_landings_touchdowns_and_stance_skate_analytic():
    c = np.zeros(40, bool)
    c[3:6] = c[7:9] = c[20:30] = True               # lands at 3 (rocks off at 6-7: same stance) and at 20
    np.testing.assert_array_equal(touchdowns(c, min_air=6), [3, 20])
    # the reference foot: down, a swing (8 frames above 2 cm), down at 12, hovering and rocking
    # 5-15 mm in stance (no new landing), a 4-frame lift (too short), a swing, down at 34
    low = np.zeros(40)
    low[4:12] = 0.05
    low[14:18] = [0.005, 0.015, 0.005, 0.015]
    low[20:24] = 0.05
    low[26:34] = 0.05
    np.testing.assert_array_equal(reference_landings(low, min_air=6), [12, 34])
    # windows: 3 frames before the landing to 3 after the simulated foot's first contact
    c = np.zeros(40, bool)
    c[15:20] = c[38:] = True                                   # lands 3 frames late; at 34: 4 late
    assert landing_windows([12, 34], c, window=3, lag=10) == [(9, 19)]      # (31, 42) leaves the clip
    assert landing_windows([12], np.zeros(40, bool)) == [(9, 16)]           # no contact: around it
    # a point sliding 0.1 m/s on the floor; the simulation's contact flags gate the phases
    p = np.zeros((60, 1, 3))
    p[:, 0, 0] = 0.1 * np.arange(60) / 60.0
    touching = np.zeros((60, 1), bool)
    touching[:30] = True
    assert foot_skate(p, 60.0, height_tol=0.01) == pytest.approx(0.1 * 59 / 60 * 1000)
    assert foot_skate(p, 60.0, height_tol=0.01, touching=touching) == pytest.approx(0.1 * 29 / 60 * 1000)


@pytest.mark.slow
def test_generate_physics_falls_back_to_kinematic_with_a_warning(tmp_path):
    """`generate --physics` on an untrackable motion: the shard is written kinematically and
    its record says why (never silently)."""
    from totalcap.sim.formats.bvh import write_bvh
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards, run_shard

    h = compile_humanoid()
    bvh = tmp_path / "backflip.bvh"
    write_bvh(bvh, _backflip(h, 2.0), up="y", unit_m=0.01)
    cfg = GenerateConfig(motions=(str(bvh),), out=str(tmp_path / "out"), subjects=1, resolution=(64, 36),
                         imu_noise="none", matte_noise="none", physics=True, max_frames=100)
    shard = plan_shards(cfg)[0][0]
    with pytest.warns(UserWarning, match="falling back to kinematic"):
        rec = run_shard(cfg, shard)
    assert rec["playback"]["mode"] == "kinematic"
    assert "not physically trackable" in rec["playback"]["warning"]
    assert rec["frames"] == 100


@pytest.mark.slow
def test_generate_physics_writes_the_simulated_body(tmp_path):
    """`generate --physics`: the sequence's BVH and its ground-truth joint positions are both the
    simulated body (the BVH's forward kinematics = the written positions), not the reference."""
    from totalcap.sim.formats.bvh import read_bvh
    from totalcap.sim.formats.totalcapture import read_gt_pos
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards, run_shard
    from totalcap.sim.core.topology import TC_JOINTS

    cfg = GenerateConfig(motions=("procedural",), sequences=("walking1",), out=str(tmp_path / "out"), subjects=1,
                         resolution=(64, 36), imu_noise="none", matte_noise="none", physics=True, seconds=4.0,
                         max_frames=200)
    rec = run_shard(cfg, plan_shards(cfg)[0][0])
    assert rec["playback"]["mode"] == "physics" and len(rec["playback"]["residual_force_n"]) == rec["frames"]
    seq = tmp_path / "out" / rec["subject"] / rec["seq"]
    gt = read_gt_pos(seq / "gt_skel_gbl_pos.txt")                         # (T, 21, 3) m, Z up
    bvh = read_bvh(next(seq.glob("*.bvh")))
    pos, _ = bvh.fk()
    pos = pos[:, [bvh.skeleton.index(j) for j in TC_JOINTS]]
    np.testing.assert_allclose(pos, gt, atol=2e-4)                         # m (file rounding)
    # and it is not the reference (kinematic playback reproduces that to 1e-9 mm; measured 0.41 mm at
    # the worst frame of these 3.3 s, mostly standing)
    assert rec["playback"]["summary"]["tracking_error_max_mm"] > 0.1


def _issue_figures(rep, kin, phys, pb):
    """The issue's figures for one walk."""
    assert "error" not in rep, rep.get("error")
    assert not rep["fell"]                                   # root within 10 cm of the reference height
    assert np.max(np.abs(pb.log.root_height_error_m)) < 0.10
    assert rep["tracking_error_mm"] < 30.0                   # mean joint position error, mm
    assert rep["foot_skate_mm"] < 20.0                       # stance slide per step, mm
    assert rep["ground_penetration_max_mm"] < 10.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["walking1", "walking2", "walking3"])
def test_library_walks_physics(name, both_modes):
    """The procedural library's walks (6 s from 2.5 s, past the T-pose): the issue's figures."""
    from totalcap.sim.studio.motions import library

    h = compile_humanoid()
    mo = library(0, 8.5, h.skeleton, names=[name])[name].slice(150, 510)
    kin, phys, rep, pb = both_modes(mo)
    _issue_figures(rep, kin, phys, pb)


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["tall_slim", "heavy_male", "petite_slim"])
def test_fast_walk_of_other_shapes_is_tracked(shape):
    """Walking3 drawn with seed 7 on the subject's own skeleton is a fast walk (1.48 m/s on the
    1.95 m tall_slim); with the residual capped at 0.25 x weight the tall body hit the cap in
    push-off, the PD error grew and it tracked at 17 mm (and fell when the same walk came as a BVH
    of the default skeleton, `totalcap inspect --shape tall_slim --physics`). Now each shape tracks it
    (measured 0.6-0.7 mm; limits: the issue's 3 cm, no fall, slide <= 2 cm, penetration <= 1 cm)."""
    from totalcap.sim.studio.humanoid import SUBJECT_SHAPES
    from totalcap.sim.studio.motions import library

    h = compile_humanoid(SUBJECT_SHAPES[shape])
    mo = library(7, 8.0, h.skeleton, names=["walking3"])["walking3"]
    rep = physics_report(h, mo)
    assert "error" not in rep and not rep["fell"]
    assert rep["tracking_error_mm"] < 10.0
    assert rep["foot_skate_mm"] <= 20.0 and rep["ground_penetration_max_mm"] <= 10.0
    assert rep["residual_force_mean_n"] < 0.2 * 9.81 * SUBJECT_SHAPES[shape].mass


REAL_WALKS = ["cmu_131_01_start_walk_stop.bvh", "bandai_walk_normal_001.bvh"]


def _real_walk(both_modes, name, shape=None):
    """A real walking clip, whole, retargeted onto the humanoid of ``shape`` as `inspect` does:
    :func:`conftest._both_modes`."""
    from totalcap.sim.formats.bvh import read_bvh
    from totalcap.sim.studio.retarget import prepare_motion

    path = DATA / name
    if not path.is_file():
        pytest.skip(f"{path} not available")
    mo, _ = prepare_motion(read_bvh(path), compile_humanoid(shape).skeleton)
    return both_modes(mo, shape)


@pytest.mark.parametrize("name", REAL_WALKS)
def test_real_walking_bvh_physics(name, both_modes):
    """The real walking clips on the default humanoid: the issue's figures, and at the reference's
    landings physics reads at least kinematic playback's peaks, more on average (measured: CMU
    1.39 foot / 1.36 shank, Bandai 1.33 / 1.54; per landing 0.8-4.1)."""
    kin, phys, rep, pb = _real_walk(both_modes, name)
    _issue_figures(rep, kin, phys, pb)
    foot, shank = _ratios(kin, phys, pb)
    assert foot > 1.2 and shank > 1.0
    assert rep["landings"] >= 10                           # one per step: 5-6 a foot in these clips


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["petite_slim", "average_female", "athletic_male", "heavy_male", "tall_slim",
                                   "heavy_female"])
@pytest.mark.parametrize("name", REAL_WALKS)
def test_real_walking_bvh_physics_other_shapes(name, shape, both_modes):
    """The same clips retargeted onto each subject shape: the issue's figures, and physics reads at
    least kinematic playback's landing peaks (measured 1.18-1.57 foot, 1.33-1.78 shank)."""
    from totalcap.sim.studio.humanoid import SUBJECT_SHAPES

    kin, phys, rep, pb = _real_walk(both_modes, name, SUBJECT_SHAPES[shape])
    _issue_figures(rep, kin, phys, pb)
    foot, shank = _ratios(kin, phys, pb)
    assert foot > 0.9 and shank > 0.9


@pytest.mark.slow
def test_inspect_physics_reports_the_keys():
    from totalcap.cli.commands.inspect import inspect_bvh

    path = DATA / "bandai_walk_normal_001.bvh"
    if not path.is_file():
        pytest.skip(f"{path} not available")
    r = inspect_bvh(path, physics=True)
    for k in ("tracking_error_mm", "fell", "foot_skate_mm", "ground_penetration_max_mm", "residual_force_mean_n"):
        assert k in r and r[k] == r["physics"][k]
    assert r["physics"]["heel_lift_frames"] > 0             # its heels glide along the floor at landing


def _feet_low(h, qpos):
    """``(T, 2)`` lowest point of the left, right foot (m) and ``(T, 2, 4)`` their world quaternions."""
    from totalcap.sim.studio.playback import geom_lowest_z

    m = h.model
    d = mujoco.MjData(m)
    geoms = [[g for g in h.body_geom_ids if m.geom_bodyid[g] == h.body_ids[f]] for f in ("LeftFoot", "RightFoot")]
    low, quat = [], []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        low.append([geom_lowest_z(m, d, g).min() for g in geoms])
        quat.append([d.xquat[h.body_ids[f]].copy() for f in ("LeftFoot", "RightFoot")])
    return np.array(low), np.array(quat)


def test_plant_stance_feet_hovering_sinking_and_tilted():
    """A standing reference 20 mm above the floor for 1 s, then 15 mm in it, then rolled 3 deg (one
    foot in the floor, the other above): the root comes down or up so the higher stance foot
    touches, the lower foot's leg is shortened, the feet keep their orientation."""
    from totalcap.sim.studio.playback import motion_to_qpos

    h = compile_humanoid()
    mo = _static_motion(h, 3.0)
    q = motion_to_qpos(h, mo)
    q[:, 2] += reference_floor_shift(h, q)                         # feet on the floor
    q[:60, 2] += 0.020
    q[60:120, 2] -= 0.015
    roll = cv.axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), np.deg2rad(3.0))
    q[120:, 3:7] = cv.quat_mul(roll, q[120:, 3:7])
    low0, quat0 = _feet_low(h, q)
    assert low0[150, 0] * low0[150, 1] < 0 and abs(low0[150] - low0[150].mean()).min() > 0.003
    root, feet = plant_stance_feet(h, q, 60.0)
    low, quat = _feet_low(h, q)
    steady = np.r_[10:50, 70:110, 130:180]                         # 10 frames (3 sigma) from a change
    np.testing.assert_allclose(low[steady], 0.0, atol=1e-3)        # m: both stance feet on the floor
    np.testing.assert_allclose(np.abs(np.sum(quat * quat0, axis=-1)), 1.0, atol=1e-9)
    assert root[30] == pytest.approx(-0.020, abs=1e-4) and root[90] == pytest.approx(0.015, abs=1e-4)
    assert np.max(np.abs(feet[steady[:80]])) < 5e-4                # level: the root alone (m)
    assert np.max(feet[150]) > 0.003 and np.min(feet[150]) == 0.0  # tilted: the lower foot raised


def test_plant_stance_feet_keeps_a_flight_phase():
    """A jump (root 10 cm up for 0.3 s, feet in the air) keeps its height profile; a reference
    already on the floor is left alone."""
    from totalcap.sim.studio.playback import motion_to_qpos

    h = compile_humanoid()
    q = motion_to_qpos(h, _static_motion(h, 2.0))
    q[:, 2] += reference_floor_shift(h, q)
    before = q.copy()
    root, feet = plant_stance_feet(h, q, 60.0)
    np.testing.assert_allclose(q, before, atol=2e-4)
    lift = 0.10 * np.sin(np.linspace(0, np.pi, 18)) ** 2            # the jump: up and down in 0.3 s
    q[50:68, 2] += lift
    q[:, 2] += 0.012                                                # and the whole reference hovering
    ref = q.copy()
    root, feet = plant_stance_feet(h, q, 60.0)
    np.testing.assert_allclose(root, -0.012, atol=1.5e-3)           # the same shift through the flight
    assert q[59, 2] == pytest.approx(ref[59, 2] - 0.012, abs=1e-3)  # the apex, 10 cm up
