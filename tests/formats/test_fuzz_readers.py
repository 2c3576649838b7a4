"""Property-based fuzzing of every reader: a valid small file, written here by the project's
writers, is mutated (bytes replaced, inserted, deleted, the file truncated, a token swapped for a
troublesome value); reading the result gives a valid result or a FormatError / UserError, never
another exception. The mutations are derandomized (the same examples on every run) and few, so
the file runs in a few seconds.
"""
from __future__ import annotations

import json
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from totalcap.sim.core.camera import look_at
from totalcap.sim.core.errors import UserError
from totalcap.sim.core.topology import TC_JOINTS, TC_SENSORS
from totalcap.sim.formats import bvh, calibration, layout, totalcapture as tc, xsens

FUZZ = settings(derandomize=True, max_examples=30, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

TOKENS = ["nan", "-nan", "inf", "-inf", "1e308", "-1e308", "1e200", "1e-300", "0", "-0", "", "abc", "..", "\ufeff1",
          "1e400", "99999999999999999999", "-1", "{", "}", "\t", "\n", "é", "\x00", "End Site", "JOINT x {"]

_op = st.one_of(
    st.tuples(st.just("replace"), st.floats(0, 1), st.binary(min_size=1, max_size=3)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.binary(min_size=1, max_size=3)),
    st.tuples(st.just("delete"), st.floats(0, 1), st.integers(1, 8)),
    st.tuples(st.just("truncate"), st.floats(0, 1), st.just(0)),
    st.tuples(st.just("token"), st.floats(0, 1), st.sampled_from(TOKENS)),
)
MUTATIONS = st.lists(_op, min_size=1, max_size=3)


def mutate(data: bytes, ops) -> bytes:
    """Apply ``ops`` (kind, position as a fraction of the length, argument) to ``data``."""
    for kind, f, arg in ops:
        i = int(f * len(data))
        if kind == "replace":
            data = data[:i] + arg + data[i + len(arg):]
        elif kind == "insert":
            data = data[:i] + arg + data[i:]
        elif kind == "delete":
            data = data[:i] + data[i + arg:]
        elif kind == "truncate":
            data = data[:i]
        else:  # swap the whitespace-separated token at i for ``arg``
            toks = data.split(b" ")
            k = min(int(f * len(toks)), len(toks) - 1)
            toks[k] = arg.encode()
            data = b" ".join(toks)
    return data


def check(reader, path: Path, data: bytes) -> None:
    """``reader(path)`` on ``data``: a result or a UserError (FormatError included), nothing else."""
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)     # no overflow / invalid-value warnings either
        try:
            reader(path)
        except UserError as e:
            assert str(e), "an error without a message"


