"""``totalcap import-xsens``: MT Manager exports -> a 60 Hz TotalCapture ``.sensors`` stream.

Oracles: exports written here from an analytic rotation (constant angular velocity, so the
slerp-resampled quaternion is known exactly at any time), packet counters with an offset and a
gap, and the real OpenSense exports in shared/data (resampled samples that coincide with input
samples must equal them).
"""
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from totalcap.sim.formats import xsens as imp
from totalcap.cli import main
from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError
from totalcap.sim.formats.totalcapture import load_sequence, read_sensors
from totalcap.sim.core.topology import TC_SENSORS

AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
RATE = 1.3  # rad/s


def truth_quat(t, q0):
    return cv.quat_mul(cv.axis_angle_to_quat(np.broadcast_to(AXIS, (len(t), 3)), RATE * t), q0)


def write_export(path, counters, fps=100.0, q0=(1.0, 0, 0, 0), gyro=True):
    """An MT Manager-like export; the rotation is a function of the counter (shared clock)."""
    t = np.asarray(counters, float) / fps
    q = truth_quat(t, np.asarray(q0, float))
    acc = np.stack([np.sin(t), np.cos(t), 9.81 + 0 * t], -1)
    cols = ["PacketCounter", "Acc_X", "Acc_Y", "Acc_Z"] + (["Gyr_X", "Gyr_Y", "Gyr_Z"] if gyro else []) \
        + ["Quat_w", "Quat_x", "Quat_y", "Quat_z"]
    lines = ["// Start Time: 0", f"// Update Rate: {fps:.1f}Hz", "// Filter Profile: human (46.1)", "\t".join(cols)]
    for i, c in enumerate(counters):
        vals = [f"{c % 65536:05d}"] + [f"{v:.6f}" for v in acc[i]]
        if gyro:
            vals += [f"{v:.6f}" for v in AXIS * RATE]
        vals += [f"{v:.6f}" for v in q[i]]
        lines.append("\t".join(vals) + "\t")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_alignment_resampling_and_gaps(tmp_path):
    a = write_export(tmp_path / "MT_0123_00B40001.txt", np.arange(10, 310))              # 3 s at 100 Hz
    c = np.concatenate([np.arange(22, 150), np.arange(175, 330)])                       # 250 ms lost
    b = write_export(tmp_path / "MT_0123_00B40002.txt", c, q0=cv.axis_angle_to_quat(np.array([0, 0, 1.0]),
                                                                                     np.array(0.7)), gyro=False)
    mp = tmp_path / "map.txt"
    mp.write_text("# sensor -> file\nPelvis: 00B40001\nLeftLeg = MT_0123_00B40002.txt\n")
    out = tmp_path / "ds"
    assert main(["import-xsens", "--map", str(mp), "--out", str(out), str(a), str(b)]) == 0
    f = out / "S1" / "recording1" / "recording1_Xsens_AuxFields.sensors"
    imu = read_sensors(f)
    assert imu.names == TC_SENSORS
    # common span on the shared counter: counters 22..309 -> 2.87 s -> 173 frames at 60 Hz
    T = imu.num_frames
    assert T == int(np.floor((309 - 22) / 100 * 60 + 1e-6)) + 1
    t = 0.22 + np.arange(T) / 60.0
    ip, il = TC_SENSORS.index("Pelvis"), TC_SENSORS.index("L_LowLeg")
    # slerp of a constant-rate rotation is exact (up to the export's 6 decimals)
    assert np.degrees(cv.quat_angle(imu.quat[:, ip], truth_quat(t, np.array([1.0, 0, 0, 0])))).max() < 2e-4  # measured 9.0e-5
    ok = np.isfinite(imu.quat[:, il]).all(-1)
    q0b = cv.axis_angle_to_quat(np.array([0, 0, 1.0]), np.array(0.7))
    assert np.degrees(cv.quat_angle(imu.quat[ok, il], truth_quat(t[ok], q0b))).max() < 2e-4     # measured 8.7e-5
    # the gap (counters 150..174 missing: 1.49 s < t < 1.75 s) is written as lost samples
    in_gap = (t > 1.49 + 1e-9) & (t < 1.75 - 1e-9)
    np.testing.assert_array_equal(~ok, in_gap)
    assert not imu.valid[in_gap, il].any()
    # linear channels: acc follows sin/cos of the counter clock; the tibia export has no gyro -> nan
    np.testing.assert_allclose(imu.acc[:, ip, 0], np.sin(t), atol=2.5e-5)     # measured 1.1e-5
    assert np.isnan(imu.gyro[:, il]).all() and np.allclose(imu.gyro[:, ip], AXIS * RATE, atol=1e-6)
    # sensors not in the map are nan throughout; provenance is written beside
    others = [i for i in range(13) if i not in (ip, il)]
    assert np.isnan(imu.quat[:, others]).all()
    info = json.loads((f.parent / "recording1_import_xsens.json").read_text())
    assert info["alignment"] == "packet counter" and "Head" in info["missing_sensors"]


