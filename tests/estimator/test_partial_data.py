"""`totalcap evaluate` and the reader on folders holding only some modalities (issue "Real
TotalCapture recordings"): copies of the tiny dataset without the matte videos, without the IMU
streams and IMU calibration, without only the IMU calibration. Rows that can be computed are,
the others are null in the JSON and n/a in the table, never a crash.

Oracles: the evaluated numbers equal the branches' own computations on the same loaded
sequence (the inertial branch's MPJPE, the visual branch's joints).
"""
import json
import shutil

import numpy as np
import pytest
import torch

from totalcap.cli import main
from totalcap.estimator.fusion import FusionConfig, FusionLayer
from totalcap.estimator.inertial import estimate_sequence
from totalcap.estimator.metrics import joint_errors
from totalcap.estimator.model import TotalCaptureModel, visual_joints
from totalcap.estimator.pvh import PVHCache
from totalcap.estimator.temporal import TSP, TSPConfig
from totalcap.estimator.volumetric import VolumetricPoseNet
from totalcap.sim.preprocess.streams import load_clean_sequence
from totalcap.sim.core.topology import TC_SENSORS

from totalcap.estimator.metrics import ROWS  # noqa: E402  (the table's six rows)
KEY = "S1/walking2"                      # the tiny set's test sequence
METRICS = ("mpjpe_mm", "mpjpe16_mm", "mpjpe_rel_mm")


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    """A model with random weights (the rows' availability and the bookkeeping do not need training)."""
    torch.manual_seed(0)
    m = TotalCaptureModel(VolumetricPoseNet(30, 21, 4, 32).eval(), TSP(TSPConfig(hidden=16, layers=1)).eval(),
                          TSP(TSPConfig(hidden=16, layers=1)).eval(), FusionLayer(FusionConfig(hidden=16)).eval())
    d = tmp_path_factory.mktemp("model")
    m.save(d)
    return d


def _copy(src, dst, *drop):
    """Copy the dataset without the files whose lower-case name contains any of ``drop`` (and no cache)."""
    def ignore(_, names):
        return [n for n in names if n == ".pvh_cache" or any(d in n.lower() for d in drop)]

    shutil.copytree(src, dst, ignore=ignore)
    return dst


def _evaluate(data, model_dir, tmp_path, capsys):
    js = tmp_path / "out.json"
    rc = main(["evaluate", "--data", str(data), "--model", str(model_dir), "--json", str(js), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    doc = json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))  # no NaN
    return doc, out


def _table_line(out: str, title: str) -> list[str]:
    line = next(l for l in out.splitlines() if l.startswith(title + " ") or l.startswith(title + "|"))
    return [c.strip() for c in line.split("|")[1:]]


def _check_rows(doc, out, available):
    for m in METRICS:
        for row in ROWS:
            r = doc[m][row]
            if row in available:
                assert r is not None and np.isfinite(r["mean"]) and r["frames"] > 0, (m, row, r)
                assert set(r["per_sequence"]) == {KEY}
            else:
                assert r is None, (m, row, r)
    titles = {"pvh": "3D PVH", "pvh_tsp": "3D PVH-TSP", "imu": "Solved IMU", "imu_tsp": "Solved IMU-TSP",
              "fused_mean": "Fused-Mean", "fused_dl": "Fused-DL"}
    for row, title in titles.items():
        cells = _table_line(out, title)
        if row in available:
            assert all(c != "n/a" and float(c) > 0 for c in cells), (title, cells)
        else:
            assert cells and all(c == "n/a" for c in cells), (title, cells)


def test_imu_and_vicon_only(tiny_dataset, model_dir, tmp_path, capsys):
    data = _copy(tiny_dataset, tmp_path / "d", "_matte.")
    seq = load_clean_sequence(data, "S1", "walking2", align="auto")
    assert seq.matte_paths == {} and seq.imu is not None and seq.calib_ref is not None and seq.gt_pos is not None
    doc, out = _evaluate(data, model_dir, tmp_path, capsys)
    _check_rows(doc, out, {"imu", "imu_tsp"})
    info = doc["sequences"][KEY]["imu"]
    assert info["calibration"].startswith("files") and "ground truth" in info["root_source"]
    # oracle: the inertial branch's own MPJPE on the same sequence, the root from the ground truth
    ref = estimate_sequence(seq, root="gt", calibration="files")
    assert doc["mpjpe_mm"]["imu"]["mean"] == pytest.approx(ref.errors["mpjpe_abs_mm"], abs=1e-6)
    assert doc["mpjpe_rel_mm"]["imu"]["mean"] == pytest.approx(ref.errors["mpjpe_rel_mm"], abs=1e-6)
    assert doc["frames"] == seq.num_frames


