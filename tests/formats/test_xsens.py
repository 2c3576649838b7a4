"""Tests of sim/formats/xsens.py: the real MT Manager exports in shared/data/imu (the
``shared_data`` fixture: skipped, with the reason, when absent), the orientation convention checked against gravity, round trips through synthetic
exports, and the error messages."""
from __future__ import annotations

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError
from totalcap.sim.formats.xsens import read_xsens_export, rest_noise, still_segment

MAT_COLS = [f"Mat[{r}][{c}]" for c in (1, 2, 3) for r in (1, 2, 3)]  # MT Manager's column-major listing


@pytest.mark.parametrize("name, fps, n, has", [
    ("xsens_mtmanager_pelvis_100hz.txt", 100.0, 2493, ("quat", "acc")),
    ("xsens_mtmanager_tibia_r_100hz.txt", 100.0, 2505, ("quat", "acc")),
    ("xsens_quat_acc_gyr_mag_50hz.txt", 50.0, 953, ("quat", "acc", "gyro", "mag")),
])
def test_real_exports_read(shared_data, name, fps, n, has):
    rec = read_xsens_export(shared_data / "imu" / name)
    assert rec.fps == fps and len(rec) == n
    for k in ("quat", "acc", "gyro", "mag"):
        assert (getattr(rec, k) is not None) == (k in has), k
    np.testing.assert_allclose(rec.time[:3], np.arange(3) / fps)
    assert np.all(np.diff(rec.counter) == 1)
    np.testing.assert_allclose(np.linalg.norm(rec.quat, axis=1), 1.0, atol=1e-12)
    # orientation is sensor -> global: at the stillest second, R a is gravity straight up
    sl = still_segment(rec, 0.5)
    g = cv.quat_rotate(rec.quat[sl], rec.acc[sl]).mean(0)
    assert abs(g[2] - 9.81) < 0.1 and np.hypot(g[0], g[1]) < 0.2, g


@pytest.mark.parametrize("name", ["xsens_mtmanager_pelvis_100hz.txt", "xsens_mtmanager_tibia_r_100hz.txt"])
def test_mat_is_sensor_to_global_not_its_transpose(shared_data, name):
    """Read Mat[r][c] straight from the file and test both readings against gravity, averaged over
    the whole walk (the mean acceleration of a walk is ~0, so the mean specific force is gravity;
    at rest alone the tibia's pose happens to map the sensor's x axis up under both readings)."""
    lines = [ln for ln in (shared_data / "imu" / name).read_text().splitlines() if ln and not ln.startswith("//")]
    hdr = lines[0].split("\t")
    rows = [ln.split("\t") for ln in lines[1:]]
    M = np.array([[[float(r[hdr.index(f"Mat[{i}][{j}]")]) for j in (1, 2, 3)] for i in (1, 2, 3)] for r in rows])
    a = np.array([[float(r[hdr.index(f"Acc_{x}")]) for x in "XYZ"] for r in rows])
    up = np.einsum("nij,nj->ni", M, a).mean(0)
    up_T = np.einsum("nji,nj->ni", M, a).mean(0)
    assert abs(up[2] - 9.81) < 0.1 and np.hypot(up[0], up[1]) < 0.1, up
    assert np.linalg.norm(up_T - [0, 0, 9.81]) > 5.0, up_T
    rec = read_xsens_export(shared_data / "imu" / name)
    np.testing.assert_allclose(cv.quat_to_mat(rec.quat), M, atol=3e-6)      # measured 1.4e-6


def test_real_still_segment_statistics(shared_data):
    rec = read_xsens_export(shared_data / "imu" / "xsens_mtmanager_pelvis_100hz.txt")
    sl = still_segment(rec, 1.0)
    st = rest_noise(rec.acc[sl])
    assert np.all((st["acc_std"] > 0.005) & (st["acc_std"] < 0.05))
    assert abs(st["gravity"] - 9.81) < 0.1


def _export(path, cols, rows, header=("// Update Rate: 60.0Hz", "// Filter Profile: human (46.1)")):
    text = "\n".join(list(header) + ["\t".join(cols)] +
                     ["\t".join("" if v is None else f"{v:.6f}" if isinstance(v, float) else str(v) for v in r) + "\t"
                      for r in rows]) + "\n"
    path.write_text(text)
    return path


