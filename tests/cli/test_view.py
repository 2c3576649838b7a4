"""``totalcap view``: a Rerun recording of one sequence, read back with rerun's own RRD reader.

The recording tests need the optional extra (``pip install 'totalcap[viewer]'``) and are skipped,
with that reason, without it; the error message without it is tested either way.
"""
import sys
from collections import defaultdict

import numpy as np
import pytest

from totalcap.cli import main
from totalcap.cli.commands import view as view_cmd
from totalcap.cli import viewer
from totalcap.sim.core.topology import TC_SENSORS

from tests.cli.test_video import _walk, make_tiny_dataset

T = 10
OFFSET_M = 0.05          # the estimate is the ground truth moved 5 cm along +X: its error is 50 mm


def _needs_rerun():
    return pytest.importorskip("rerun", reason="rerun-sdk is not installed: pip install 'totalcap[viewer]'")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    data = make_tiny_dataset(root / "data", T=T)
    make_tiny_dataset(root / "data", T=3, subject="S2", seq="acting1")      # a second sequence
    cap = root / "capture" / "S1" / "walking1" / "fused_dl"
    cap.mkdir(parents=True)
    est = _walk(T) + np.array([OFFSET_M, 0.0, 0.0])
    est[3] = np.nan                                               # a frame without an estimate
    np.savez(cap / "joints.npz", joints=est)
    return root, data


def _read_rrd(path):
    """entity path -> {'frames': sorted frame indices, 'columns': {name: [values per row]}}."""
    from rerun.chunk import RrdReader

    out = defaultdict(lambda: {"frames": [], "columns": defaultdict(list)})
    for ch in RrdReader(path).store().stream():
        rb = ch.to_record_batch()
        e = out[ch.entity_path]
        if "frame" in rb.schema.names:
            e["frames"] += rb.column("frame").to_pylist()
        for name in rb.schema.names:
            if ":" in name:
                e["columns"][name] += rb.column(name).to_pylist()
    for e in out.values():
        e["frames"] = sorted(e["frames"])
    return out


def test_recording_holds_every_stream_on_one_timeline(dataset, tmp_path, capsys):
    _needs_rerun()
    root, data = dataset
    rrd = tmp_path / "seq.rrd"
    assert main(["view", str(data), "--sequence", "S1/walking1", "--capture", str(root / "capture"),
                 "--out", str(rrd)]) == 0
    assert f"rerun {rrd}" in capsys.readouterr().out
    rec = _read_rrd(rrd)
    frames = list(range(T))
    cams = [f"cam{k}" for k in range(1, 9)]
    expect = (["/world/ground_truth/joints", "/world/ground_truth/bones", "/world/estimate/fused_dl/joints",
               "/world/estimate/fused_dl/bones", "/error/fused_dl"]
              + [f"/world/cameras/{c}/image" for c in cams]
              + [f"/imu/{q}/{s}" for q in ("acc", "gyro") for s in TC_SENSORS])
    for ent in expect:
        assert rec[ent]["frames"] == frames, ent
    for c in cams:
        assert len(rec[f"/world/cameras/{c}"]["columns"]["Transform3D:translation"]) == 1
        assert len(rec[f"/world/cameras/{c}/image"]["columns"]["Pinhole:image_from_camera"]) == 1
    # the values: ground truth positions, the estimate's error (oracle 50 mm; NaN where absent), IMU
    gt = np.array(rec["/world/ground_truth/joints"]["columns"]["Points3D:positions"])
    np.testing.assert_allclose(gt, _walk(T), atol=1e-4)           # the file holds inches to 4 decimals
    err = np.array(rec["/error/fused_dl"]["columns"]["Scalars:scalars"], float)[:, 0]
    assert np.isnan(err[3]) and np.allclose(np.delete(err, 3), 1000 * OFFSET_M, atol=0.2)
    assert rec["/world/estimate/fused_dl/joints"]["columns"]["Points3D:positions"][3] == []
    acc = np.array(rec["/imu/acc/Head"]["columns"]["Scalars:scalars"])
    np.testing.assert_allclose(acc[:, 2], 9.81 + np.sin(2 * np.pi * np.arange(T) / 60), atol=1e-3)


def test_image_step_and_no_images(dataset, tmp_path):
    _needs_rerun()
    _, data = dataset
    doc = viewer.write_recording(data, "S1", "walking1", tmp_path / "a.rrd", image_step=3, log=lambda *a: None)
    assert doc["frames"] == T and set(doc["images"].values()) == {4}          # frames 0, 3, 6, 9
    rec = _read_rrd(tmp_path / "a.rrd")
    assert rec["/world/cameras/cam5/image"]["frames"] == [0, 3, 6, 9]
    doc = viewer.write_recording(data, "S1", "walking1", tmp_path / "b.rrd", images="none", log=lambda *a: None)
    assert set(doc["images"].values()) == {0}
    assert "/world/estimate/fused_dl/joints" not in _read_rrd(tmp_path / "b.rrd")


def test_the_first_sequence_by_default(dataset, tmp_path, capsys):
    _needs_rerun()
    _, data = dataset
    assert main(["view", str(data), "--images", "none", "--out", str(tmp_path / "a.rrd")]) == 0
    out = capsys.readouterr().out
    assert "2 sequences" in out and "showing S1/walking1" in out and f"{T} frames at 60 Hz" in out


def test_without_rerun_the_error_names_the_extra(dataset, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)                 # `import rerun` raises ImportError
    _, data = dataset
    assert main(["view", str(data), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "pip install 'totalcap[viewer]'" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize("argv,message", [
    (["--sequence", "S1/walking9"], "sequences there: S1/walking1"),
    (["--sequence", "walking1"], "expected SUBJECT/SEQUENCE"),
    (["--capture", "EMPTY"], "no S1/walking1/<row>/joints.npz"),
])
def test_bad_sequence_or_capture_is_one_line(dataset, tmp_path, capsys, argv, message):
    _, data = dataset
    (tmp_path / "empty").mkdir()
    argv = [str(tmp_path / "empty") if a == "EMPTY" else a for a in argv]
    assert main(["view", str(data), "--out", str(tmp_path / "x.rrd")] + argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.rrd").exists()


def test_image_kinds_agree():
    assert view_cmd.IMAGE_KINDS == viewer.IMAGE_KINDS


def test_capture_alignment_comes_from_its_summary(dataset, tmp_path):
    root, _ = dataset
    est, align = viewer.read_capture(root / "capture", "S1", "walking1")
    assert list(est) == ["fused_dl"] and est["fused_dl"].shape == (T, 21, 3) and align is None
    cap = tmp_path / "cap" / "S1" / "walking1"
    (cap / "imu_tsp").mkdir(parents=True)
    np.savez(cap / "imu_tsp" / "joints.npz", joints=np.zeros((4, 21, 3)))
    (cap / "summary.json").write_text('{"request": {"align": "start"}}')
    assert viewer.read_capture(tmp_path / "cap", "S1", "walking1")[1] == "start"
    np.savez(cap / "imu_tsp" / "joints.npz", joints=np.zeros((4, 20, 3)))
    with pytest.raises(viewer.FormatError, match=r"expected shape \(T, 21, 3\)"):
        viewer.read_capture(tmp_path / "cap", "S1", "walking1")
