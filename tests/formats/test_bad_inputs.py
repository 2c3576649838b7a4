"""Corrupted inputs of every reader: each case gives one FormatError naming the file, the line
and the field (or, on the command line, exit status 2), never another exception.

The valid files are written here by the project's own writers (a small oracle: they read back),
then one field or byte is broken. The cases are those of issue 20 that concern the readers.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from totalcap.cli import main
from totalcap.sim.core.camera import look_at
from totalcap.sim.core.errors import FormatError
from totalcap.sim.core.topology import TC_JOINTS, TC_SENSORS
from totalcap.sim.formats import bvh, calibration, layout, text, totalcapture as tc, xsens

T = 3


# --------------------------------------------------------------------------------------
# A small valid dataset, written by the writers
# --------------------------------------------------------------------------------------
def _cams():
    return [look_at(f"cam{k + 1}", (4.0 * np.cos(k), 4.0 * np.sin(k), 2.0), (0, 0, 1), 64, 48, 60.0, k1=1e-3)
            for k in range(2)]


def write_dataset(root: Path, manifest: dict | None = None) -> Path:
    """``root/S1/walking1`` with ground truth, AuxFields sensors, both IMU calibrations, and
    ``root/calibration.cal`` (+ ``manifest.json`` when given). Returns the sequence folder."""
    rng = np.random.default_rng(0)
    folder = root / "S1" / "walking1"
    names = layout.shard_files("S1", "walking1")
    pos = rng.normal(0, 0.5, (T, len(TC_JOINTS), 3))
    quat = rng.normal(size=(T, len(TC_JOINTS), 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    tc.write_ground_truth(folder, pos, quat)
    q = rng.normal(size=(T, len(TC_SENSORS), 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    v = rng.normal(size=(T, len(TC_SENSORS), 3))
    tc.write_sensors(folder / names["sensors_aux"], tc.ImuData(TC_SENSORS, q, v, v, v, np.ones(q.shape[:2], bool)))
    tc.write_imu_calibration(folder / names["calib_ref"], q[0])
    tc.write_imu_calibration(folder / names["calib_bone"], q[1])
    calibration.write_calibration(root / layout.CALIBRATION, _cams())
    if manifest is not None:
        (root / layout.MANIFEST).write_text(json.dumps(manifest))
    return folder


@pytest.fixture
def dataset(tmp_path):
    folder = write_dataset(tmp_path)
    names = layout.shard_files("S1", "walking1")
    return tmp_path, {k: folder / names[k] for k in ("gt_pos", "gt_ori", "sensors_aux", "calib_ref", "calib_bone")}


def _bvh_text(depth: int = 2, offset: str = "0 10 0", root_pos: str = "0 90 0", frame_time: str = "0.0333333"):
    lines = ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0 0 0", "\tCHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Xrotation Yrotation"]
    for d in range(depth):
        lines += [f"JOINT J{d}", "{", f"OFFSET {offset if d == 0 else '0 10 0'}", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 5 0", "}"] + ["}"] * depth + ["}"]
    vals = " ".join([root_pos, "0 0 0"] + ["1 2 3"] * depth)
    lines += ["MOTION", "Frames: 2", f"Frame Time: {frame_time}", vals, vals]
    return "\n".join(lines) + "\n"


XSENS_OK = ("// Update Rate: 60.0Hz\n// Filter Profile: human\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\tQuat_w\tQuat_x\t"
            "Quat_y\tQuat_z\n" + "".join(f"{i}\t0.1\t0.2\t9.8\t1\t0\t0\t0\n" for i in range(5)))


# --------------------------------------------------------------------------------------
# Encoding: non-UTF-8 bytes refused with the file and line; a BOM accepted
# --------------------------------------------------------------------------------------
TC_READERS = {
    "gt_pos": tc.read_gt_pos, "gt_ori": tc.read_gt_ori, "sensors_aux": tc.read_sensors,
    "calib_ref": tc.read_imu_calibration, "calib_bone": tc.read_imu_calibration,
}


@pytest.mark.parametrize("kind", sorted(TC_READERS))
def test_non_utf8_totalcapture_file_names_file_and_line(dataset, kind):
    _, files = dataset
    p = files[kind]
    lines = p.read_bytes().split(b"\n")
    lines[1] = lines[1][:2] + b"\xe9\xff" + lines[1][2:]
    p.write_bytes(b"\n".join(lines))
    with pytest.raises(FormatError, match=rf"{p.name}:2: not UTF-8 text: byte 0xe9"):
        TC_READERS[kind](p)
    with pytest.raises(FormatError, match=rf"{p.name}:2: not UTF-8"):
        tc.load_sequence(dataset[0], "S1", "walking1")


def test_non_utf8_calibration_manifest_shard_record(tmp_path):
    write_dataset(tmp_path)
    p = tmp_path / layout.CALIBRATION
    p.write_bytes(p.read_bytes().replace(b"0 47 0 63", b"0 47 0 6\xb3", 1))
    with pytest.raises(FormatError, match=r"calibration.cal:2: not UTF-8"):
        calibration.read_calibration(p)
    m = tmp_path / layout.MANIFEST
    m.write_bytes(b'{"fps": 60, "x": "\xff"}')
    with pytest.raises(FormatError, match=r"manifest.json:1: not UTF-8"):
        tc.read_manifest(tmp_path)
    s = tmp_path / layout.SHARD_RECORD
    s.write_bytes(b'{"frames": 3,\n "x": "\xc3"}')
    with pytest.raises(FormatError, match=r"shard.json:2: not UTF-8"):
        tc.read_shard_record(s)


def test_utf8_bom_accepted_by_every_totalcapture_reader(dataset):
    root, files = dataset
    want = {k: TC_READERS[k](p) for k, p in files.items()}
    for k, p in files.items():
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
        got = TC_READERS[k](p)
        if isinstance(got, tuple):
            assert got[0] == want[k][0]
            np.testing.assert_array_equal(got[1], want[k][1])
        elif isinstance(got, tc.ImuData):
            np.testing.assert_array_equal(got.quat, want[k].quat)
        else:
            np.testing.assert_array_equal(got, want[k])
    cal = root / layout.CALIBRATION
    before = calibration.read_calibration(cal)
    cal.write_bytes(b"\xef\xbb\xbf" + cal.read_bytes())
    assert [c.fx for c in calibration.read_calibration(cal)] == [c.fx for c in before]
    (root / layout.MANIFEST).write_bytes(b'\xef\xbb\xbf{"fps": 60}')
    assert tc.read_manifest(root) == {"fps": 60}


def test_non_utf8_bvh_and_xsens(tmp_path):
    p = tmp_path / "a.bvh"
    p.write_bytes(_bvh_text().encode().replace(b"ROOT Hips", b"ROOT H\xe9ps"))
    with pytest.raises(FormatError, match=r"a.bvh:2: not UTF-8"):
        bvh.parse_bvh(p)
    x = tmp_path / "x.txt"
    x.write_bytes(XSENS_OK.encode().replace(b"human", b"hum\xe4n"))
    with pytest.raises(FormatError, match=r"x.txt:2: not UTF-8"):
        xsens.read_xsens_export(x)


# --------------------------------------------------------------------------------------
# TotalCapture: ground truth, manifest fields
# --------------------------------------------------------------------------------------
def test_ground_truth_with_only_its_header(dataset):
    root, files = dataset
    for k, reader in (("gt_pos", tc.read_gt_pos), ("gt_ori", tc.read_gt_ori)):
        files[k].write_text("\t".join(TC_JOINTS) + "\t\n")
        with pytest.raises(FormatError, match=rf"{files[k].name}:2: .*no frames"):
            reader(files[k])
    with pytest.raises(FormatError, match="no frames"):
        tc.load_sequence(root, "S1", "walking1")


def test_positions_of_1e300_inches(dataset):
    _, files = dataset
    p = files["gt_pos"]
    lines = p.read_text().splitlines()
    f = lines[2].split("\t")
    f[4] = "1e300 0 0"
    lines[2] = "\t".join(f)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=rf"{p.name}:3: position of {TC_JOINTS[4]}: 1e\+300 is out of range"):
        tc.read_gt_pos(p)


def test_sensor_value_beyond_range_and_infinite(dataset):
    _, files = dataset
    p = files["sensors_aux"]
    lines = p.read_text().splitlines()
    for bad in ("1e300", "inf"):
        parts = lines[2].split("\t")
        parts[5] = bad
        p.write_text("\n".join(lines[:2] + ["\t".join(parts)] + lines[3:]) + "\n")
        with pytest.raises(FormatError, match=rf"{p.name}:3: values of {TC_SENSORS[0]}: a value is infinite or beyond"):
            tc.read_sensors(p)


@pytest.mark.parametrize("manifest, match", [
    ({"fps": "abc"}, r"manifest.json: manifest field 'fps': expected a number, got 'abc'"),
    ({"fps": 0}, r"manifest field 'fps': 0 is out of range"),
    ({"fps": 1e300}, r"manifest field 'fps': 1e\+300 is out of range"),
    ({"gt_ori_quat_order": "zyxw"}, r"manifest field 'gt_ori_quat_order': expected one of \('xyzw', 'wxyz'\)"),
    ({"shards": {"S1/walking1": {"imu_lost": [[0, "Nose"]]}}}, r"imu_lost': unknown sensor 'Nose'"),
    ({"shards": {"S1/walking1": {"imu_lost": [[0, 13]]}}}, r"imu_lost': unknown sensor 13"),
    ({"shards": {"S1/walking1": {"imu_lost": [[0, -1]]}}}, r"imu_lost': unknown sensor -1"),
    ({"shards": {"S1/walking1": {"imu_lost": [["x", 0]]}}}, r"imu_lost': expected \[frame, sensor\]"),
    ({"shards": {"S1/walking1": {"imu_lost": 5}}}, r"imu_lost': expected a list"),
    ({"shards": []}, r"manifest field 'shards': expected a JSON object"),
    ([1, 2], r"manifest: expected a JSON object, got list"),
])
def test_manifest_fields_of_the_wrong_type(tmp_path, manifest, match):
    write_dataset(tmp_path, manifest)
    with pytest.raises(FormatError, match=match):
        tc.load_sequence(tmp_path, "S1", "walking1")


def test_manifest_imu_lost_by_name_and_index_is_applied(tmp_path):
    write_dataset(tmp_path, {"fps": 60, "shards": {"S1/walking1": {"imu_lost": [[1, "Head"], [2, 0], [99, 1]]}}})
    s = tc.load_sequence(tmp_path, "S1", "walking1")
    assert (~s.imu.valid).sum() == 2
    assert not s.imu.valid[1, TC_SENSORS.index("Head")] and not s.imu.valid[2, 0]


def test_shard_record_truncated_or_not_an_object(tmp_path):
    p = tmp_path / layout.SHARD_RECORD
    p.write_text('{"frames": 3, "files": {')
    with pytest.raises(FormatError, match=r"shard.json:1: shard record: invalid JSON"):
        tc.read_shard_record(p)
    p.write_text("[]")
    with pytest.raises(FormatError, match="expected a JSON object"):
        tc.read_shard_record(p)


# --------------------------------------------------------------------------------------
# calibration.cal
# --------------------------------------------------------------------------------------
def _cal_lines(tmp_path):
    calibration.write_calibration(tmp_path / "calibration.cal", _cams())
    return (tmp_path / "calibration.cal").read_text().splitlines()


@pytest.mark.parametrize("line, text_, match", [
    (1, "0 47 63 0", r"calibration.cal:2: image bounds of camera 1: expected min < max"),   # reversed
    (1, "47 0 0 63", r"calibration.cal:2: image bounds of camera 1: expected min < max"),
    (1, "0 47 0 -1", r"calibration.cal:2: image bounds of camera 1"),                        # zero width
    (1, "0 47 0 1e9", r"calibration.cal:2: image size of camera 1: .* out of range"),
    (2, "0 60 31.5 23.5", r"calibration.cal:3: intrinsics of camera 1: focal lengths must be positive"),
    (2, "-60 60 31.5 23.5", r"calibration.cal:3: intrinsics of camera 1: focal lengths must be positive"),
    (2, "60 60 nan 23.5", r"calibration.cal:3: intrinsics .*NaN or inf"),
    (7, "1e300 0 0", r"calibration.cal:8: translation of camera 1 \(m\): 1e\+300 is out of range"),
    (4, "1e308 0 0", r"calibration.cal:5: rotation of camera 1 is not a rotation"),
    (0, "0 1", r"calibration.cal:1: header: number of cameras: 0 is out of range"),
    (0, "-3 1", r"calibration.cal:1: header: number of cameras: -3 is out of range"),
    (0, "abc 1", r"calibration.cal:1: header: number of cameras: not an integer"),
])
def test_bad_calibration_field(tmp_path, line, text_, match):
    lines = _cal_lines(tmp_path)
    lines[line] = text_
    p = tmp_path / "calibration.cal"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=match):
        calibration.read_calibration(p)


def test_calibration_round_trip_is_exact(tmp_path):
    lines = _cal_lines(tmp_path)
    cams = calibration.read_calibration(tmp_path / "calibration.cal")
    assert calibration.format_calibration(cams).splitlines() == lines


# --------------------------------------------------------------------------------------
# BVH
# --------------------------------------------------------------------------------------
def test_bvh_nested_2000_joints_is_a_format_error(tmp_path):
    p = tmp_path / "deep.bvh"
    p.write_text(_bvh_text(depth=2000))
    with pytest.raises(FormatError, match=rf"deep.bvh:\d+: JOINT nested more than {bvh.MAX_DEPTH} levels deep"):
        bvh.parse_bvh(p)
    ok = tmp_path / "ok.bvh"
    ok.write_text(_bvh_text(depth=bvh.MAX_DEPTH - 1))
    assert bvh.parse_bvh(ok).num_joints == bvh.MAX_DEPTH + 1   # root + joints + the end site


def test_generate_skips_the_deep_bvh_with_its_reason(tmp_path):
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards

    p = tmp_path / "deep.bvh"
    p.write_text(_bvh_text(depth=2000))
    shards, skipped = plan_shards(GenerateConfig(motions=[str(p), "procedural"], out=str(tmp_path / "out")))
    assert shards and all(s.source.startswith("procedural:") for s in shards)
    assert len(skipped) == 1
    assert skipped[0]["source"] == str(p) and "nested more than" in skipped[0]["error"]


@pytest.mark.parametrize("kw, match", [
    ({"offset": "0 1e308 0"}, r":8: OFFSET of J0: 1e\+308 is out of range"),
    ({"root_pos": "0 1e308 0"}, r":\d+: frame 1: Yposition value 1e\+308 is out of range"),
    ({"frame_time": "1e-300"}, r":\d+: Frame Time: 1e-300 s is out of range \[0.0001, 10\] s"),
    ({"frame_time": "100"}, r":\d+: Frame Time: 100 s is out of range"),
])
def test_bvh_numbers_out_of_range(tmp_path, kw, match):
    p = tmp_path / "a.bvh"
    p.write_text(_bvh_text(**kw))
    with pytest.raises(FormatError, match="a.bvh" + match):
        bvh.parse_bvh(p)


def test_bvh_position_beyond_10_km_in_the_given_unit(tmp_path):
    p = tmp_path / "a.bvh"
    p.write_text(_bvh_text(root_pos="0 5e6 0"))           # 5e6 cm = 50 km
    b = bvh.parse_bvh(p)
    with pytest.raises(FormatError, match=r"position channels: .* beyond ±10000 m"):
        b.to_motion(unit_m=0.01, up="y")
    assert b.to_motion(unit_m=0.001, up="y").root_pos[0, 2] == pytest.approx(5e3)


# --------------------------------------------------------------------------------------
# Xsens exports
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("header, match", [
    ("// Update Rate: ..Hz", r"x.txt:1: header: sample rate \(Hz\): not a number: '..'"),
    ("// Update Rate: 1e300Hz", r"x.txt:1: header: sample rate: 1e\+300 Hz is out of range"),
    ("// Update Rate: 0Hz", r"x.txt:1: header: sample rate: 0 Hz is out of range"),
    ("// Update Rate: nanHz", r"x.txt:1: header: sample rate \(Hz\): NaN or infinite"),
])
def test_xsens_bad_update_rate(tmp_path, header, match):
    p = tmp_path / "x.txt"
    p.write_text(XSENS_OK.replace("// Update Rate: 60.0Hz", header))
    with pytest.raises(FormatError, match=match):
        xsens.read_xsens_export(p)


def test_xsens_value_infinite_or_huge(tmp_path):
    p = tmp_path / "x.txt"
    for bad in ("inf", "1e300"):
        p.write_text(XSENS_OK.replace("0\t0.1\t0.2", f"0\t{bad}\t0.2", 1))
        with pytest.raises(FormatError, match=r"x.txt:4: column 'Acc_X'"):
            xsens.read_xsens_export(p)
    p.write_text(XSENS_OK)
    assert xsens.read_xsens_export(p).fps == 60.0


# --------------------------------------------------------------------------------------
# The command line: exit status 2 with one message
# --------------------------------------------------------------------------------------
def test_cli_inspect_deep_or_huge_bvh_exits_2(tmp_path, capsys):
    for name, txt in (("deep.bvh", _bvh_text(depth=2000)), ("far.bvh", _bvh_text(root_pos="0 1e308 0")),
                      ("fast.bvh", _bvh_text(frame_time="1e-300"))):
        p = tmp_path / name
        p.write_text(txt)
        assert main(["inspect", str(p)]) == 2
        err = capsys.readouterr().err
        assert name in err and "Traceback" not in err


def test_cli_generate_with_a_non_utf8_or_bad_rig_exits_2(tmp_path, capsys):
    lines = _cal_lines(tmp_path)
    bad = tmp_path / "bad.cal"
    for content in ("\n".join(lines).encode().replace(b"0 47 0 63", b"0 47 0 6\xb3", 1),
                    "\n".join([lines[0], lines[1], "0 60 31.5 23.5"] + lines[3:]).encode(),
                    b"0 1\n"):
        bad.write_bytes(content)
        rc = main(["generate", "--motions", "procedural", "--sequences", "walking1", "--subjects", "1",
                   "--max-frames", "2", "--rig", str(bad), "--out", str(tmp_path / "out"), "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert "bad.cal" in err and "Traceback" not in err


def test_cli_evaluate_with_a_bad_manifest_exits_2(tmp_path, capsys):
    write_dataset(tmp_path / "data", {"fps": "abc"})
    rc = main(["evaluate", "--data", str(tmp_path / "data"), "--model", "bundled", "--split", "all"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "manifest.json" in err and "'fps'" in err and "Traceback" not in err


def test_ranges_are_documented_constants():
    assert text.MAX_POSITION_M == 1e4 and text.FRAME_TIME_S == (1e-4, 10.0)
    assert text.SAMPLE_RATE_HZ == (0.1, 1e4)