def test_round_trip_quat_acc_gyr_mag(tmp_path):
    rng = np.random.default_rng(0)
    N = 50
    q = cv.quat_canonical(cv.quat_normalize(rng.normal(size=(N, 4))))
    acc, gyr, mag = rng.normal(size=(3, N, 3))
    cols = ["PacketCounter", "SampleTimeFine", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z",
            "Mag_X", "Mag_Y", "Mag_Z", "Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3", "Roll"]
    rows = [[65530 + i, None] + list(acc[i]) + list(gyr[i]) + list(mag[i]) + list(q[i]) + [None] for i in range(N)]
    rec = read_xsens_export(_export(tmp_path / "a.txt", cols, rows))
    assert rec.fps == 60.0 and rec.header["Filter Profile"] == "human (46.1)"
    np.testing.assert_allclose(rec.acc, acc, atol=1e-6)
    np.testing.assert_allclose(rec.gyro, gyr, atol=1e-6)
    np.testing.assert_allclose(rec.mag, mag, atol=1e-6)
    assert cv.quat_angle(rec.quat, q).max() < 3e-6         # measured 1.6e-6 (6 decimals in the file)
    np.testing.assert_array_equal(rec.counter, 65530 + np.arange(N))     # unwrapped past 65535
    np.testing.assert_allclose(rec.time, np.arange(N) / 60.0)


def test_mat_columns_give_the_quaternion(tmp_path):
    rng = np.random.default_rng(1)
    q = cv.quat_canonical(cv.quat_normalize(rng.normal(size=(20, 4))))
    R = cv.quat_to_mat(q)
    cols = ["PacketCounter", "Acc_X", "Acc_Y", "Acc_Z"] + MAT_COLS
    rows = [[i, 0.0, 0.0, 9.81] + [float(R[i, int(c[4]) - 1, int(c[7]) - 1]) for c in MAT_COLS] for i in range(20)]
    rec = read_xsens_export(_export(tmp_path / "m.txt", cols, rows))
    assert cv.quat_angle(rec.quat, q).max() < 1.5e-6       # measured 7.5e-7 (6 decimals in the file)
    assert rec.gyro is None and rec.mag is None


def test_sample_rate_from_sample_time_fine_else_parameter(tmp_path):
    cols = ["PacketCounter", "SampleTimeFine", "Acc_X", "Acc_Y", "Acc_Z"]
    rows = [[i, 4294960000 + 100 * i, 0.0, 0.0, 9.81] for i in range(30)]  # 100 Hz in 100-us ticks, wrapping
    rec = read_xsens_export(_export(tmp_path / "t.txt", cols, rows, header=()))
    assert rec.fps == pytest.approx(100.0)
    np.testing.assert_allclose(rec.time, np.arange(30) / 100.0, atol=1e-9)
    cols2 = ["Acc_X", "Acc_Y", "Acc_Z"]
    p = _export(tmp_path / "n.txt", cols2, [[0.0, 0.0, 9.81]] * 5, header=())
    with pytest.raises(FormatError, match="sample rate"):
        read_xsens_export(p)
    assert read_xsens_export(p, fps=40.0).fps == 40.0


def test_empty_fields_are_nan_inside_a_present_column(tmp_path):
    cols = ["PacketCounter", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z"]
    rows = [[0, 1.0, 2.0, 3.0, None, None, None], [1, None, None, None, None, None, None], [3, 1.0, 2.0, 3.0, None, None, None]]
    rec = read_xsens_export(_export(tmp_path / "e.txt", cols, rows))
    assert rec.gyro is None
    assert np.isnan(rec.acc[1]).all() and not np.isnan(rec.acc[[0, 2]]).any()
    np.testing.assert_allclose(rec.time, [0, 1 / 60, 3 / 60])          # the gap of a lost packet shows


@pytest.mark.parametrize("cols, rows, match", [
    (["PacketCounter", "Acc_X", "Acc_Y", "Acc_Z"], [[0, 1.0, "x1", 3.0]], r"b\.txt:4: column 'Acc_Y': not a number"),
    (["Acc_X", "Acc_Y"], [[1.0, 2.0]], r"b\.txt:3: header row: \['Acc_X', 'Acc_Y'\] present but \['Acc_Z'\] missing"),
    (["Quat_w", "Quat_x", "Quat_y", "Quat_z"], [[1.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]], r"b\.txt:5: .*quaternion norm"),
    (["PacketCounter", "Temp"], [[0, 20.0]], r"no Acc_\*"),
    (["Acc_X", "Acc_Y", "Acc_Z"], [[1.0, 2.0, 3.0, 4.0]], r"b\.txt:4: \d+ fields but the header row"),
    (["Acc_X", "Acc_X", "Acc_Z"], [[1.0, 2.0, 3.0]], r"duplicate columns \['Acc_X'\]"),
])
def test_errors_name_file_line_and_column(tmp_path, cols, rows, match):
    with pytest.raises(FormatError, match=match):
        read_xsens_export(_export(tmp_path / "b.txt", cols, rows))


def test_non_rotation_matrix_is_an_error(tmp_path):
    cols = MAT_COLS
    rows = [[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], [2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]]
    with pytest.raises(FormatError, match=r"5: columns Mat\[r\]\[c\]: not a rotation"):
        read_xsens_export(_export(tmp_path / "r.txt", cols, rows))


def test_no_header_row(tmp_path):
    p = tmp_path / "h.txt"
    p.write_text("// Update Rate: 60Hz\n\n")
    with pytest.raises(FormatError, match="no header row"):
        read_xsens_export(p)
