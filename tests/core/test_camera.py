"""Camera model, calibration.cal I/O and the default rig."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from totalcap.sim.core.camera import Camera, look_at
from totalcap.sim.formats.calibration import format_calibration, read_calibration, write_calibration
from totalcap.sim.core.errors import FormatError
from totalcap.sim.studio.rig import DESIGN_HEIGHT, DESIGN_WIDTH, VOLUME_CENTER, default_rig, load_rig

# Three cameras in the real file layout (FORMATS.md): Vicon Y-up world, metres,
# p_cam = R p + t. Written independently of sim's frame helpers: each camera is 2.08-2.45 m
# high (the Y coordinate), 5.4-5.6 m from the vertical axis, aimed at (0.05, 0.95, -0.1).
REAL_FORMAT_CAL = """3 1
0 1079 0 1919
1353.200000 1353.741280 962.400000 538.100000
1.300000e-05
-0.458176021 0.000000000 -0.888861482
0.214969893 -0.970314001 -0.110809223
-0.862474741 -0.241848587 0.444574609
-0.065977347 0.899968884 5.940690448
0 1079 0 1919
1312.700000 1313.225080 955.000000 544.900000
-9.000000e-06
0.819231921 -0.000000000 0.573462344
-0.115551920 -0.979488781 0.165074172
0.561699932 -0.201498706 -0.802428475
0.016384638 0.952799355 5.691072389
0 1079 0 1919
1387.900000 1388.455160 958.100000 536.200000
2.200000e-05
-0.997906115 0.000000000 -0.064679100
0.017277306 -0.963662311 -0.266564150
-0.062328811 -0.267123476 0.961644512
0.043427396 0.887958915 5.968428857
"""
REAL_HEIGHTS = [2.31, 2.08, 2.45]        # the eye's Y coordinate in the file's Y-up frame
REAL_TARGET_ZUP = np.array([0.05, 0.1, 0.95])  # (0.05, 0.95, -0.1) Y-up -> Z-up (x, -z, y)


def _assert_same_cameras(a: list[Camera], b: list[Camera]) -> None:
    assert len(a) == len(b)
    for ca, cb in zip(a, b):
        assert (ca.name, ca.width, ca.height) == (cb.name, cb.width, cb.height)
        assert (ca.fx, ca.fy, ca.cx, ca.cy, ca.k1) == (cb.fx, cb.fy, cb.cx, cb.cy, cb.k1)
        np.testing.assert_array_equal(ca.R, cb.R)
        np.testing.assert_array_equal(ca.t, cb.t)


@pytest.mark.parametrize("size", [(1920, 1080), (480, 270), (333, 187)])
def test_calibration_round_trip_is_exact(tmp_path, size):
    cams = default_rig(*size)
    write_calibration(tmp_path / "calibration.cal", cams)
    _assert_same_cameras(read_calibration(tmp_path / "calibration.cal"), cams)
    text = (tmp_path / "calibration.cal").read_text()
    assert text.splitlines()[0] == "8 1"
    assert text.splitlines()[1] == f"0 {size[1] - 1} 0 {size[0] - 1}"


def test_real_format_snippet_reads_to_sensible_cameras(tmp_path):
    p = tmp_path / "calibration.cal"
    p.write_text(REAL_FORMAT_CAL)
    cams = read_calibration(p)
    assert [c.name for c in cams] == ["cam1", "cam2", "cam3"]
    for c, h in zip(cams, REAL_HEIGHTS):
        assert (c.width, c.height) == (1920, 1080)
        assert 1300 < c.fx < 1400 and c.k1 != 0
        np.testing.assert_allclose(c.R @ c.R.T, np.eye(3), atol=1e-8)
        # centre 2-2.5 m high in the internal Z-up frame, 5-6 m from the vertical axis
        assert c.center[2] == pytest.approx(h, abs=1e-6)
        assert 5.0 < np.hypot(*c.center[:2]) < 6.0
        # looking at the middle: the optical axis points at the target, which projects near
        # the image centre; the image's "down" points down in the world (upright camera)
        to_target = REAL_TARGET_ZUP - c.center
        assert np.dot(c.R[2], to_target / np.linalg.norm(to_target)) > np.cos(np.deg2rad(0.01))
        uv, z = c.project(REAL_TARGET_ZUP)
        assert z > 5.0
        np.testing.assert_allclose(uv, [c.cx, c.cy], atol=2e-7)   # measured 8.2e-8 px
        assert c.R[1, 2] < -0.9


def test_load_rig_scales_file_and_defaults(tmp_path):
    p = tmp_path / "calibration.cal"
    p.write_text(REAL_FORMAT_CAL)
    full, small = load_rig(p, 1920, 1080), load_rig(p, 480, 270)
    for a, b in zip(full, small):
        assert (b.width, b.height) == (480, 270)
        assert b.fx == pytest.approx(a.fx / 4) and b.cy == pytest.approx((a.cy + 0.5) / 4 - 0.5)
        # the same world point lands on the same spot of the image at either resolution
        X = REAL_TARGET_ZUP + np.array([0.3, -0.2, 0.5])
        ua, _ = a.project(X)
        ub, _ = b.project(X)
        np.testing.assert_allclose((ub + 0.5) * 4 - 0.5, ua, atol=1e-9)
    _assert_same_cameras(load_rig(None, 640, 360), default_rig(640, 360))


def test_bad_calibration_names_line_and_field(tmp_path):
    p = tmp_path / "calibration.cal"
    p.write_text(REAL_FORMAT_CAL.replace("1312.700000", "13x2.7"))
    with pytest.raises(FormatError, match=r"calibration.cal:10: intrinsics"):
        read_calibration(p)
    p.write_text("\n".join(REAL_FORMAT_CAL.splitlines()[:12]))
    with pytest.raises(FormatError, match="ends early"):
        read_calibration(p)


def test_default_rig_is_totalcapture_like():
    cams = default_rig(DESIGN_WIDTH, DESIGN_HEIGHT)
    assert [c.name for c in cams] == [f"cam{i}" for i in range(1, 9)]
    az = []
    for c in cams:
        assert 1300 <= c.fx <= 1400 and 1300 <= c.fy <= 1400
        assert 0 < abs(c.k1) < 1e-4
        assert abs(c.cx - 959.5) < 10 and abs(c.cy - 539.5) < 10
        assert 2.0 <= c.center[2] <= 2.5
        assert 5.0 <= np.linalg.norm(c.center - VOLUME_CENTER) <= 6.0
        uv, _ = c.project(VOLUME_CENTER)  # aimed at the middle
        assert np.all(np.abs(uv - [c.cx, c.cy]) < 30)
        az.append(np.arctan2(c.center[1], c.center[0]))
        # a 1.9 m tall, 2 m wide subject anywhere in the middle 2 x 2 m fits in every image
        corners = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (0.0, 1.9)])
        uv, z = c.project(corners)
        assert np.all(z > 0) and np.all((uv >= 0) & (uv <= [c.width - 1, c.height - 1]))
    gaps = np.diff(np.sort(np.unwrap(np.sort(az))))
    assert np.all(gaps > np.deg2rad(30))  # spread all around the volume
    # 4 x 6 m volume, long side along X: the cameras on the X axis stand further out
    assert np.hypot(*cams[0].center[:2]) > np.hypot(*cams[2].center[:2])


def test_default_rig_scales_like_design():
    big, small = default_rig(1920, 1080), default_rig(480, 270)
    X = np.random.default_rng(0).uniform([-1, -1, 0], [1, 1, 2], (50, 3))
    for a, b in zip(big, small):
        np.testing.assert_allclose((b.project(X)[0] + 0.5) * 4 - 0.5, a.project(X)[0], atol=1e-9)


@pytest.mark.parametrize("k1", [0.0, 1.7e-5, 0.12, -0.2])
def test_undistort_inverts_project(k1):
    cam = replace(look_at("c", [4.0, -3.0, 2.2], [0.0, 0.0, 1.0], 480, 270, 340.0), k1=k1, cx=250.3, fy=342.0)
    X = np.random.default_rng(1).uniform([-1.5, -1.5, 0], [1.5, 1.5, 2], (200, 3))
    uv, z = cam.project(X)
    pc = cam.to_camera(X)
    np.testing.assert_allclose(cam.undistort(uv), pc[:, :2] / pc[:, 2:], atol=1e-12)