def test_video_and_vicon_only(tiny_dataset, model_dir, tmp_path, capsys):
    data = _copy(tiny_dataset, tmp_path / "d", ".sensors", "calib_imu")
    seq = load_clean_sequence(data, "S1", "walking2", align="auto")
    assert seq.imu is None and seq.calib_ref is None and seq.calib_bone is None and len(seq.matte_paths) == 8
    doc, out = _evaluate(data, model_dir, tmp_path, capsys)
    _check_rows(doc, out, {"pvh", "pvh_tsp"})
    assert "imu" not in doc["sequences"][KEY]
    # oracle: the visual branch's joints scored directly
    vis = visual_joints(TotalCaptureModel.load(model_dir), seq, cache=PVHCache(data / ".pvh_cache"))
    e = joint_errors(vis, seq.gt_pos) * 1000
    assert doc["mpjpe_mm"]["pvh"]["mean"] == pytest.approx(float(np.nanmean(e)), rel=1e-6)


def test_without_calibration_files_the_imu_calibrates_itself(tiny_dataset, model_dir, tmp_path, capsys):
    data = _copy(tiny_dataset, tmp_path / "d", "calib_imu")
    seq = load_clean_sequence(data, "S1", "walking2", align="auto")
    assert seq.imu is not None and seq.calib_ref is None and seq.calib_bone is None
    doc, out = _evaluate(data, model_dir, tmp_path, capsys)
    _check_rows(doc, out, set(ROWS))
    info = doc["sequences"][KEY]["imu"]
    assert info["calibration"].startswith("estimated from the first 60 frames"), info["calibration"]
    assert info["calib_heading_method"] == "ground truth of the calibration frames"
    res = info["calib_residual_deg"]
    assert list(res) == list(TC_SENSORS) and all(0 <= v < 5.0 for v in res.values()), res
    # the self-calibration is right: root-relative IMU error of a few mm (the tiny set's calibration
    # files, made for a T-pose its motion does not hold, give ~35 mm)
    assert doc["mpjpe_rel_mm"]["imu"]["mean"] < 5.0          # measured 2.5
    ref = estimate_sequence(seq, root="gt", calibration="pose")
    np.testing.assert_allclose(list(res.values()), ref.calib_residual_deg, atol=1e-3)


def test_no_ground_truth_no_calibration_files(tiny_dataset, model_dir, tmp_path, capsys):
    """Nothing to score against: every row null / n/a, no crash; the IMU branch still reports how it
    calibrated (the T-pose assumption, with its warning)."""
    data = _copy(tiny_dataset, tmp_path / "d", "gt_skel", "calib_imu")
    doc, out = _evaluate(data, model_dir, tmp_path, capsys)
    for m in METRICS:
        assert all(doc[m][row] is None for row in ROWS)
    assert doc["frames"] == 0 and "n/a" in _table_line(out, "Fused-DL")
    info = doc["sequences"][KEY]["imu"]
    assert info["calibration"].startswith("estimated") and info["calib_pose"] == "tpose"
    assert len(info["calib_residual_deg"]) == 13


def test_a_rig_the_visual_branch_refuses_gives_the_imu_rows(tiny_dataset, model_dir, tmp_path, capsys):
    """Two cameras see no common floor region: the visual branch refuses the sequence; the table
    has the IMU rows (scored as the branch scores itself, the root from the ground truth) and says why."""
    data = _copy(tiny_dataset, tmp_path / "d", *(f"cam{k}_matte." for k in range(3, 9)))
    seq = load_clean_sequence(data, "S1", "walking2", align="auto")
    assert sorted(seq.matte_paths) == ["cam1", "cam2"]
    doc, out = _evaluate(data, model_dir, tmp_path, capsys)
    _check_rows(doc, out, {"imu", "imu_tsp"})
    refused = doc["sequences"][KEY]["refused"]
    assert len(refused) == 1 and refused[0].startswith("the visual branch failed: capture_region")
    ref = estimate_sequence(seq, root="gt", calibration="files")
    assert doc["mpjpe_mm"]["imu"]["mean"] == pytest.approx(ref.errors["mpjpe_abs_mm"], abs=1e-6)


def _drop_sensor(folder, name):
    """Rewrite every ``.sensors`` file of ``folder`` without sensor ``name`` (header count too)."""
    for f in folder.rglob("*.sensors"):
        lines = f.read_text().splitlines()
        n, T = (int(x) for x in lines[0].split())
        out = [f"{n - 1}\t{T}"]
        for i in range(1, len(lines), n + 1):
            out += [lines[i]] + [ln for ln in lines[i + 1:i + 1 + n] if not ln.startswith(name)]
        f.write_text("\n".join(out) + "\n")


def test_an_imu_stream_without_a_sensor_gives_the_visual_rows(tiny_dataset, model_dir, tmp_path, capsys):
    """Twelve sensors and no calibration files: the inertial branch refuses the sequence; the table
    has the visual rows and says why the others are absent (no traceback)."""
    data = _copy(tiny_dataset, tmp_path / "d", "calib_imu")
    _drop_sensor(data, "R_Foot")
    doc, out = _evaluate(data, model_dir, tmp_path, capsys)
    _check_rows(doc, out, {"pvh", "pvh_tsp"})
    refused = doc["sequences"][KEY]["refused"]
    assert len(refused) == 1 and refused[0].startswith("the inertial branch failed: sequence IMU names")
