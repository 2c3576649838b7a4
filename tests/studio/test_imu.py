"""Tests of sim/imu.py against oracles: MuJoCo's sensors, analytic trajectories, the
calibration formula of FORMATS.md, datasheet-derived noise levels and real Xsens recordings.

The model is :func:`totalcap.sim.studio.imu.sensor_rig` (one free body per sensor, site + accelerometer,
gyro, framequat, magnetometer), driven kinematically like ``totalcap.sim.studio.playback``: qpos per frame,
central finite-difference qvel / qacc with ``mj_differentiatePos``, then ``mj_inverse``.
"""
from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.conventions import GRAVITY, ZUP_TO_YUP
from totalcap.sim.studio.imu import (
    IMU_PRESETS,
    ImuSimulator,
    discrete_std,
    read_clean,
    sensor_rig,
    simulate_rest,
    _UG,
    _DEG,
)
from totalcap.sim.core.topology import TC_SENSORS

FPS = 60.0
NONE = IMU_PRESETS["none"]


def play(rig, qpos: np.ndarray, fps: float = FPS):
    """Yield ``(i, data)`` for frames 1..T-2 of ``qpos (T, nq)`` after mj_inverse with central differences."""
    m = rig.model
    d = mujoco.MjData(m)
    h = 1.0 / fps
    vm, vp = np.zeros(m.nv), np.zeros(m.nv)
    for i in range(1, len(qpos) - 1):
        mujoco.mj_differentiatePos(m, vm, h, qpos[i - 1], qpos[i])
        mujoco.mj_differentiatePos(m, vp, h, qpos[i], qpos[i + 1])
        d.qpos[:] = qpos[i]
        d.qvel[:] = 0.5 * (vm + vp)
        d.qacc[:] = (vp - vm) / h
        mujoco.mj_inverse(m, d)
        yield i, d


