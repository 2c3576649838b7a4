"""``totalcap capture``: the estimated motion as files, read back by our own readers.

One tiny synthetic dataset (1 subject, walking2, 30 frames, 8 cameras at 64x36) is generated per
session; variants are copies with files deleted (no ground truth, no mattes, no .sensors). At
64x36 the visual branch is poor (PVH MPJPE ~400 mm), which does not matter here: the oracles are
the round trips through the files and the batch capture itself.
"""
import json
import shutil

import numpy as np
import pytest

from totalcap.cli import main
from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import TC_JOINTS
from totalcap.sim.formats import layout
from totalcap.sim.formats.bvh import read_bvh
from totalcap.sim.formats.capture import read_joints_csv, read_joints_npz
from totalcap.sim.formats.totalcapture import read_gt_ori, read_gt_pos

from totalcap.estimator.metrics import ROWS

SEQ = ("S1", "walking2")


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    from totalcap.sim.studio.generate import GenerateConfig, generate

    out = tmp_path_factory.mktemp("capture") / "data"
    generate(GenerateConfig(motions=("procedural",), out=str(out), subjects=1, resolution=(64, 36), max_frames=30,
                            seconds=1.0, sequences=("walking2",), seed=5), progress=False, workers=1)
    return out


@pytest.fixture(scope="session")
def batch(tiny_data, tmp_path_factory):
    """The batch capture of the tiny dataset (every row, every format), through the command line."""
    out = tmp_path_factory.mktemp("capture_out") / "batch"
    assert main(["capture", "--data", str(tiny_data), "--out", str(out), "--quiet"]) == 0
    return out / SEQ[0] / SEQ[1]


def _variant(tiny_data, batch, tmp_path, remove) -> tuple:
    """A copy of the dataset (its PVH cache too) without the files ``remove(name) -> bool``."""
    data = tmp_path / "data"
    shutil.copytree(tiny_data, data)
    for p in (data / SEQ[0] / SEQ[1]).iterdir():
        if remove(p.name.lower()):
            p.unlink()
    return data, tmp_path / "out"


def _summary(folder):
    return json.loads((folder / layout.CAPTURE_SUMMARY).read_text())


def test_files_read_back_as_the_same_joints(batch):
    doc = _summary(batch)
    assert doc["frames"] == 30 and doc["ground_truth"] and doc["mode"] == "batch"
    assert doc["calibration"]["imu"].startswith("files") and doc["lost_packets"]["of"] == 30 * 13
    assert set(doc["rows"]) == set(ROWS) and all("written" in v for v in doc["rows"].values())
    for row in ROWS:
        d = batch / row
        z = read_joints_npz(d / layout.CAPTURE_NPZ)
        v = z["valid"]
        assert v.all() and z["joints"].shape == (30, 21, 3) and z["meta"]["model"] == "bundled"
        assert set(np.unique(z["modality"])) <= {0, 1, 2, 3} and str(z["row"]) == row
        # 8 decimals of inches: rounding 1.3e-10 m (measured 1.27e-10)
        assert np.abs(read_gt_pos(d / layout.GT_POS)[v] - z["joints"][v]).max() < 1e-9
        # the real files' bone frames ('tc-solved', detected by the reader): 10 decimals (measured 1e-8 deg)
        assert np.degrees(cv.quat_angle(read_gt_ori(d / layout.GT_ORI), z["bone_quat"])).max() < 1e-6
        # 6 decimals of metres (measured 5.0e-7)
        assert np.nanmax(np.abs(read_joints_csv(d / layout.CAPTURE_CSV)["joints"] - z["joints"])) <= 1e-6
        m = read_bvh(d / layout.CAPTURE_BVH)                     # unit and up axis detected
        assert m.meta["unit_m"] == 1.0 and m.meta["up_axis"] == "y" and m.fps == 60.0
        pos, _ = m.fk()
        err = np.linalg.norm(pos[:, [m.skeleton.index(j) for j in TC_JOINTS]] - z["joints_skeleton"], axis=-1)
        assert err.max() < 1e-8                                  # %.10g in the BVH (measured 9.2e-10 m)
        assert doc["rows"][row]["skeleton_fit_mm"] == z["meta"]["skeleton_fit_mm"]
    # the IMU row is forward kinematics of the subject's skeleton: the solved skeleton is that row
    z = read_joints_npz(batch / "imu" / layout.CAPTURE_NPZ)
    assert np.abs(z["joints_skeleton"] - z["joints"]).max() < 1e-9     # measured 0