def test_imported_recording_runs_through_the_estimator(tmp_path):
    files = [write_export(tmp_path / f"MT_{i}.txt", np.arange(0, 200)) for i in range(2)]
    mp = tmp_path / "map.json"
    mp.write_text(json.dumps({"Pelvis": "MT_0.txt", "Sternum": "MT_1.txt"}))
    assert main(["import-xsens", "--map", str(mp), "--out", str(tmp_path / "ds"), "--subject", "s2",
                 "--seq", "walk1"] + [str(f) for f in files]) == 0
    from totalcap.estimator.inertial import estimate_sequence

    seq = load_sequence(tmp_path / "ds", "S2", "walk1")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        r = estimate_sequence(seq, root=None)
    msgs = " ".join(str(x.message) for x in w)
    assert "L_Foot" in msgs and "not observable" in msgs
    assert set(r.missing) == set(TC_SENSORS) - {"Pelvis", "Sternum"}
    assert np.isfinite(r.joints).all() and r.errors is None
    assert r.info["bone_lengths"].startswith("default")
    # samples without mag are not lost samples: the orientation is there
    assert not r.lost[:, [TC_SENSORS.index("Pelvis"), TC_SENSORS.index("Sternum")]].any()


def test_map_errors(tmp_path, capsys):
    a = write_export(tmp_path / "MT_00B40001.txt", np.arange(0, 50))
    b = write_export(tmp_path / "MT_00B40002.txt", np.arange(0, 50))
    bad = tmp_path / "bad.txt"
    bad.write_text("Pelvis 00B40001\nKnee 00B40002\n")
    with pytest.raises(FormatError, match=r"bad.txt:2: .*unknown sensor or bone 'Knee'"):
        imp.read_sensor_map(bad)
    amb = tmp_path / "amb.txt"
    amb.write_text("Pelvis 00B4000\n")
    with pytest.raises(FormatError, match="several files"):
        imp.resolve_files(amb, imp.read_sensor_map(amb), [a, b])
    dup = tmp_path / "dup.json"
    dup.write_text('{"Pelvis": "MT_00B40001.txt", "hips": "MT_00B40002.txt"}')
    with pytest.raises(FormatError, match="listed twice"):
        imp.read_sensor_map(dup)
    # through the CLI: message, status 2, no traceback
    assert main(["import-xsens", "--map", str(bad), "--out", str(tmp_path / "o"), str(a), str(b)]) == 2
    err = capsys.readouterr().err
    assert "Knee" in err and "Traceback" not in err
    assert main(["import-xsens", "--map", str(amb), "--out", str(tmp_path / "o"), "--seq", "Bad_Name", str(a)]) == 2


def test_real_opensense_exports(shared_data, tmp_path):
    """Two real MTw exports (100 Hz, Mat[r][c] orientation, acc only) -> 60 Hz; output samples at
    times shared with the input (every 50 ms) equal the input samples."""
    from totalcap.sim.formats.xsens import read_xsens_export

    imu_dir = shared_data / "imu"
    pel, tib = imu_dir / "xsens_mtmanager_pelvis_100hz.txt", imu_dir / "xsens_mtmanager_tibia_r_100hz.txt"
    mp = tmp_path / "map.json"
    mp.write_text(json.dumps({"Pelvis": "pelvis", "R_LowLeg": "tibia_r"}))
    assert main(["import-xsens", "--map", str(mp), "--out", str(tmp_path), str(pel), str(tib)]) == 0
    imu = read_sensors(tmp_path / "S1" / "recording1" / "recording1_Xsens_AuxFields.sensors")
    recs = {n: read_xsens_export(p) for n, p in (("Pelvis", pel), ("R_LowLeg", tib))}
    assert recs["Pelvis"].counter[0] == recs["R_LowLeg"].counter[0]          # recorded together
    span = min(r.counter[-1] for r in recs.values()) - recs["Pelvis"].counter[0]
    assert imu.num_frames == int(np.floor(span * 0.6 + 1e-6)) + 1
    for name, rec in recs.items():
        i = TC_SENSORS.index(name)
        q = imu.quat[:, i]
        k = np.arange(0, len(q), 3)                               # 60 Hz frame 3k = 100 Hz sample 5k
        assert np.degrees(cv.quat_angle(q[k], rec.quat[5 * k // 3])).max() < 2.5e-6   # measured 1.0e-6
        np.testing.assert_allclose(imu.acc[k, i], rec.acc[5 * k // 3], atol=1e-6)
        # gravity check through the resampled stream: R acc is vertical, ~9.8 m/s²
        g = cv.quat_rotate(q, imu.acc[:, i])
        assert abs(np.median(g[:, 2]) - 9.8) < 0.08       # measured 0.037