# --------------------------------------------------------------------------------------
# Valid small files
# --------------------------------------------------------------------------------------
def _valid_files(folder: Path) -> dict[str, bytes]:
    rng = np.random.default_rng(1)
    T = 2
    pos = rng.normal(0, 0.5, (T, len(TC_JOINTS), 3))
    quat = rng.normal(size=(T, len(TC_JOINTS), 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    tc.write_ground_truth(folder, pos, quat)
    q = rng.normal(size=(T, len(TC_SENSORS), 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    v = rng.normal(size=(T, len(TC_SENSORS), 3))
    tc.write_sensors(folder / "a.sensors", tc.ImuData(TC_SENSORS, q, v, v, v, np.ones(q.shape[:2], bool)))
    tc.write_sensors(folder / "x.sensors", tc.ImuData(TC_SENSORS, q, v, None, None, np.ones(q.shape[:2], bool)),
                     variant="xsens")
    tc.write_imu_calibration(folder / "calib.txt", q[0])
    cams = [look_at(f"cam{k + 1}", (4.0, 1.0 * k, 2.0), (0, 0, 1), 32, 24, 30.0, k1=1e-3) for k in range(2)]
    calibration.write_calibration(folder / "calibration.cal", cams)
    out = {n: (folder / f).read_bytes() for n, f in (
        ("gt_pos", layout.GT_POS), ("gt_ori", layout.GT_ORI), ("sensors_aux", "a.sensors"),
        ("sensors_xsens", "x.sensors"), ("calib", "calib.txt"), ("calibration", "calibration.cal"))}
    out["manifest"] = json.dumps({"fps": 60, "gt_ori_quat_order": "xyzw",
                                  "shards": {"S1/walking1": {"imu_lost": [[0, "Head"], [1, 3]]}}}).encode()
    out["shard"] = json.dumps({"subject": "S1", "seq": "walking1", "frames": 2, "files": {}}).encode()
    out["bvh"] = ("HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation "
                  "Xrotation Yrotation\n\tJOINT Head\n\t{\n\t\tOFFSET 0 60 0\n\t\tCHANNELS 3 Zrotation Xrotation "
                  "Yrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 10 0\n\t\t}\n\t}\n\tJOINT LeftFoot\n\t{\n"
                  "\t\tOFFSET 10 -90 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t}\n}\nMOTION\nFrames: 2\n"
                  "Frame Time: 0.0333333\n0 95 0 0 0 0 1 2 3 4 5 6\n1 95 0 0 0 0 1 2 3 4 5 6\n").encode()
    out["xsens"] = ("// Update Rate: 100.0Hz\n// Filter Profile: human\nPacketCounter\tSampleTimeFine\tAcc_X\tAcc_Y\t"
                    "Acc_Z\tGyr_X\tGyr_Y\tGyr_Z\tQuat_w\tQuat_x\tQuat_y\tQuat_z\t\n"
                    + "".join(f"{i}\t{1000 + 100 * i}\t0.1\t0.2\t9.8\t0.01\t0\t0\t1\t0\t0\t0\t\n" for i in range(4))
                    ).encode()
    out["xsens_mat"] = ("// Sample rate: 50Hz\nCounter\t" + "\t".join(f"Mat[{r}][{c}]" for c in (1, 2, 3)
                                                                      for r in (1, 2, 3)) + "\n"
                        + "".join(f"{i}\t1\t0\t0\t0\t1\t0\t0\t0\t1\n" for i in range(3))).encode()
    out["sensor_map"] = b"# sensor map\nPelvis: a.txt\nHead = b.txt\n"
    return out


@pytest.fixture(scope="module")
def files():
    with tempfile.TemporaryDirectory() as d:
        yield _valid_files(Path(d))


READERS = {
    "gt_pos": tc.read_gt_pos,
    "gt_ori": tc.read_gt_ori,
    "gt_ori_wxyz": lambda p: tc.read_gt_ori(p, "wxyz"),
    "sensors_aux": tc.read_sensors,
    "sensors_xsens": tc.read_sensors,
    "calib": tc.read_imu_calibration,
    "calibration": calibration.read_calibration,
    "manifest": lambda p: tc.read_manifest(p.parent),
    "shard": tc.read_shard_record,
    "bvh": bvh.read_bvh,
    "bvh_raw": bvh.parse_bvh,
    "xsens": xsens.read_xsens_export,
    "xsens_mat": lambda p: xsens.read_xsens_export(p, fps=60.0),
    "sensor_map": xsens.read_sensor_map,
}
SOURCE = {"gt_ori_wxyz": "gt_ori", "bvh_raw": "bvh"}
FILE_NAME = {"manifest": layout.MANIFEST}


@pytest.mark.parametrize("name", sorted(READERS))
def test_valid_file_reads(files, name, tmp_path):
    p = tmp_path / FILE_NAME.get(name, "f")
    check(READERS[name], p, files[SOURCE.get(name, name)])
    READERS[name](p)   # and without an error


@pytest.mark.parametrize("name", sorted(READERS))
def test_mutated_file_gives_a_result_or_a_format_error(files, name):
    reader, data = READERS[name], files[SOURCE.get(name, name)]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / FILE_NAME.get(name, "f")

        @FUZZ
        @given(MUTATIONS)
        def run(ops):
            check(reader, path, mutate(data, ops))

        run()


def test_mutated_dataset_loads_or_gives_a_format_error(files):
    """One file of a whole dataset mutated at a time, read by ``load_sequence``."""
    names = layout.shard_files("S1", "walking1")
    where = {"gt_pos": names["gt_pos"], "gt_ori": names["gt_ori"], "sensors_aux": names["sensors_aux"],
             "calib": names["calib_ref"], "calibration": "../../" + layout.CALIBRATION,
             "manifest": "../../" + layout.MANIFEST}
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        folder = root / "S1" / "walking1"
        folder.mkdir(parents=True)

        def reset():
            for k, rel in where.items():
                (folder / rel).write_bytes(files[k])
            (folder / names["calib_bone"]).write_bytes(files["calib"])

        reset()
        tc.load_sequence(root, "S1", "walking1")   # the valid dataset loads

        @FUZZ
        @given(st.sampled_from(sorted(where)), MUTATIONS)
        def run(kind, ops):
            reset()
            check(lambda p: tc.load_sequence(root, "S1", "walking1"), folder / where[kind],
                  mutate(files[kind], ops))

        run()