def test_bvh_inspects_and_plays_back(batch, capsys):
    assert main(["inspect", str(batch / "fused_dl" / layout.CAPTURE_BVH), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["mapped"] == {j: j for j in TC_JOINTS} and r["missing"] == []
    assert r["playback_max_error_mm"] < 1e-6                    # MuJoCo vs FK (measured 1.8e-12 mm)


def test_without_ground_truth(tiny_data, batch, tmp_path):
    gone = {layout.GT_POS, layout.GT_ORI, "walking2_zxy_yup.bvh"}
    data, out = _variant(tiny_data, batch, tmp_path, lambda n: n in gone)
    assert main(["capture", "--data", str(data), "--out", str(out), "--quiet"]) == 0
    folder = out / SEQ[0] / SEQ[1]
    doc = _summary(folder)
    assert not doc["ground_truth"] and all("written" in v for v in doc["rows"].values())
    assert "default skeleton" in doc["skeleton"]
    # the visual branch does not look at the ground truth: the same joints
    a, b = (read_joints_npz(f / "pvh" / layout.CAPTURE_NPZ)["joints"] for f in (batch, folder))
    assert np.abs(a - b).max() < 1e-9


def test_imu_only(tiny_data, batch, tmp_path):
    data, out = _variant(tiny_data, batch, tmp_path, lambda n: n.endswith("_matte.mkv"))
    assert main(["capture", "--data", str(data), "--out", str(out), "--quiet"]) == 0
    doc = _summary(out / SEQ[0] / SEQ[1])
    assert doc["modalities"]["video"] is None and doc["modalities"]["imu"]
    assert [r for r, v in doc["rows"].items() if "written" in v] == ["imu", "imu_tsp"]
    assert doc["rows"]["pvh"]["absent"] == "no mattes in this sequence"
    assert doc["rows"]["fused_dl"]["absent"].startswith("needs pvh_tsp and imu_tsp: pvh_tsp: no mattes")
    assert not (out / SEQ[0] / SEQ[1] / "pvh").exists()


def test_video_only(tiny_data, batch, tmp_path):
    data, out = _variant(tiny_data, batch, tmp_path, lambda n: n.endswith(".sensors"))
    assert main(["capture", "--data", str(data), "--out", str(out), "--quiet", "--rows", "pvh,imu,fused_dl",
                 "--format", "npz,bvh"]) == 0
    folder = out / SEQ[0] / SEQ[1]
    doc = _summary(folder)
    assert doc["modalities"]["imu"] is None and doc["lost_packets"] is None
    assert doc["rows"]["imu"]["absent"] == "no IMU stream (.sensors) in this sequence"
    assert "imu_tsp: no IMU stream" in doc["rows"]["fused_dl"]["absent"]
    assert sorted(p.name for p in (folder / "pvh").iterdir()) == sorted([layout.CAPTURE_NPZ, layout.CAPTURE_BVH])
    a, b = (read_joints_npz(f / "pvh" / layout.CAPTURE_NPZ)["joints"] for f in (batch, folder))
    assert np.abs(a - b).max() < 1e-9


def test_live_matches_batch(tiny_data, batch, tmp_path, capsys):
    out = tmp_path / "live"
    assert main(["capture", "--data", str(tiny_data), "--out", str(out), "--live"]) == 0
    assert "latency median" in capsys.readouterr().out
    folder = out / SEQ[0] / SEQ[1]
    doc = _summary(folder)
    assert doc["mode"] == "live" and doc["live"]["frames"] == 30 and doc["live"]["fps"] > 0
    assert 0 < doc["live"]["latency_ms"]["median"] <= doc["live"]["latency_ms"]["p99"]
    for row in ROWS:
        a, b = (read_joints_npz(f / row / layout.CAPTURE_NPZ) for f in (batch, folder))
        ok = a["valid"] & b["valid"]
        assert ok.sum() >= 25, row
        # causality (a lost IMU sample held, not slerped) is the only difference: measured 7.9e-5 m
        assert np.abs(a["joints"][ok] - b["joints"][ok]).max() < 2e-4, row


def test_rerun_resumes_and_an_interruption_keeps_the_finished_folder(tiny_data, batch, tmp_path, monkeypatch):
    import totalcap.estimator.capture as capture

    data, out = _variant(tiny_data, batch, tmp_path, lambda n: n.endswith("_matte.mkv"))
    argv = ["capture", "--data", str(data), "--out", str(out), "--quiet", "--rows", "imu", "--format", "npz"]
    assert main(argv) == 0
    summary = out / SEQ[0] / SEQ[1] / layout.CAPTURE_SUMMARY
    before = summary.read_text()
    monkeypatch.setattr(capture, "capture_sequence", lambda *a, **k: pytest.fail("not skipped"))
    assert main(argv) == 0                                    # the same request: skipped
    monkeypatch.undo()

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(capture, "write_row", interrupted)
    assert main(argv[:-1] + ["csv"]) == 130                  # another request, interrupted while writing
    assert summary.read_text() == before and (out / SEQ[0] / SEQ[1] / "imu" / layout.CAPTURE_NPZ).exists()
    assert [p.name for p in (out / SEQ[0]).iterdir()] == [SEQ[1]]   # no temporary folder left


def test_a_rig_the_visual_branch_refuses_leaves_the_imu_rows(tiny_data, batch, tmp_path):
    # two cameras: no floor point is seen by enough of them, the visual branch raises; the rows
    # it feeds are absent with that reason and the IMU rows are written
    data, out = _variant(tiny_data, batch, tmp_path,
                         lambda n: n.endswith("_matte.mkv") and not n.endswith(("cam1_matte.mkv", "cam2_matte.mkv")))
    assert main(["capture", "--data", str(data), "--out", str(out), "--quiet", "--format", "npz"]) == 0
    doc = _summary(out / SEQ[0] / SEQ[1])
    assert doc["modalities"]["video"]["cameras"] == ["cam1", "cam2"]
    assert doc["rows"]["pvh"]["absent"].startswith("the visual branch failed:")
    assert "written" in doc["rows"]["imu"] and "written" in doc["rows"]["imu_tsp"]


def test_unknown_row_and_format_are_refused(tiny_data, tmp_path, capsys):
    for opt, val, msg in (("--rows", "pvh,nope", "unknown row nope"), ("--format", "fbx", "unknown format fbx")):
        assert main(["capture", "--data", str(tiny_data), "--out", str(tmp_path / "o"), opt, val]) == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_video_of_the_capture(tiny_data, batch, tmp_path):
    data, out = _variant(tiny_data, batch, tmp_path, lambda n: False)
    assert main(["capture", "--data", str(data), "--out", str(out), "--quiet", "--rows", "imu,fused_dl",
                 "--format", "npz", "--video", "1"]) == 0
    folder = out / SEQ[0] / SEQ[1]
    assert _summary(folder)["extra_files"]["video"] == {"file": layout.capture_video_name("cam1"), "row": "fused_dl",
                                                        "camera": "cam1", "frames": 30}
    assert (folder / layout.capture_video_name("cam1")).stat().st_size > 0
