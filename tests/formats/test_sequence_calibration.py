"""A sequence's own calibration.cal (a studio per sequence) is preferred over the dataset root's;
a dataset with only the root file (the real TotalCapture downloads) reads as before."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import look_at
from totalcap.sim.formats import totalcapture as tc
from totalcap.sim.formats.calibration import write_calibration


def _cams(n: int, radius: float):
    return [look_at(f"cam{i + 1}", (radius * np.cos(i), radius * np.sin(i), 2.0), (0, 0, 1), 64, 36, 50.0)
            for i in range(n)]


def _sequence(root: Path, subject: str, seq: str) -> None:
    rng = np.random.default_rng(0)
    tc.write_ground_truth(root / subject / seq, rng.uniform(-1, 1, (3, 21, 3)),
                          cv.quat_normalize(rng.normal(size=(3, 21, 4))))


def _centers(cams) -> np.ndarray:
    return np.array([c.center for c in cams])


def test_a_sequence_calibration_is_preferred_over_the_root_one(tmp_path):
    for seq in ("walking1", "walking2", "acting1"):
        _sequence(tmp_path, "S1", seq)
    root, own1, own2 = _cams(8, 5.0), _cams(6, 4.0), _cams(11, 6.5)
    write_calibration(tmp_path / "calibration.cal", root)
    write_calibration(tmp_path / "S1" / "walking1" / "calibration.cal", own1)
    write_calibration(tmp_path / "S1" / "acting1" / "calibration.cal", own2)
    refs = {r.seq: r for r in tc.discover(tmp_path)}
    assert set(refs) == {"walking1", "walking2", "acting1"}    # a calibration makes no sequence of its own
    assert refs["walking1"].calibration == tmp_path / "S1" / "walking1" / "calibration.cal"
    assert refs["acting1"].calibration == tmp_path / "S1" / "acting1" / "calibration.cal"
    assert refs["walking2"].calibration == tmp_path / "calibration.cal"
    for seq, want in (("walking1", own1), ("walking2", root), ("acting1", own2)):
        cams = tc.load_sequence(tmp_path, "S1", seq).cameras
        assert len(cams) == len(want)
        np.testing.assert_allclose(_centers(cams), _centers(want), atol=1e-9)   # round trip through the file


def test_sequence_calibrations_without_a_root_one(tmp_path):
    _sequence(tmp_path, "S2", "rom1")
    _sequence(tmp_path, "S2", "rom2")
    write_calibration(tmp_path / "S2" / "rom1" / "calibration.cal", _cams(7, 4.5))
    refs = {r.seq: r for r in tc.discover(tmp_path)}
    assert len(tc.load_sequence(tmp_path, "S2", "rom1").cameras) == 7
    assert refs["rom2"].calibration is None    # another sequence's rig is never borrowed


def test_a_root_only_dataset_is_unchanged(tmp_path):
    for subj, seq in (("S1", "walking1"), ("S2", "acting3")):
        _sequence(tmp_path, subj, seq)
    write_calibration(tmp_path / "calibration.cal", _cams(8, 5.0))
    # a deeper calibration outside any sequence folder (a subject's, a modality folder's) is not a sequence's own:
    # the shallowest one is the dataset's, as in the real archives
    write_calibration(tmp_path / "S1" / "calibration.cal", _cams(3, 3.0))
    write_calibration(tmp_path / "vicon" / "calibration.cal", _cams(2, 3.0))
    refs = tc.discover(tmp_path)
    assert [(r.subject, r.seq) for r in refs] == [("S1", "walking1"), ("S2", "acting3")]
    assert all(r.calibration == tmp_path / "calibration.cal" for r in refs)
    assert len(tc.load_sequence(tmp_path, "S2", "acting3").cameras) == 8