def rig_qpos(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``pos (T, B, 3)``, ``quat (T, B, 4)`` of the rig's free bodies -> qpos ``(T, 7 B)``."""
    return np.concatenate([pos, quat], axis=-1).reshape(len(pos), -1)


def random_quats(rng, n):
    return cv.quat_normalize(rng.normal(size=(n, 4)))


def smooth_rotvecs(rng, T, B, fps=FPS, amp=0.8):
    """Smooth random rotation vectors ``(T, B, 3)``: sums of sinusoids, 0.2-0.8 Hz (human-like rates)."""
    t = np.arange(T)[:, None, None] / fps
    f = rng.uniform(0.2, 0.8, (1, B, 3))
    ph = rng.uniform(0, 2 * np.pi, (1, B, 3))
    return amp * np.sin(2 * np.pi * f * t + ph)


# ---------------------------------------------------------------------------
def test_rest_reads_gravity_along_up_axis_and_zero_rate():
    rng = np.random.default_rng(1)
    names = ("Pelvis", "Head", "L_Foot")
    sq = {n: q for n, q in zip(names, random_quats(rng, 3))}
    rig = sensor_rig(names, site_quats=sq)
    bq = random_quats(rng, 3)
    qpos = rig_qpos(np.tile([[0.0, 0.0, 1.0]], (5, 3, 1)), np.tile(bq[None], (5, 1, 1)))
    for _, d in play(rig, qpos):
        f = read_clean(rig, d)
        R = cv.quat_to_mat(f.quat)                       # heading 0: global = world
        up_in_sensor = np.swapaxes(R, -1, -2) @ np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(f.acc, GRAVITY * up_in_sensor, atol=1e-12)   # measured 5e-15
        np.testing.assert_allclose(np.einsum("si,si->s", f.acc, up_in_sensor), GRAVITY, atol=1e-12)  # measured 5e-15
        np.testing.assert_allclose(f.gyro, 0.0, atol=1e-9)


def test_magnetometer_matches_mujoco_and_points_north():
    psi, dip = 0.7, 66.4
    b_world = cv.quat_rotate(cv.quat_conj(cv.axis_angle_to_quat(np.array([0, 0, 1.0]), np.array(psi))),
                             np.array([math.cos(math.radians(dip)), 0.0, -math.sin(math.radians(dip))]))
    rng = np.random.default_rng(2)
    rig = sensor_rig(("Pelvis", "Head"), site_quats={"Head": random_quats(rng, 1)[0]}, magnetic=b_world)
    qpos = rig_qpos(np.tile([[0.0, 0.0, 1.0]], (4, 2, 1)), np.tile(random_quats(rng, 2)[None], (4, 1, 1)))
    for _, d in play(rig, qpos):
        f = read_clean(rig, d, heading=psi, mag_dip_deg=dip)
        mj = np.stack([d.sensordata[rig.sensor_adr[(s, "mag")]] for s in ("Head", "Pelvis")])  # file order
        np.testing.assert_allclose(f.mag, mj, atol=1e-12)
        # in the Xsens global frame the field points north (+X) and down
        np.testing.assert_allclose(cv.quat_rotate(f.quat, f.mag),
                                   [[math.cos(math.radians(dip)), 0, -math.sin(math.radians(dip))]] * 2, atol=1e-12)


def test_analytic_circle_with_spin_and_bob():
    """Body on a circle (radius r, rate w), bobbing vertically, spinning about world z at rate W;
    site offset from the body origin (lever arm) and rotated. Specific force and rate are analytic."""
    r, w, A, nu, W, h = 1.5, 1.3, 0.05, 2 * np.pi * 1.2, 2.0, 1.0
    s = np.array([0.10, 0.05, -0.02])
    q_s = cv.quat_normalize(np.array([0.9, 0.2, -0.3, 0.1]))
    q0 = cv.quat_normalize(np.array([0.8, 0.3, 0.4, -0.2]))
    rig = sensor_rig(("Pelvis",), site_quats={"Pelvis": q_s}, site_pos={"Pelvis": s})
    T = 240
    t = np.arange(T) / FPS
    pos = np.stack([r * np.cos(w * t), r * np.sin(w * t), h + A * np.sin(nu * t)], -1)
    qz = cv.axis_angle_to_quat(np.broadcast_to([0, 0, 1.0], (T, 3)), W * t)
    qb = cv.quat_mul(qz, q0)
    qpos = rig_qpos(pos[:, None], qb[:, None])
    psi = math.radians(40.0)
    sim = ImuSimulator(rig, replace(NONE, global_heading_deg=40.0), np.random.default_rng(0), fps=FPS)
    worst_a = worst_g = 0.0
    for i, d in play(rig, qpos):
        f = read_clean(rig, d, heading=psi)
        g = sim.step(d)
        Rb = cv.quat_to_mat(qb[i])
        Rsite = Rb @ cv.quat_to_mat(q_s)
        lever = Rb @ s
        a = np.array([-r * w * w * np.cos(w * t[i]), -r * w * w * np.sin(w * t[i]), -A * nu * nu * np.sin(nu * t[i])])
        a += -W * W * np.array([lever[0], lever[1], 0.0])          # centripetal of the lever arm
        f_true = Rsite.T @ (a + [0.0, 0.0, GRAVITY])
        g_true = Rsite.T @ np.array([0.0, 0.0, W])
        worst_a = max(worst_a, np.linalg.norm(f.acc[0] - f_true) / np.linalg.norm(f_true))
        worst_g = max(worst_g, np.linalg.norm(f.gyro[0] - g_true) / np.linalg.norm(g_true))
        q_true = cv.quat_mul(cv.axis_angle_to_quat(np.array([0, 0, 1.0]), np.array(psi)), cv.mat_to_quat(Rsite))
        assert cv.quat_angle(f.quat[0], q_true) < 1e-9
        # the simulator with the 'none' preset reads exactly the clean values
        np.testing.assert_allclose(g.acc, f.acc, atol=1e-12)
        np.testing.assert_allclose(g.gyro, f.gyro, atol=1e-12)
        assert cv.quat_angle(g.quat[0], f.quat[0]) < 1e-9
    # central differences at 60 Hz: relative error ~ (w h)^2 / 12 ~ 1e-4 (measured 5.1e-4 for the
    # accelerations; the angular velocities are exact, measured 1.5e-14)
    assert worst_a < 1e-3 and worst_g < 1e-12, (worst_a, worst_g)


def _bone_errors(sim, rig, frames):
    q_ref, q_ib = sim.calibration()
    errs = []
    for q_imu, R_bw in frames:
        R = cv.quat_to_mat(q_ref) @ cv.quat_to_mat(q_imu) @ np.swapaxes(cv.quat_to_mat(q_ib), -1, -2)
        R_true = ZUP_TO_YUP @ R_bw @ ZUP_TO_YUP.T
        errs.append(cv.quat_angle(cv.mat_to_quat(R), cv.mat_to_quat(R_true)))
    return np.array(errs)


def _run_13(preset, seed, T=300, hold=60, yaw0=0.4, seed_motion=5):
    rng = np.random.default_rng(seed_motion)
    names = ("Pelvis",) + tuple(s for s in TC_SENSORS if s != "Pelvis")
    B = len(names)
    rig = sensor_rig(names, site_quats=dict(zip(names, random_quats(rng, B))))
    q_yaw = cv.axis_angle_to_quat(np.array([0, 0, 1.0]), np.array(yaw0))
    rv = smooth_rotvecs(rng, T, B)
    # T-pose hold (rest orientation turned to yaw0) for `hold` frames, then a smooth blend into the motion
    blend = 0.5 - 0.5 * np.cos(np.pi * np.clip((np.arange(T) - hold) / 60.0, 0.0, 1.0))
    quat = cv.quat_mul(q_yaw, cv.rotvec_to_quat(blend[:, None, None] * rv))
    pos = np.zeros((T, B, 3))
    pos[:, :, 1] = 0.5 * np.arange(B)
    pos[:, :, 2] = np.linspace(0.1, 1.8, B)
    pos[:, :, 0] = 2.0 * np.sin(0.3 * np.arange(T) / FPS)[:, None] * blend[:, None]
    sim = ImuSimulator(rig, preset, np.random.default_rng(seed), fps=FPS)
    frames = []
    for i, d in play(rig, rig_qpos(pos, quat)):
        f = sim.step(d)
        frames.append((f.quat.copy(), d.xmat[[rig.body_ids[n] for n in sim.sensors]].reshape(-1, 3, 3).copy()))
    return sim, rig, frames


def test_calibration_none_recovers_every_bone_exactly():
    # 'none' uses the true pose (calib_pose='vicon'): exact for any motion, no T-pose needed
    sim, rig, frames = _run_13(NONE, seed=3, hold=0)
    err = _bone_errors(sim, rig, frames)
    assert err.max() < 1e-6, err.max()
    # and it is the truth R_ib = ZUP_TO_YUP @ R_mount, R_ref = ZUP_TO_YUP @ R_gw.T
    q_ref, q_ib = sim.calibration()
    t_ref, t_ib = sim.true_calibration()
    assert cv.quat_angle(q_ib, t_ib).max() < 1e-9 and cv.quat_angle(q_ref, t_ref).max() < 1e-9
    # the T-pose estimate is exact too when the hold is an exact rest pose
    sim2, rig2, frames2 = _run_13(replace(NONE, calib_pose="tpose"), seed=3, hold=60)
    assert _bone_errors(sim2, rig2, frames2).max() < 1e-6


def test_calibration_xsens_bone_error_is_a_few_degrees():
    sim, rig, frames = _run_13(IMU_PRESETS["xsens"], seed=4, T=600, hold=60)
    err = np.degrees(_bone_errors(sim, rig, frames[60:]))
    med, p95 = np.median(err), np.percentile(err, 95)
    # tilt 0.5 deg + heading 1 deg (drifting) + soft tissue: "a few degrees", not 0, not tens
    assert 0.5 < med < 5.0, med
    assert p95 < 12.0, p95
    # the written calibration absorbed the 5-deg mounting misalignment: far from the nominal mount
    q_ref, q_ib = sim.calibration()
    _, t_ib = sim.true_calibration()
    nominal = cv.mat_to_quat(ZUP_TO_YUP @ cv.quat_to_mat(np.stack([rig.model.site_quat[rig.site_ids[s]]
                                                                    for s in sim.sensors])))
    assert np.degrees(cv.quat_angle(q_ib, nominal)).mean() > 3.0
    assert np.degrees(cv.quat_angle(q_ib, t_ib)).mean() < 2.0      # measured 0.84


def test_noise_at_rest_matches_datasheet_std():
    rng = np.random.default_rng(7)
    names = TC_SENSORS
    rig = sensor_rig(names, site_quats=dict(zip(names, random_quats(rng, len(names)))))
    em = IMU_PRESETS["xsens"]
    for fps in (60.0, 100.0):
        d = mujoco.MjData(rig.model)
        mujoco.mj_forward(rig.model, d)
        d.qvel[:] = 0
        d.qacc[:] = 0
        mujoco.mj_inverse(rig.model, d)
        sim = ImuSimulator(rig, em, np.random.default_rng(8), fps=fps)
        n = 1000
        acc, gyro, mag = (np.empty((n, len(names), 3)) for _ in range(3))
        for i in range(n):
            f = sim.step(d)
            acc[i], gyro[i], mag[i] = f.acc, f.gyro, f.mag
        sa, _ = discrete_std(em.acc_noise_ug * _UG, 0, fps)
        sg, _ = discrete_std(em.gyro_noise_dps * _DEG, 0, fps)
        sm, _ = discrete_std(em.mag_noise_mgauss * 1e-3 / em.earth_field_gauss, 0, fps)
        for x, s in ((acc, sa), (gyro, sg), (mag, sm)):
            est = np.sqrt(np.mean((x - x.mean(0)) ** 2))
            assert abs(est / s - 1) < 0.011, (fps, est, s)      # measured 0.0055
        # the constant bias is there too (per-sensor means scatter by the bias std)
        gb = gyro.mean(0)
        assert 0.5 < np.std(gb) / math.radians(em.gyro_bias_dps) < 1.5
    # the density conversion itself: sqrt(fps / 2) for white noise, 1/sqrt(fps) for a walk
    assert discrete_std(1.0, 1.0, 50.0) == pytest.approx((5.0, 1 / math.sqrt(50.0)))


def test_same_seed_same_arrays_and_other_seed_differs():
    def run(seed):
        sim, rig, frames = _run_13(IMU_PRESETS["harsh"], seed=seed, T=120, hold=30)
        return np.stack([q for q, _ in frames]), sim.lost_frames, sim.calibration()
    a, b, c = run(11), run(11), run(12)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    np.testing.assert_array_equal(a[2][1], b[2][1])
    assert not np.array_equal(a[0], c[0])


def test_packet_loss_holds_previous_sample_and_is_reported():
    em = replace(IMU_PRESETS["harsh"], packet_loss=0.03, packet_loss_burst=4.0)
    rig = sensor_rig(TC_SENSORS)
    d = mujoco.MjData(rig.model)
    mujoco.mj_forward(rig.model, d)
    mujoco.mj_inverse(rig.model, d)
    sim = ImuSimulator(rig, em, np.random.default_rng(5))
    n = 1500
    acc = np.empty((n, len(TC_SENSORS), 3))
    valid = np.empty((n, len(TC_SENSORS)), bool)
    for i in range(n):
        f = sim.step(d)
        acc[i], valid[i] = f.acc, f.valid
    lost = np.zeros_like(valid)
    for i, s in sim.lost_frames:
        lost[i, TC_SENSORS.index(s)] = True
    np.testing.assert_array_equal(lost, ~valid)
    rep = np.all(acc[1:] == acc[:-1], axis=-1)          # exact repeat of the previous sample
    np.testing.assert_array_equal(rep, lost[1:])        # repeats happen exactly where packets were lost
    frac = lost.mean()
    assert 0.015 < frac < 0.06, frac
    # bursts: the mean run length of losses is about packet_loss_burst
    runs = np.diff(np.concatenate([np.zeros((1, lost.shape[1])), lost, np.zeros((1, lost.shape[1]))]).astype(int), axis=0)
    mean_run = lost.sum() / (runs == 1).sum()
    assert 2.5 < mean_run < 6.0, mean_run


def test_time_offset_is_a_causal_interpolated_delay():
    tau = 0.025  # 1.5 frames
    em = replace(NONE, time_offset_s=(tau, tau))
    rig = sensor_rig(("Pelvis",))
    T, Aa, nu = 200, 0.8, 2 * np.pi * 0.7
    t = np.arange(T) / FPS
    qb = cv.axis_angle_to_quat(np.broadcast_to([0, 0, 1.0], (T, 3)), Aa * np.sin(nu * t))
    qpos = rig_qpos(np.tile([[0.0, 0.0, 1.0]], (T, 1, 1)), qb[:, None])
    sim = ImuSimulator(rig, em, np.random.default_rng(0))
    out, ref_now, ref_late = [], [], []
    for k, (i, d) in enumerate(play(rig, qpos)):
        g = sim.step(d).gyro[0, 2]
        if k >= 3:
            out.append(g)
            ref_late.append(Aa * nu * np.cos(nu * (t[i] - tau)))
            ref_now.append(Aa * nu * np.cos(nu * t[i]))
    out, ref_late, ref_now = map(np.array, (out, ref_late, ref_now))
    err_late = np.abs(out - ref_late).max()
    err_now = np.abs(out - ref_now).max()
    assert err_late < 0.01 * np.abs(ref_late).max(), err_late   # interpolation error only
    assert err_now > 5 * err_late


def test_magnetic_disturbance_is_worse_near_the_floor():
    em = replace(NONE, mag_disturbance=0.3, mag_dipoles=8)
    rig = sensor_rig(("L_Foot", "Head"))
    T = 300
    pos = np.zeros((T, 2, 3))
    pos[:, :, 0] = np.linspace(-3, 3, T)[:, None]
    pos[:, 0, 2], pos[:, 1, 2] = 0.1, 1.7
    quat = np.tile([1.0, 0, 0, 0], (T, 2, 1))
    sim = ImuSimulator(rig, em, np.random.default_rng(9))
    foot, head = sim.sensors.index("L_Foot"), sim.sensors.index("Head")
    dev = []
    for _, d in play(rig, rig_qpos(pos, quat)):
        f, c = sim.step(d), read_clean(rig, d, heading=sim.heading)
        dev.append(np.linalg.norm(f.mag - c.mag, axis=-1)[[foot, head]])
    dev = np.array(dev)
    assert dev[:, 0].max() > 0.02
    assert dev[:, 0].mean() > 10 * dev[:, 1].mean()
    assert dev[:, 1].max() < 0.0025                # measured 0.0012


def test_heading_drawn_per_sequence_and_calibration_ref_follows_it():
    rig = sensor_rig(("Pelvis",))
    hs = [ImuSimulator(rig, "none", np.random.default_rng(s)).heading for s in range(5)]
    assert len(set(np.round(hs, 6))) == 5 and all(0 <= h < 2 * np.pi for h in hs)
    sim = ImuSimulator(rig, replace(NONE, global_heading_deg=90.0), np.random.default_rng(0))
    d = mujoco.MjData(rig.model)
    mujoco.mj_forward(rig.model, d)
    mujoco.mj_inverse(rig.model, d)
    f = sim.step(d)
    # world +X (the rest facing) is 90 deg east of north: in the Xsens global frame it is -Y
    np.testing.assert_allclose(cv.quat_rotate(f.quat[0], [1.0, 0, 0]), [0, 1.0, 0], atol=1e-12)
    q_ref, _ = sim.calibration()
    np.testing.assert_allclose(cv.quat_to_mat(q_ref[0]), ZUP_TO_YUP @ cv.rot_z(math.pi / 2).T, atol=1e-12)


def test_rest_noise_comparable_to_real_xsens_recordings(shared_data):
    from totalcap.sim.formats.xsens import read_xsens_export, rest_noise, still_segment
    em = IMU_PRESETS["xsens"]
    # (file, still window s, device model, factor): the OpenSense files are MTw Awinda exports
    # (factor 2). The 50 Hz file is an older MTx-class unit (firmware 2.5.1, "Scenario" filter; MTx
    # datasheet gyro noise 0.05 deg/s/rtHz, five times the MTw's) held still by hand for ~0.5 s:
    # compared with that device's density, factor 4, real above sim (hand tremor adds to noise).
    mtx = replace(em, gyro_noise_dps=0.05)
    for name, seconds, model, factor in (("xsens_mtmanager_pelvis_100hz.txt", 1.0, em, 2.0),
                                         ("xsens_mtmanager_tibia_r_100hz.txt", 1.0, em, 2.0),
                                         ("xsens_quat_acc_gyr_mag_50hz.txt", 0.5, mtx, 4.0)):
        rec = read_xsens_export(shared_data / "imu" / name)
        sl = still_segment(rec, seconds)
        real = rest_noise(rec.acc[sl], None if rec.gyro is None else rec.gyro[sl])
        acc, gyro = simulate_rest(model, np.random.default_rng(0), rec.fps, int(8 * rec.fps))
        sim = rest_noise(acc, gyro)
        ratio = real["acc_std"] / sim["acc_std"]
        assert np.all((ratio > 1 / factor) & (ratio < factor)), (name, ratio)
        assert abs(real["gravity"] / GRAVITY - 1) < 0.01, (name, real["gravity"])
        assert abs(sim["gravity"] / GRAVITY - 1) < 0.01, sim["gravity"]
        if real["gyro_std"] is not None:
            g = real["gyro_std"] / sim["gyro_std"]
            assert np.all((g > 1.0) & (g < factor)), (name, g)


def test_on_the_humanoid_with_a_procedural_walk():
    """The real humanoid, playback and a procedural walk (T-pose hold first): the calibration formula
    gives back the skeleton's own FK bone rotations (an oracle independent of MuJoCo's body frames)."""
    from totalcap.sim.studio import humanoid as humanoid_mod, playback
    from totalcap.sim.studio.motions.walking import walking
    from totalcap.sim.core.topology import SENSOR_BONE
    h = humanoid_mod.compile_humanoid()
    mo = walking(h.skeleton, np.random.default_rng(0), seconds=4.0)
    _, G = mo.fk()
    for preset, limit in (("none", 1e-6), ("xsens", None)):
        sim = ImuSimulator(h, preset, np.random.default_rng(1))
        qs, accs = [], []
        for i, d in playback.iter_playback(h, mo):
            f = sim.step(d)
            qs.append(f.quat.copy())
            accs.append(f.acc.copy())
        q_ref, q_ib = sim.calibration()
        idx = [h.skeleton.index(SENSOR_BONE[s]) for s in sim.sensors]
        R_true = ZUP_TO_YUP @ cv.quat_to_mat(G[:, idx]) @ ZUP_TO_YUP.T
        R = cv.quat_to_mat(q_ref) @ cv.quat_to_mat(np.array(qs)) @ np.swapaxes(cv.quat_to_mat(q_ib), -1, -2)
        err = cv.quat_angle(cv.mat_to_quat(R), cv.mat_to_quat(R_true))
        if limit is not None:
            assert err.max() < limit, err.max()
            # the T-pose hold: every sensor reads gravity only
            np.testing.assert_allclose(np.linalg.norm(np.array(accs[5:50]), axis=-1), GRAVITY, atol=1e-3)
        else:
            med = np.degrees(np.median(err[60:]))
            assert 0.3 < med < 5.0, med


def test_fusion_orientation_error_at_rest_has_datasheet_size():
    """Only the fusion's orientation error on: roll/pitch ~ ori_tilt_deg, heading offsets ~ ori_heading_deg."""
    x = IMU_PRESETS["xsens"]
    em = replace(NONE, ori_tilt_deg=x.ori_tilt_deg, ori_heading_deg=x.ori_heading_deg,
                 ori_heading_drift_deg=x.ori_heading_drift_deg, global_heading_deg=0.0)
    names = TC_SENSORS
    rig = sensor_rig(names)
    d = mujoco.MjData(rig.model)
    mujoco.mj_forward(rig.model, d)
    mujoco.mj_inverse(rig.model, d)
    tilt, yaw = [], []
    for seed in range(2):
        sim = ImuSimulator(rig, em, np.random.default_rng(100 + seed))
        for i in range(1800):
            q = sim.step(d).quat                       # true orientation is the identity
            if i % 60 == 0:
                z = cv.quat_rotate(q, [0.0, 0.0, 1.0])
                xg = cv.quat_rotate(q, [1.0, 0.0, 0.0])
                tilt.append(np.arccos(np.clip(z[:, 2], -1, 1)))
                yaw.append(np.arctan2(xg[:, 1], xg[:, 0]))
    tilt, yaw = np.degrees(np.array(tilt)), np.degrees(np.array(yaw))
    # tilt = |(roll, pitch)|, each N(0, s^2): RMS tilt = s * sqrt(2)
    assert 0.75 < np.sqrt(np.mean(tilt ** 2)) / (x.ori_tilt_deg * np.sqrt(2)) < 1.25
    # heading: initial N(0, 1 deg) per sensor plus a 0.05 deg/rts walk (0.27 deg after 30 s)
    assert 0.7 < np.std(yaw) / x.ori_heading_deg < 1.4, np.std(yaw)
    assert np.abs(yaw).max() < 6.0


def test_soft_tissue_oscillator_is_exact_and_larger_on_thighs():
    from scipy.integrate import solve_ivp
    from totalcap.sim.studio.imu import _oscillator
    # exact zero-order-hold step vs a fine ODE solution with the input held over the step
    f, zeta, h = 4.0, 0.5, 1 / 60
    Phi, Gam = _oscillator(np.array([f]), zeta, h)
    w = 2 * np.pi * f
    z, u = np.array([0.01, -0.2]), 3.0
    sol = solve_ivp(lambda t, y: [y[1], -w * w * y[0] - 2 * zeta * w * y[1] - u], (0, h), z, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(Phi[0] @ z + Gam[0] * u, sol.y[:, -1], atol=1e-9)
    # the same motion on a thigh and on the head: the thigh's wobble disturbs its gyro more
    em = replace(NONE, soft_tissue_scale=1.0)
    rig = sensor_rig(("L_UpLeg", "Head"))
    T = 240
    rv = smooth_rotvecs(np.random.default_rng(3), T, 1)
    quat = np.repeat(cv.rotvec_to_quat(rv), 2, axis=1)
    pos = np.zeros((T, 2, 3))
    pos[:, :, 2] = 1.0 + 0.05 * np.sin(2 * np.pi * 2.0 * np.arange(T) / FPS)[:, None]  # bouncing, like gait
    sim = ImuSimulator(rig, em, np.random.default_rng(0))
    dg, da, g0 = [], [], []
    for _, d in play(rig, rig_qpos(pos, quat)):
        f_, c = sim.step(d), read_clean(rig, d, heading=sim.heading)
        g0.append(np.linalg.norm(c.gyro, axis=-1))
        dg.append(np.linalg.norm(f_.gyro - c.gyro, axis=-1))
        da.append(np.linalg.norm(f_.acc - c.acc, axis=-1))
    rms = lambda x: np.sqrt(np.mean(np.array(x) ** 2, axis=0))
    thigh, head = sim.sensors.index("L_UpLeg"), sim.sensors.index("Head")
    assert rms(dg)[thigh] > 2 * rms(dg)[head] > 0
    assert rms(da)[thigh] > rms(da)[head] > 0
    # but it stays an artifact: a fraction of the signal
    assert rms(dg)[thigh] < 0.5 * rms(g0)[thigh], (rms(dg), rms(g0))


def test_floor_disturbance_pulls_the_heading_of_low_sensors_only():
    """Standing on a floor dipole: the fusion's heading converges (low pass, gain 1) to the deflection
    of the horizontal field it sees; a sensor 1.7 m up sees almost nothing."""
    em = replace(NONE, mag_disturbance=0.3, mag_dipoles=8, mag_heading_gain=1.0, global_heading_deg=0.0)
    rig = sensor_rig(("L_Foot", "Head"))
    T = 900                                       # 15 s = 3.75 low-pass time constants
    sim = ImuSimulator(rig, em, np.random.default_rng(9))
    foot, head = sim.sensors.index("L_Foot"), sim.sensors.index("Head")
    pos = np.zeros((T, 2, 3))
    pos[:, :, :2] = sim._dip_pos[0, :2]           # white box: stand on the first dipole
    pos[:, 0, 2], pos[:, 1, 2] = 0.08, 1.7        # rig bodies in the order given: L_Foot, Head
    quat = np.tile([1.0, 0, 0, 0], (T, 2, 1))
    for _, d in play(rig, rig_qpos(pos, quat)):
        f, c = sim.step(d), read_clean(rig, d, heading=sim.heading)
    err = np.degrees(cv.quat_angle(f.quat, c.quat))
    b = cv.quat_rotate(c.quat, f.mag)             # the disturbed field in the global frame
    deflection = np.degrees(np.abs(np.arctan2(b[:, 1], b[:, 0])))
    assert deflection[foot] > 2.0, deflection
    assert abs(err[foot] / deflection[foot] - 1) < 0.05, (err, deflection)   # measured 0.024
    assert err[head] < 0.1, err


def test_switching_one_source_off_leaves_the_other_draws_unchanged():
    rig = sensor_rig(("Pelvis", "Head"))
    d = mujoco.MjData(rig.model)
    mujoco.mj_forward(rig.model, d)
    mujoco.mj_inverse(rig.model, d)
    x = IMU_PRESETS["xsens"]
    runs = {}
    for key, em in (("full", x), ("no_acc", replace(x, acc_noise_ug=0.0, acc_bias_rw_ug=0.0)),
                    ("no_tilt", replace(x, ori_tilt_deg=0.0))):
        sim = ImuSimulator(rig, em, np.random.default_rng(21))
        runs[key] = [sim.step(d) for _ in range(50)]
    g = lambda k, a: np.array([getattr(f, a) for f in runs[k]])
    np.testing.assert_array_equal(g("full", "gyro"), g("no_acc", "gyro"))
    np.testing.assert_array_equal(g("full", "mag"), g("no_acc", "mag"))
    assert not np.array_equal(g("full", "acc"), g("no_acc", "acc"))
    np.testing.assert_array_equal(g("full", "acc"), g("no_tilt", "acc"))
