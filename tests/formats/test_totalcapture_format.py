"""TotalCapture file formats: hand-typed real-format snippets, round trips, discovery, alignment."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import look_at
from totalcap.sim.formats.calibration import write_calibration
from totalcap.sim.core.errors import FormatError
from totalcap.sim.formats import totalcapture as tc
from totalcap.sim.formats.mattes import MatteReader, MatteWriter, read_matte_video, write_matte_video
from totalcap.sim.core.topology import TC_JOINTS, TC_SENSORS

# --------------------------------------------------------------------------------------
# Snippets in the real formats (typed by hand; positions in inches, Vicon Y up)
# --------------------------------------------------------------------------------------
HEADER = "\t".join(TC_JOINTS) + "\t\n"
POS_TXT = HEADER + (
    "11.81102 38.58268 7.87402\t11.81102 41.33858 7.87402\t11.81102 45.47244 7.87402\t11.81102 49.60630 7.87402\t"
    "11.81102 53.74016 7.87402\t11.81102 57.18504 7.87402\t11.81102 62.00787 7.87402\t11.81102 56.15157 9.25197\t"
    "11.81102 56.15157 16.83071\t11.81102 56.15157 29.64567\t11.81102 56.15157 39.70472\t11.81102 56.15157 6.49606\t"
    "11.81102 56.15157 -1.08268\t11.81102 56.15157 -13.89764\t11.81102 56.15157 -23.95669\t"
    "11.81102 36.51575 11.45669\t11.81102 19.63583 11.45669\t11.81102 2.68701 11.45669\t11.81102 36.51575 4.29134\t"
    "11.81102 19.63583 4.29134\t11.81102 2.68701 4.29134\t\n"
    "12.20472 38.58268 7.87402\t12.20472 41.33858 7.87402\t12.20472 45.47244 7.87402\t12.20472 49.60630 7.87402\t"
    "12.20472 53.74016 7.87402\t12.20472 57.18504 7.87402\t12.20472 62.00787 7.87402\t12.20472 56.15157 9.25197\t"
    "12.20472 56.15157 16.83071\t12.20472 56.15157 29.64567\t12.20472 56.15157 39.70472\t12.20472 56.15157 6.49606\t"
    "12.20472 56.15157 -1.08268\t12.20472 56.15157 -13.89764\t12.20472 56.15157 -23.95669\t"
    "12.20472 36.51575 11.45669\t12.20472 19.63583 11.45669\t12.20472 2.68701 11.45669\t12.20472 36.51575 4.29134\t"
    "12.20472 19.63583 4.29134\t12.20472 2.68701 4.29134\t\n"
)
# Frame 1: every joint at rest except Hips, 45° about the Vicon up axis Y (x y z w reading),
# and Head, whose field reads "0.2588190451 0 0 0.9659258263".
_ID = "0 0 0 1"
ORI_TXT = HEADER + "\t".join(["0 0.3826834324 0 0.9238795325"] + [_ID] * 5 + ["0.2588190451 0 0 0.9659258263"]
                             + [_ID] * 14) + "\t\n" + "\t".join([_ID] * 21) + "\t\n"

XSENS_TXT = """13\t2
1
Head\t0.707107 0.000000 0.000000 0.707107 0.120000 -0.050000 9.810000
Sternum\t0.999848 0.000000 0.017452 0.000000 0.010000 0.000000 9.800000
Pelvis\t1.000000 0.000000 0.000000 0.000000 0.000000 0.020000 9.820000
L_UpArm\t0.500000 0.500000 0.500000 0.500000 9.790000 0.100000 -0.200000
R_UpArm\t0.500000 -0.500000 0.500000 -0.500000 -9.790000 0.100000 0.200000
L_LowArm\t0.500000 0.500000 0.500000 0.500000 9.780000 0.300000 -0.100000
R_LowArm\t0.500000 -0.500000 0.500000 -0.500000 -9.780000 0.300000 0.100000
L_UpLeg\t0.000000 0.000000 1.000000 0.000000 0.000000 0.000000 -9.810000
R_UpLeg\t0.000000 0.000000 1.000000 0.000000 0.000000 0.000000 -9.810000
L_LowLeg\t0.000000 0.000000 1.000000 0.000000 0.100000 0.000000 -9.800000
R_LowLeg\t0.000000 0.000000 1.000000 0.000000 -0.100000 0.000000 -9.800000
L_Foot\t0.707107 0.000000 -0.707107 0.000000 9.810000 0.000000 0.000000
R_Foot\t0.707107 0.000000 -0.707107 0.000000 9.810000 0.000000 0.000000
2
Head\t0.707107 0.000000 0.000000 0.707107 0.130000 -0.040000 9.800000
Sternum\t0.999848 0.000000 0.017452 0.000000 0.020000 0.000000 9.810000
Pelvis\t1.000000 0.000000 0.000000 0.000000 0.000000 0.010000 9.830000
L_UpArm\t0.500000 0.500000 0.500000 0.500000 9.800000 0.100000 -0.200000
R_UpArm\t0.500000 -0.500000 0.500000 -0.500000 -9.800000 0.100000 0.200000
L_LowArm\t0.500000 0.500000 0.500000 0.500000 9.770000 0.300000 -0.100000
R_LowArm\t0.500000 -0.500000 0.500000 -0.500000 -9.770000 0.300000 0.100000
L_UpLeg\t0.000000 0.000000 1.000000 0.000000 0.000000 0.000000 -9.810000
R_UpLeg\t0.000000 0.000000 1.000000 0.000000 0.000000 0.000000 -9.810000
L_LowLeg\t0.000000 0.000000 1.000000 0.000000 0.100000 0.000000 -9.800000
R_LowLeg\t0.000000 0.000000 1.000000 0.000000 -0.100000 0.000000 -9.800000
L_Foot\t0.707107 0.000000 -0.707107 0.000000 9.810000 0.000000 0.000000
R_Foot\t0.707107 0.000000 -0.707107 0.000000 9.800000 0.000000 0.000000
"""

# AuxFields: quat w x y z, acc, gyro, mag (one frame typed; the sensors in a shuffled order)
AUX_TXT = """13\t1
1
Pelvis\t1.0 0.0 0.0 0.0\t0.0 0.02 9.82\t0.01 -0.02 0.03\t0.45 0.02 -0.89
Head\t0.707107 0.0 0.0 0.707107\t0.12 -0.05 9.81\t0.5 0.0 0.0\t0.0 -0.45 -0.89
Sternum\t0.999848 0.0 0.017452 0.0\t0.01 0.0 9.8\t0.0 0.0 0.0\t0.44 0.0 -0.9
L_UpArm\t0.5 0.5 0.5 0.5\t9.79 0.1 -0.2\t0.0 0.1 0.0\t0.1 0.2 0.97
R_UpArm\t0.5 -0.5 0.5 -0.5\t-9.79 0.1 0.2\t0.0 -0.1 0.0\t0.1 -0.2 0.97
L_LowArm\t0.5 0.5 0.5 0.5\t9.78 0.3 -0.1\t0.2 0.0 0.0\t0.1 0.2 0.97
R_LowArm\t0.5 -0.5 0.5 -0.5\t-9.78 0.3 0.1\t-0.2 0.0 0.0\t0.1 -0.2 0.97
L_UpLeg\t0.0 0.0 1.0 0.0\t0.0 0.0 -9.81\t0.0 0.0 0.1\t0.45 0.0 0.89
R_UpLeg\t0.0 0.0 1.0 0.0\t0.0 0.0 -9.81\t0.0 0.0 -0.1\t0.45 0.0 0.89
L_LowLeg\t0.0 0.0 1.0 0.0\t0.1 0.0 -9.8\t0.0 0.0 0.0\t0.45 0.0 0.89
R_LowLeg\t0.0 0.0 1.0 0.0\t-0.1 0.0 -9.8\t0.0 0.0 0.0\t0.45 0.0 0.89
L_Foot\t0.707107 0.0 -0.707107 0.0\t9.81 0.0 0.0\t0.0 0.0 0.0\t-0.89 0.0 0.45
R_Foot\t0.707107 0.0 -0.707107 0.0\t9.81 0.0 0.0\t0.0 0.0 0.0\t-0.89 0.0 0.45
"""

CALIB_TXT = """13
Head -0.698693 -0.000693276 0.030256 0.714781
Sternum 0.0 0.0 0.0 1.0
Pelvis 0.0 0.0 0.7071067812 0.7071067812
L_UpArm 0.0 0.0 0.0 1.0
R_UpArm 0.0 0.0 0.0 1.0
L_LowArm 0.0 0.0 0.0 1.0
R_LowArm 0.0 0.0 0.0 1.0
L_UpLeg 0.0 0.0 0.0 1.0
R_UpLeg 0.0 0.0 0.0 1.0
L_LowLeg 0.0 0.0 0.0 1.0
R_LowLeg 0.0 0.0 0.0 1.0
L_Foot 0.0 0.0 0.0 1.0
R_Foot 0.00848931 -0.987702 0.154796 -0.020277
"""


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _cams(n=2, w=64, h=48):
    return [look_at(f"cam{i + 1}", (4 * np.cos(i), 4 * np.sin(i), 2.0), (0, 0, 1), w, h, 60.0) for i in range(n)]


# --------------------------------------------------------------------------------------
# Ground truth
# --------------------------------------------------------------------------------------
def test_gt_pos_snippet_inches_yup_to_metres_zup(tmp_path):
    p = tc.read_gt_pos(_write(tmp_path / "gt_skel_gbl_pos.txt", POS_TXT))
    assert p.shape == (2, 21, 3)
    # Vicon (x, y_up, z) inches -> internal (x, -z, y) metres
    np.testing.assert_allclose(p[0, 0], np.array([11.81102, -7.87402, 38.58268]) * 0.0254, atol=1e-12)
    np.testing.assert_allclose(p[1, TC_JOINTS.index("LeftFoot")], np.array([12.20472, -4.29134, 2.68701]) * 0.0254,
                               atol=1e-12)
    # the left side of the body is +Y internal in this rest pose
    assert p[0, TC_JOINTS.index("LeftHand"), 1] > 0.5 > -0.5 > p[0, TC_JOINTS.index("RightHand"), 1]


def test_gt_pos_header_decides_columns(tmp_path):
    names = list(TC_JOINTS)
    names[0], names[1] = names[1], names[0]
    lines = POS_TXT.splitlines()
    f = lines[1].split("\t")
    f[0], f[1] = f[1], f[0]
    text = "\t".join(n.lower() for n in names) + "\t\n" + "\t".join(f) + "\n"
    p = tc.read_gt_pos(_write(tmp_path / "g.txt", text))
    np.testing.assert_allclose(p[0, 0, 2], 38.58268 * 0.0254, atol=1e-12)  # Hips still first


def test_gt_ori_both_quaternion_readings(tmp_path):
    path = _write(tmp_path / "gt_skel_gbl_ori.txt", ORI_TXT)
    xyzw = tc.read_gt_ori(path, "xyzw", "rest-identity")
    wxyz = tc.read_gt_ori(path, "wxyz", "rest-identity")
    assert xyzw.shape == wxyz.shape == (2, 21, 4)
    s = np.sin(np.pi / 8)
    # 45° about Vicon Y (up) is 45° about internal Z (up)
    np.testing.assert_allclose(cv.quat_canonical(xyzw[0, 0]), [np.cos(np.pi / 8), 0, 0, s], atol=1e-9)
    np.testing.assert_allclose(cv.quat_angle(xyzw[1]), 0.0, atol=1e-9)  # "0 0 0 1" is the identity
    # Head: x y z w = 30° about Vicon X = internal X
    np.testing.assert_allclose(cv.quat_canonical(xyzw[0, 6]), [np.cos(np.pi / 12), np.sin(np.pi / 12), 0, 0],
                               atol=1e-9)
    # read w x y z: "0 0 0 1" is 180° about Vicon Z = internal -Y
    np.testing.assert_allclose(cv.quat_angle(wxyz[1], np.array([0.0, 0, -1, 0])), 0.0, atol=1e-9)
    # Head as w x y z: w=0.2588, z=0.9659: 150° about Vicon Z = 150° about internal -Y
    np.testing.assert_allclose(cv.quat_angle(wxyz[0, 6], cv.axis_angle_to_quat([0, -1, 0], 5 * np.pi / 6)), 0.0,
                               atol=1e-9)


def test_gt_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    pos = rng.uniform(-3, 3, (7, 21, 3))
    quat = cv.quat_normalize(rng.normal(size=(7, 21, 4)))
    for order in tc.QUAT_ORDERS:
        tc.write_ground_truth(tmp_path / order, pos, quat, order)
        lines = (tmp_path / order / "gt_skel_gbl_pos.txt").read_text().splitlines()
        assert lines[0] == "\t".join(TC_JOINTS) + "\t" and lines[1].endswith("\t") and len(lines) == 8
        np.testing.assert_allclose(tc.read_gt_pos(tmp_path / order / "gt_skel_gbl_pos.txt"), pos, rtol=0, atol=1e-9)
        back = tc.read_gt_ori(tmp_path / order / "gt_skel_gbl_ori.txt", order)
        assert np.max(cv.quat_angle(back, quat)) < 1e-9
    # the two readings of one file are different rotations
    other = tc.read_gt_ori(tmp_path / "xyzw" / "gt_skel_gbl_ori.txt", "wxyz")
    assert np.median(cv.quat_angle(other, quat)) > 0.1


def test_gt_errors_name_file_line_field(tmp_path):
    bad = POS_TXT.replace("12.20472 56.15157 -1.08268", "12.20472 oops -1.08268")
    with pytest.raises(FormatError) as e:
        tc.read_gt_pos(_write(tmp_path / "gt_skel_gbl_pos.txt", bad))
    assert e.value.line == 3 and "LeftArm" in str(e.value) and "gt_skel_gbl_pos.txt" in str(e.value)
    short = POS_TXT.replace("11.81102 2.68701 4.29134\t\n", "11.81102 2.68701\t\n")
    with pytest.raises(FormatError, match="LeftFoot: expected 3 numbers"):
        tc.read_gt_pos(_write(tmp_path / "b.txt", short))
    with pytest.raises(FormatError, match="joints missing"):
        tc.read_gt_pos(_write(tmp_path / "c.txt", POS_TXT.replace("Spine3", "Chest")))
    with pytest.raises(FormatError, match="not a unit quaternion"):
        tc.read_gt_ori(_write(tmp_path / "d.txt", ORI_TXT.replace("0 0.3826834324 0 0.9238795325", "0 0 0 2")))


# --------------------------------------------------------------------------------------
# IMU stream and calibration
# --------------------------------------------------------------------------------------
def test_xsens_sensors_snippet(tmp_path):
    imu = tc.read_sensors(_write(tmp_path / "s1_acting1_Xsens.sensors", XSENS_TXT))
    assert imu.names == TC_SENSORS and imu.quat.shape == (2, 13, 4) and imu.acc.shape == (2, 13, 3)
    assert imu.gyro is None and imu.mag is None and imu.valid.all()
    np.testing.assert_allclose(imu.quat[0, 0], np.array([1, 0, 0, 1]) / np.sqrt(2), atol=1e-6)  # w x y z
    np.testing.assert_allclose(imu.acc[1, TC_SENSORS.index("R_Foot")], [9.8, 0, 0])
    np.testing.assert_allclose(imu.acc[0, TC_SENSORS.index("Pelvis")], [0.0, 0.02, 9.82])


def test_auxfields_sensors_snippet_reordered(tmp_path):
    imu = tc.read_sensors(_write(tmp_path / "acting1_Xsens_AuxFields.sensors", AUX_TXT))
    assert imu.names == TC_SENSORS and imu.quat.shape == (1, 13, 4)
    h, p = TC_SENSORS.index("Head"), TC_SENSORS.index("Pelvis")
    np.testing.assert_allclose(imu.gyro[0, h], [0.5, 0, 0])
    np.testing.assert_allclose(imu.mag[0, p], [0.45, 0.02, -0.89])
    np.testing.assert_allclose(imu.quat[0, p], [1, 0, 0, 0])


def test_sensors_round_trip_both_variants_and_lost_samples(tmp_path):
    rng = np.random.default_rng(5)
    T = 4
    imu = tc.ImuData(TC_SENSORS, cv.quat_normalize(rng.normal(size=(T, 13, 4))), rng.normal(0, 5, (T, 13, 3)),
                     rng.normal(0, 2, (T, 13, 3)), rng.normal(0, 1, (T, 13, 3)), np.ones((T, 13), bool))
    imu.acc[2, 4] = np.nan
    for variant in ("aux", "xsens"):
        p = tmp_path / f"{variant}.sensors"
        tc.write_sensors(p, imu, variant)
        text = p.read_text().splitlines()
        assert text[0] == f"13\t{T}" and text[1] == "1" and text[2].startswith("Head\t")
        back = tc.read_sensors(p)
        np.testing.assert_allclose(back.quat, imu.quat, atol=1e-8)
        np.testing.assert_allclose(back.acc, imu.acc, atol=1e-8)  # NaN == NaN here
        assert not back.valid[2, 4] and back.valid.sum() == T * 13 - 1
        if variant == "aux":
            np.testing.assert_allclose(back.gyro, imu.gyro, atol=1e-8)
            np.testing.assert_allclose(back.mag, imu.mag, atol=1e-8)
        else:
            assert back.gyro is None
    # unknown length: header filled in on close
    with tc.SensorsWriter(tmp_path / "n.sensors", "xsens") as w:
        for t in range(3):
            w.write(imu.quat[t], imu.acc[t])
    assert tc.read_sensors(tmp_path / "n.sensors").num_frames == 3
    # a writer that fails leaves nothing under the final name
    with pytest.raises(RuntimeError):
        with tc.SensorsWriter(tmp_path / "x.sensors", "xsens", 3) as w:
            w.write(imu.quat[0], imu.acc[0])
            raise RuntimeError("boom")
    assert not (tmp_path / "x.sensors").exists() and not list(tmp_path.glob(".x.sensors*"))


def test_sensors_errors(tmp_path):
    with pytest.raises(FormatError, match="header says 3 frames"):
        tc.read_sensors(_write(tmp_path / "a.sensors", XSENS_TXT.replace("13\t2", "13\t3")))
    bad = XSENS_TXT.replace("R_Foot\t0.707107 0.000000 -0.707107 0.000000 9.810000 0.000000 0.000000\n2",
                            "R_Foot\t0.707107 0.000000 -0.707107 0.000000 9.810000 0.000000\n2")
    with pytest.raises(FormatError) as e:
        tc.read_sensors(_write(tmp_path / "b.sensors", bad))
    assert e.value.line == 15 and "R_Foot" in str(e.value)


def test_imu_calibration_snippet_and_round_trip(tmp_path):
    names, q = tc.read_imu_calibration(_write(tmp_path / "s1_acting1_calib_imu_ref.txt", CALIB_TXT))
    assert names == TC_SENSORS and q.shape == (13, 4)
    n = np.linalg.norm([-0.698693, -0.000693276, 0.030256, 0.714781])
    np.testing.assert_allclose(q[0], np.array([0.714781, -0.698693, -0.000693276, 0.030256]) / n)  # scalar last
    np.testing.assert_allclose(q[2], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    tc.write_imu_calibration(tmp_path / "o.txt", q)
    lines = (tmp_path / "o.txt").read_text().splitlines()
    assert lines[0] == "13" and lines[3].split()[0] == "Pelvis" and float(lines[3].split()[4]) == pytest.approx(0.7071067812)
    _, back = tc.read_imu_calibration(tmp_path / "o.txt")
    np.testing.assert_allclose(back, q, atol=1e-12)


# --------------------------------------------------------------------------------------
# Mattes
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("size", [(64, 48), (65, 47)])
def test_matte_video_lossless_and_deterministic(tmp_path, size):
    w, h = size
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (5, h, w), dtype=np.uint8)
    write_matte_video(tmp_path / "a" / "m.mkv", frames)
    write_matte_video(tmp_path / "b" / "m.mkv", frames)
    da, db = (tmp_path / "a" / "m.mkv").read_bytes(), (tmp_path / "b" / "m.mkv").read_bytes()
    assert hashlib.sha256(da).digest() == hashlib.sha256(db).digest()
    back = read_matte_video(tmp_path / "a" / "m.mkv", size=(w, h))
    assert back.shape == frames.shape and np.array_equal(back, frames)
    with MatteReader(tmp_path / "a" / "m.mkv", size=(w, h)) as r:
        assert r.num_frames == 5
        r.seek(3)
        assert np.array_equal(r.read(), frames[3])


def test_matte_writer_abort_leaves_nothing(tmp_path):
    with pytest.raises(KeyError):
        with MatteWriter(tmp_path / "m.mkv", 32, 32) as w:
            w.write(np.zeros((32, 32), np.uint8))
            raise KeyError("x")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------
# Discovery and loading
# --------------------------------------------------------------------------------------
def test_discover_modality_split_and_case(tmp_path):
    r = tmp_path
    write_calibration(r / "calibration.cal", _cams())
    # gaittoolbox-style modality folders, mixed case
    _write(r / "vicon" / "s1" / "Acting1" / "gt_skel_gbl_pos.txt", POS_TXT)
    _write(r / "vicon" / "s1" / "acting1" / "gt_skel_gbl_ori.txt", ORI_TXT)
    _write(r / "vicon" / "s1" / "acting1_BlenderZXY_YmZ.bvh", "HIERARCHY\n")
    _write(r / "gyroMag" / "s1" / "Acting1_Xsens_AuxFields.sensors", AUX_TXT)
    _write(r / "imu" / "s1" / "s1_acting1_calib_imu_ref.txt", CALIB_TXT)
    _write(r / "imu" / "s1" / "S1_Acting1_calib_imu_bone.txt", CALIB_TXT)
    # archive-style subject_modality folders
    _write(r / "S2_vicon" / "Walking2" / "gt_skel_gbl_pos.txt", POS_TXT)
    _write(r / "s2_Gyro_Mag" / "Walking2_Xsens_AuxFields.sensors", AUX_TXT)
    _write(r / "s2_imu" / "s2_walking2_Xsens.sensors", XSENS_TXT)
    # toolbox layout, upper-case sequence folder
    _write(r / "S3" / "FREESTYLE3" / "gt_skel_gbl_ori.txt", ORI_TXT)
    write_matte_video(r / "S3" / "FREESTYLE3" / "TC_S3_freestyle3_cam2_matte.mkv", np.zeros((2, 48, 64), np.uint8))
    _write(r / "S3" / "FREESTYLE3" / "TC_S3_freestyle3_cam10.mp4", "")
    _write(r / "S3" / ".tmp-rom1" / "gt_skel_gbl_pos.txt", POS_TXT)  # in-progress shard: skipped
    refs = tc.discover(r)
    assert [(x.subject, x.seq) for x in refs] == [("S1", "acting1"), ("S2", "walking2"), ("S3", "freestyle3")]
    a, w, f = refs
    assert set(a.files) == {"gt_pos", "gt_ori", "bvh", "sensors_aux", "calib_ref", "calib_bone"}
    assert a.calibration == r / "calibration.cal"
    assert set(w.files) == {"gt_pos", "sensors_aux", "sensors_xsens"}
    assert list(f.mattes) == ["cam2"] and list(f.videos) == ["cam10"]
    assert set(f.paths) == {"gt_ori", "matte_cam2", "video_cam10", "calibration"}

    s = tc.load_sequence(r, "s1", "ACTING1", quat_order="xyzw")
    assert s.subject == "S1" and s.seq == "acting1" and s.num_frames == 1   # AuxFields has 1 frame
    assert s.imu.gyro is not None and len(s.cameras) == 2 and s.bvh_path.name == "acting1_BlenderZXY_YmZ.bvh"
    # calibration converted to the internal frame: R_int = YUP_TO_ZUP @ R_file
    np.testing.assert_allclose(cv.quat_to_mat(s.calib_ref[TC_SENSORS.index("Sternum")]), cv.YUP_TO_ZUP, atol=1e-12)
    # partial modalities: no orientation file, no calibration -> None, no crash
    s3 = tc.load_sequence(r, "S3", "freestyle3")
    assert s3.gt_pos is None and s3.imu is None and s3.gt_ori is not None and s3.calib_ref is None
    assert s3.num_frames == 2 and next(tc.iter_mattes(s3)).shape == (1, 48, 64)


def _seq_with_lengths(root: Path, n_gt: int, n_imu: int):
    rng = np.random.default_rng(0)
    pos = rng.uniform(-1, 1, (n_gt, 21, 3))
    quat = cv.quat_normalize(rng.normal(size=(n_gt, 21, 4)))
    d = root / "S1" / "walking1"
    tc.write_ground_truth(d, pos, quat)
    acc = np.arange(n_imu, dtype=float)[:, None, None] * np.ones((1, 13, 3))  # acc = frame index
    imu = tc.ImuData(TC_SENSORS, np.tile([1.0, 0, 0, 0], (n_imu, 13, 1)), acc, acc, acc, np.ones((n_imu, 13), bool))
    tc.write_sensors(d / "walking1_Xsens_AuxFields.sensors", imu)
    return pos


def test_alignment_of_unequal_streams(tmp_path):
    pos = _seq_with_lengths(tmp_path, 5, 8)
    s = tc.load_sequence(tmp_path, "S1", "walking1", align="start")
    assert s.num_frames == 5 and s.offsets == {"gt": 0, "imu": 0}
    np.testing.assert_allclose(s.imu.acc[:, 0, 0], [0, 1, 2, 3, 4])
    np.testing.assert_allclose(s.gt_pos, pos, atol=1e-9)
    s = tc.load_sequence(tmp_path, "S1", "walking1", align="end")
    assert s.num_frames == 5 and s.offsets["imu"] == 3
    np.testing.assert_allclose(s.imu.acc[:, 0, 0], [3, 4, 5, 6, 7])
    s = tc.load_sequence(tmp_path, "S1", "walking1", align="start", lag_frames=2)
    np.testing.assert_allclose(s.imu.acc[:, 0, 0], [2, 3, 4, 5, 6])
    assert s.num_frames == 5
    s = tc.load_sequence(tmp_path, "S1", "walking1", align="end", lag_frames=2)  # IMU delayed 2 frames
    np.testing.assert_allclose(s.imu.acc[:, 0, 0], [5, 6, 7])
    np.testing.assert_allclose(s.gt_pos, pos[:3], atol=1e-9)
    s = tc.load_sequence(tmp_path, "S1", "walking1", lag_frames=-1)  # IMU leads: gt starts one later
    assert s.offsets == {"gt": 1, "imu": 0} and s.num_frames == 4
    np.testing.assert_allclose(s.gt_pos, pos[1:], atol=1e-9)


def test_load_with_mattes_and_manifest(tmp_path):
    _seq_with_lengths(tmp_path, 6, 6)
    cams = _cams(2, 33, 20)
    write_calibration(tmp_path / "calibration.cal", cams)
    rng = np.random.default_rng(2)
    vids = rng.integers(0, 256, (2, 7, 20, 33), dtype=np.uint8)  # one frame longer than the ground truth
    for c in range(2):
        write_matte_video(tmp_path / "S1" / "walking1" / f"TC_S1_walking1_cam{c + 1}_matte.mkv", vids[c])
    (tmp_path / "manifest.json").write_text('{"gt_ori_quat_order": "wxyz", '
                                            '"shards": {"S1/walking1": {"imu_lost": [[1, 3]]}}}')
    s = tc.load_sequence(tmp_path, "S1", "walking1", load_mattes=True, align="end")
    assert s.num_frames == 6 and s.offsets["video"] == 1
    assert s.mattes.shape == (6, 2, 20, 33) and np.array_equal(s.mattes, vids[:, 1:].transpose(1, 0, 2, 3))
    assert list(tc.iter_mattes(s, ["cam2"], 4))[0].shape == (1, 20, 33)
    assert np.array_equal(next(tc.iter_mattes(s, ["cam2"], 4))[0], vids[1, 5])
    assert not s.imu.valid[1, 3] and s.imu.valid.sum() == 6 * 13 - 1
    # the manifest's order is the default: the file was written xyzw, so reading wxyz differs
    s2 = tc.load_sequence(tmp_path, "S1", "walking1", quat_order="xyzw")
    assert np.median(cv.quat_angle(s.gt_ori, s2.gt_ori)) > 0.1


def test_missing_sequence_is_a_format_error(tmp_path):
    _seq_with_lengths(tmp_path, 2, 2)
    with pytest.raises(FormatError, match="no sequence S9/rom1"):
        tc.load_sequence(tmp_path, "S9", "rom1")
