"""Messy streams (totalcap.sim.preprocess.streams): hand-made glitches, outliers, lags and lengths, detected exactly.

The oracle is a smooth random motion of the 21-joint skeleton through the project's forward
kinematics (ground-truth bone rotations and joint positions), seen by 13 IMUs through random
constant calibration rotations (``q_bone = q_ref ⊗ q_imu ⊗ conj(q_ib)``) with sensor noise.
Glitches are then planted at known frames.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.preprocess.streams import (
    CleanParams,
    StreamReport,
    align_streams,
    angular_speed,
    clean_imu,
    prepare_streams,
    clean_imu_data,
    estimate_lag,
)
from totalcap.sim.core.skeleton import forward_kinematics
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS, default_skeleton

FPS = 60.0


def _random_unit(rng, n):
    return cv.quat_normalize(rng.standard_normal((n, 4)))


def motion(rng, T, amp=0.3, fmax=1.2):
    """Ground truth ``(gt_pos (T,21,3), gt_ori (T,21,4))`` of a smooth random motion."""
    skel = default_skeleton(1.75).subset(list(TC_JOINTS))
    t = np.arange(T) / FPS
    J = len(TC_JOINTS)
    rv = np.zeros((T, J, 3))
    for k in range(3):
        f = rng.uniform(0.2, fmax, (J, 3))
        ph = rng.uniform(0, 2 * np.pi, (J, 3))
        rv += (amp / 3) * np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None])
    root = np.stack([0.5 * np.sin(0.3 * t), 0.3 * t, 0.9 + 0.02 * np.sin(2 * t)], -1)
    return forward_kinematics(skel, root, cv.rotvec_to_quat(rv))


def imu_from_gt(rng, gt_ori, gt_pos, noise_deg=0.3, acc_noise=0.1):
    """IMU quaternions / acc / gyro for the 13 sensors of ``gt_ori`` (T, 21, 4)."""
    T = len(gt_ori)
    bones = [TC_JOINTS.index(SENSOR_BONE[s]) for s in TC_SENSORS]
    q_ref, q_ib = _random_unit(rng, 13), _random_unit(rng, 13)
    G = gt_ori[:, bones]
    q = cv.quat_mul(cv.quat_mul(cv.quat_conj(q_ref)[None], G), q_ib[None])
    q = cv.quat_mul(q, cv.rotvec_to_quat(np.radians(noise_deg) * rng.standard_normal((T, 13, 3))))
    q = np.where(rng.uniform(size=(T, 13, 1)) < 0.05, -q, q)      # sign flips: the same rotation, no glitch
    p = gt_pos[:, bones]
    lin = np.gradient(np.gradient(p, axis=0), axis=0) * FPS**2
    R_sensor = cv.quat_to_mat(cv.quat_mul(cv.quat_mul(q_ref[None], q), cv.quat_conj(q_ib)[None]))
    acc = np.einsum("tsji,tsj->tsi", R_sensor, lin + np.array([0, 0, 9.81])) + acc_noise * rng.standard_normal((T, 13, 3))
    gyro = angular_speed(np.concatenate([q[:1], q]), FPS)[..., None] * np.array([0.6, 0.0, 0.8]) \
        + 0.01 * rng.standard_normal((T, 13, 3))
    return q, acc, gyro


@pytest.fixture(scope="module")
def clean():
    rng = np.random.default_rng(5)
    pos, ori = motion(rng, 900)
    q, acc, gyro = imu_from_gt(rng, ori, pos)
    return {"pos": pos, "ori": ori, "q": q, "acc": acc, "gyro": gyro}


def test_clean_stream_is_left_bit_identical(clean):
    q, acc, gyro = clean["q"], clean["acc"], clean["gyro"]
    mag = np.tile([0.3, 0.0, 0.95], q.shape[:2] + (1,)) + 0.01 * np.random.default_rng(1).standard_normal(acc.shape)
    for dt in (np.float64, np.float32):
        r = clean_imu(q.astype(dt), acc.astype(dt), gyro.astype(dt), mag.astype(dt))
        for a, b in ((r.quat, q), (r.acc, acc), (r.gyro, gyro), (r.mag, mag)):
            assert a.dtype == dt and a.tobytes() == b.astype(dt).tobytes()
        assert r.valid.all() and r.report.issues() == [] and not r.report and r.report.repaired == 0
        assert r.report.summary() == "streams: clean"


def test_startup_glitches_are_detected_exactly_and_hold_the_first_good_sample(clean):
    rng = np.random.default_rng(2)
    q, acc = clean["q"].copy(), clean["acc"].copy()
    n = dict.fromkeys(TC_SENSORS, 0)
    q[:3, 0] = np.nan; n["Head"] = 3                              # NaN before sync
    q[:5, 1] = [1, 0, 0, 0]; n["Sternum"] = 5                     # identity placeholders
    q[:7, 2] = _random_unit(rng, 7); n["Pelvis"] = 7              # garbage orientations
    q[:2, 3] = 0.0; acc[:2, 3] = 0.0; n["L_UpArm"] = 2            # zeros
    q[:10, 4] = _random_unit(rng, 1); n["R_UpArm"] = 10           # a frozen wrong value, then a jump
    acc[:4, 5] = rng.uniform(-150, 150, (4, 3))                   # acc garbage within range...
    q[:4, 5] = _random_unit(rng, 4); n["L_LowArm"] = 4            # ...with garbage orientations
    r = clean_imu(q, acc)
    assert r.report.startup == {s: k for s, k in n.items() if k}
    assert not r.report.outliers and not r.report.jumps and not r.report.invalid
    for s, k in n.items():
        i = TC_SENSORS.index(s)
        assert not r.valid[:k, i].any() and r.valid[k:, i].all()
        if k:
            assert np.degrees(cv.quat_angle(r.quat[:k, i], clean["q"][k, i])).max() < 1e-6
            assert np.array_equal(r.quat[k:, i], q[k:, i])
    assert np.isfinite(r.quat).all() and np.allclose(np.linalg.norm(r.quat, axis=-1), 1)


def test_outliers_and_invalid_samples_detected_exactly_and_repaired(clean):
    rng = np.random.default_rng(3)
    q, acc, gyro = clean["q"].copy(), clean["acc"].copy(), clean["gyro"].copy()
    truth_q, truth_a, truth_g = clean["q"], clean["acc"], clean["gyro"]
    acc[200, 5] = [90.0, 3.0, -2.0]                                           # a knock
    acc[610:612, 2] += [[0, 70, 0], [0, 65, 0]]                               # a 2-sample knock
    q[300, 6] = cv.quat_mul(q[300, 6], cv.axis_angle_to_quat(np.array([0, 1.0, 0]), np.radians(60)))
    q[400:402, 7] = cv.quat_mul(q[400:402, 7], _random_unit(rng, 1)) * [[1], [-1]]  # 2-frame excursion
    gyro[500, 8] = [30.0, -5.0, 0.0]                                          # gyro spike
    q[250, 9] = np.nan                                                        # lost sample
    q[650:653, 10] = [1, 0, 0, 0]                                             # placeholders mid-stream
    acc[700, 11] = [250.0, 0.0, 0.0]                                          # out of range
    # an orientation reset that stays: reported, not repaired
    reset = cv.axis_angle_to_quat(np.array([0, 0, 1.0]), np.radians(45))
    q[800:, 12] = cv.quat_mul(reset, q[800:, 12])
    r = clean_imu(q, acc, gyro)
    rep = r.report
    assert rep.startup == {}
    assert rep.outliers == {"Pelvis": [(610, "acc"), (611, "acc")], "L_LowArm": [(200, "acc")],
                            "R_LowArm": [(300, "quat")], "L_UpLeg": [(400, "quat"), (401, "quat")],
                            "R_UpLeg": [(500, "gyro")]}
    assert rep.invalid == {"L_LowLeg": [250], "R_LowLeg": [650, 651, 652], "L_Foot": [700]}
    assert rep.jumps == {"R_Foot": [800]}
    bad = {(200, 5), (610, 2), (611, 2), (300, 6), (400, 7), (401, 7), (500, 8), (250, 9), (650, 10), (651, 10),
           (652, 10), (700, 11)}
    assert {tuple(x) for x in np.argwhere(~r.valid)} == bad and rep.repaired == len(bad)
    # repaired within tolerance of the clean stream (noise 0.3°, 0.1 m/s²)
    for t, s in [(300, 6), (400, 7), (401, 7), (250, 9), (650, 10), (651, 10), (652, 10)]:
        assert np.degrees(cv.quat_angle(r.quat[t, s], truth_q[t, s])) < 2.0
    for t, s in [(200, 5), (610, 2), (611, 2), (700, 11)]:
        assert np.linalg.norm(r.acc[t, s] - truth_a[t, s]) < 0.5      # measured 0.24
    assert np.linalg.norm(r.gyro[500, 8] - truth_g[500, 8]) < 0.5
    assert np.array_equal(r.quat[800:, 12], q[800:, 12])          # the reset is left alone
    # everything not flagged is bit-identical
    keep = r.valid
    assert np.array_equal(r.quat[keep], q[keep]) and np.array_equal(r.acc[keep], acc[keep])
    d = rep.to_dict()
    json.dumps(d)
    assert d["outliers"]["R_LowArm"] == [[300, "quat"]] and len(d["issues"]) == 9


def test_dead_sensor_and_lost_flags(clean):
    q = clean["q"].copy()
    q[:, 3] = np.nan
    valid = np.ones(q.shape[:2], bool)
    valid[100, 0] = False                                         # flagged lost by the reader/manifest
    r = clean_imu(q, clean["acc"], valid=valid)
    assert r.report.dead == ["L_UpArm"] and not r.valid[:, 3].any()
    assert r.report.invalid == {"Head": [100]} and not r.valid[100, 0]
    assert np.degrees(cv.quat_angle(r.quat[100, 0], q[100, 0])) < 2.0


@pytest.mark.parametrize("lag", [0, 1, 2, 3, -2])
def test_lag_is_found_exactly_from_orientations_and_positions(clean, lag):
    q, ori, pos = clean["q"], clean["ori"], clean["pos"]
    # IMU late by `lag`: IMU frame j + lag = gt frame j; the IMU also runs 7 frames longer
    ext = np.concatenate([q[:1].repeat(max(lag, 0), 0), q]) if lag >= 0 else q[-lag:]
    ext = np.concatenate([ext, ext[-1:].repeat(7, 0)])
    gt_o, gt_p = ori[:800], pos[:800]
    e = estimate_lag(ext, gt_ori=gt_o)
    assert e.frames == lag and e.method == "orientation" and e.corr > 0.9 and e.corr > e.runner_up
    e = estimate_lag(ext, gt_pos=gt_p)
    assert e.frames == lag and e.method == "positions" and e.corr > 0.6
    assert set(e.sensors) == set(TC_SENSORS) - {"Head", "L_Foot", "R_Foot"}
    al = align_streams({"gt": len(gt_o), "imu": len(ext)}, "auto", lag=e.frames)
    g = al.slices
    # aligned: the IMU recovers the ground-truth speeds frame for frame
    w_imu = angular_speed(ext[g["imu"]])
    w_gt = angular_speed(gt_o[g["gt"]][:, [TC_JOINTS.index(SENSOR_BONE[s]) for s in TC_SENSORS]])
    assert np.corrcoef(w_imu.ravel(), w_gt.ravel())[0, 1] > 0.8          # raw, unsmoothed speeds


def test_lag_with_end_alignment_hypothesis(clean):
    """Streams that end together: the IMU has 40 extra frames at the start and lags 2 more."""
    q, ori = clean["q"], clean["ori"]
    gt = ori[100:700]
    imu = q[100 - 42:700 - 2]          # IMU frame j + 42 = gt frame j; lengths 640 vs 600
    e = estimate_lag(imu, gt_ori=gt, search="both")
    assert e.frames == 42
    assert estimate_lag(imu, gt_ori=gt, search="start").frames != 42   # outside a +-10 search around 0
    al = align_streams({"gt": 600, "imu": 640}, "end", lag=2)
    assert al.offsets == {"gt": 0, "imu": 42} and al.num_frames == 598


def test_align_streams_rules():
    L = {"gt": 100, "imu": 103, "video": 101}
    al = align_streams(L, "start")
    assert al.num_frames == 100 and al.offsets == {"gt": 0, "imu": 0, "video": 0}
    assert al.dropped == {"gt": (0, 0), "imu": (0, 3), "video": (0, 1)}
    al = align_streams(L, "end")
    assert al.num_frames == 100 and al.offsets == {"gt": 0, "imu": 3, "video": 1}
    al = align_streams(L, "start", lag=2)
    assert al.offsets == {"gt": 0, "imu": 2, "video": 0} and al.num_frames == 100
    al = align_streams(L, "start", lag=-2)        # IMU early: its frame j - 2 is gt frame j
    assert al.offsets == {"gt": 2, "imu": 0, "video": 2} and al.num_frames == 98
    al = align_streams(L, "end", lag={"imu": 1, "video": -1})
    assert al.offsets == {"gt": 0, "imu": 4, "video": 0} and al.num_frames == 99
    for s, sl in al.slices.items():
        assert sl.stop - sl.start == al.num_frames and sl.stop <= L[s]
    rep = StreamReport()
    align_streams(L, "auto", lag={"imu": 3}, report=rep)
    assert rep.lengths == L and rep.alignment["offsets"] == {"gt": 0, "imu": 3, "video": 0}
    assert any("unequal lengths" in i for i in rep.issues())
    with pytest.raises(ValueError, match="auto"):
        align_streams(L, "auto")
    with pytest.raises(ValueError, match="rule"):
        align_streams(L, "middle")
    assert align_streams({"gt": 50, "imu": 50}, "start").dropped == {"gt": (0, 0), "imu": (0, 0)}


def test_clean_imu_data_on_an_imu_record(clean):
    from totalcap.sim.formats.totalcapture import ImuData

    q = clean["q"].copy()
    q[0, 2] = np.nan
    imu = ImuData(TC_SENSORS, q, clean["acc"], None, None, np.isfinite(q).all(-1))
    out, rep = clean_imu_data(imu)
    assert isinstance(out, ImuData) and out.gyro is None and rep.startup == {"Pelvis": 1}
    assert not out.valid[0, 2] and np.isfinite(out.quat).all()


def test_params_change_the_verdict(clean):
    acc = clean["acc"].copy()
    acc[200, 5] += [30.0, 0, 0]
    assert clean_imu(clean["q"], acc).report.outliers == {}                       # below the 40 m/s² floor
    r = clean_imu(clean["q"], acc, params=CleanParams(acc_spike=20.0))
    assert r.report.outliers == {"L_LowArm": [(200, "acc")]}


@pytest.mark.parametrize("name", ["xsens_mtmanager_tibia_r_100hz.txt", "xsens_quat_acc_gyr_mag_50hz.txt"])
def test_real_xsens_recording_is_clean_then_planted_glitches_are_found(shared_data, name):
    """A real MT Manager recording (a tibia during gait; a hand-held sensor) has nothing to
    report; the same recording with a planted knock and a one-frame orientation jump has
    exactly those."""
    path = shared_data / "imu" / name
    from totalcap.sim.formats.xsens import read_xsens_export

    rec = read_xsens_export(path)
    q, a = rec.quat[:, None], rec.acc[:, None]
    g = None if rec.gyro is None else rec.gyro[:, None]
    p = CleanParams(jump_deg=20.0 * 60.0 / rec.fps)          # the same 1200°/s at this rate
    r = clean_imu(q, a, g, names=("imu",), params=p)
    assert not r.report and r.quat.tobytes() == q.tobytes() and r.acc.tobytes() == a.tobytes()
    q2, a2 = q.copy(), a.copy()
    a2[400, 0] = [90.0, 0.0, 0.0]
    q2[700, 0] = cv.quat_mul(q2[700, 0], cv.axis_angle_to_quat(np.array([1.0, 0, 0]), np.radians(45)))
    r = clean_imu(q2, a2, g, names=("imu",), params=p)
    assert r.report.outliers == {"imu": [(400, "acc"), (700, "quat")]} and r.report.issues()[0].startswith("imu:")
    assert np.degrees(cv.quat_angle(r.quat[700, 0], q[700, 0])) < 0.3     # measured 0.14
    assert np.linalg.norm(r.acc[400, 0] - a[400, 0]) < 0.5                # measured 0.26


def test_absent_channel_is_not_a_lost_sample(clean):
    """An export without magnetometer (NaN throughout, so the reader's valid is False
    everywhere) is an absent channel: nothing lost, nothing reported, mag left as it is."""
    q, acc = clean["q"], clean["acc"]
    mag = np.full(acc.shape, np.nan)
    mag[:, :6] = [0.3, 0.0, 0.95]
    valid = np.isfinite(mag).all(-1)
    valid[50, 0] = False                      # and one genuinely lost sample, a NaN quaternion
    q = q.copy()
    q[50, 0] = np.nan
    r = clean_imu(q, acc, None, mag, valid=valid)
    assert r.report.absent == {s: ["mag"] for s in TC_SENSORS[6:]} and r.report.issues() == \
        ["Head: 1 invalid sample(s) at frames 50"]
    assert r.valid.sum() == r.valid.size - 1 and np.isnan(r.mag[:, 6:]).all()


@pytest.mark.slow
def test_on_a_simulated_recording_against_its_manifest(tmp_path):
    """The simulator's IMU lags the cameras by a known time offset and loses known packets:
    estimate_lag finds round(offset × fps) and clean_imu reports exactly the lost samples."""
    from totalcap.sim.formats.totalcapture import load_sequence
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards, run_shard

    cfg = GenerateConfig(out=str(tmp_path), subjects=1, resolution=(64, 36), max_frames=300, seconds=6.0,
                         seed=3, imu_noise="xsens")
    shard = next(s for s in plan_shards(cfg)[0] if s.seq.startswith("walking"))
    rec = run_shard(cfg, shard)
    seq = load_sequence(tmp_path, shard.subject, shard.seq)
    off = rec["imu"]["time_offset_s"] * seq.fps
    e = estimate_lag(seq.imu.quat, gt_ori=seq.gt_ori, names=seq.imu.names, valid=seq.imu.valid)
    print("time offset %.2f frames, estimated %d (%.2f), corr %.3f" % (off, e.frames, e.subframe, e.corr))
    # the simulated soft tissue (a damped 6-15 Hz mount) adds its own mechanical delay to the
    # clock offset: the estimate may exceed the offset by up to a frame, never fall short
    assert off - 0.5 <= e.frames <= off + 1.5 and off - 0.5 <= e.subframe <= off + 1.5 and e.corr > 0.9
    # lost packets hold the previous sample on disk; the manifest (written by generate(), not by
    # run_shard alone) flags them: flag them the same way here
    valid = np.ones(seq.imu.valid.shape, bool)
    for t, s in rec["imu"]["lost_frames"]:
        valid[t, seq.imu.names.index(s)] = False
    # orientations only: the simulated accelerometer is not an MTw's (no range, no SDI averaging:
    # kinematic heel strikes read single samples of up to 400 m/s²), so its checks are off here
    p = CleanParams(acc_spike=np.inf, acc_max=np.inf)
    r = clean_imu(seq.imu.quat, seq.imu.acc, valid=valid, names=seq.imu.names, params=p)
    assert not r.report.outliers and not r.report.startup and not r.report.jumps and not r.report.dead
    lost = {}
    for t, s in rec["imu"]["lost_frames"]:
        lost.setdefault(s, []).append(t)
    assert r.report.invalid == {s: sorted(v) for s, v in lost.items()}


def test_prepare_streams_cleans_measures_and_aligns(clean):
    from totalcap.sim.formats.totalcapture import ImuData

    q, ori = clean["q"], clean["ori"]
    raw = np.concatenate([q[:1].repeat(2, 0), q])[:850]          # IMU 2 frames late, 850 frames
    raw[:4, 1] = [1, 0, 0, 0]                                     # and a sensor syncing late
    imu = ImuData(TC_SENSORS, raw, np.full(raw.shape[:2] + (3,), [0, 0, 9.81]) + 0.01 * np.arange(850)[:, None, None],
                  None, None, np.ones(raw.shape[:2], bool))
    L = {"gt": 800, "gt_ori": 800, "imu": 850, "video": 801}
    al, out, rep = prepare_streams(L, imu=imu, gt_ori=ori[:800], rule="auto")
    assert rep.lag["frames"] == 2 and al.offsets == {"gt": 0, "gt_ori": 0, "imu": 2, "video": 0}
    assert rep.startup == {"Sternum": 4} and out.quat.shape == raw.shape and al.num_frames == 800
    assert json.dumps(rep.to_dict())
    al, out, rep = prepare_streams(L, imu=imu, rule="auto", lag=1)
    assert al.offsets["imu"] == 1 and "aligned by 'start' with lag 1" in rep.summary()
    al, out, rep = prepare_streams(L, imu=imu, rule="end", clean=False)
    assert al.offsets == {"gt": 0, "gt_ori": 0, "imu": 50, "video": 1} and rep.startup == {}
    assert out is imu
