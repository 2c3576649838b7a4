"""One fair table (totalcap.estimator.evaluate.summarize) on hand-built sequence outputs.

Oracle: every prediction is the ground truth moved by a known constant, so each figure (the
fair-frame mean, the coverage, the fallback frames' mean) is a number worked out by hand.
"""
import numpy as np
import pytest

from totalcap.estimator.evaluate import frame_masks, print_report, summarize
from totalcap.estimator.model import SequenceOutput

J = 21


def _gt(T, seed):
    return np.random.default_rng(seed).normal(size=(T, J, 3))


def _moved(gt, mm, frames=slice(None)):
    """``gt`` with ``frames`` moved ``mm`` millimetres along X (the MPJPE there is ``mm``)."""
    out = np.array(gt, float, copy=True)
    out[frames, :, 0] += mm / 1000.0
    return out


@pytest.fixture
def outputs():
    # S1/walking2: 10 frames; the visual branch loses frames 0-1 (the IMU rows run alone there,
    # 50 mm off, 20 mm elsewhere); the ground truth is missing at frame 9
    gt = _gt(10, 0)
    gt[9] = np.nan
    pvh = _moved(gt, 10.0)
    pvh[:2] = np.nan
    imu = _moved(_moved(gt, 20.0), 30.0, slice(0, 2))
    fused = _moved(gt, 15.0)
    fused[:2] = _moved(gt, 40.0)[:2]
    vis_ok = np.ones(10, bool)
    vis_ok[:2] = False
    a = SequenceOutput("S1/walking2", {"pvh": pvh, "pvh_tsp": None, "imu": imu, "imu_tsp": None,
                                       "fused_mean": fused, "fused_dl": None}, vis_ok, np.ones(10, bool), gt)
    # S4/acting3: 5 frames, IMUs only (no visual branch), 30 mm; the fused row absent
    gt2 = _gt(5, 1)
    b = SequenceOutput("S4/acting3", {"pvh": None, "pvh_tsp": None, "imu": _moved(gt2, 30.0), "imu_tsp": None,
                                      "fused_mean": None, "fused_dl": None}, None, np.ones(5, bool), gt2)
    # S2/freestyle3: 4 frames, every IMU sample lost at frame 3 (the fused row on vision alone, 12 mm);
    # the visual branch has no frame at all: its row counts as unavailable here
    gt3 = _gt(4, 2)
    imu3 = _moved(gt3, 25.0)
    imu3[3] = np.nan
    fused3 = _moved(gt3, 18.0)
    fused3[3] = _moved(gt3, 12.0)[3]
    c = SequenceOutput("S2/freestyle3", {"pvh": np.full((4, J, 3), np.nan), "pvh_tsp": None, "imu": imu3,
                                         "imu_tsp": None, "fused_mean": fused3, "fused_dl": None},
                       np.array([True, True, True, True]), np.array([True, True, True, False]), gt3)
    return [a, b, c]


def test_fair_frame_masks(outputs):
    m = frame_masks(outputs[0])
    assert m["gt"].tolist() == [True] * 9 + [False]
    assert m["fair"].tolist() == [False, False] + [True] * 7 + [False]
    assert m["imu_alone"].tolist() == [True, True] + [False] * 8
    assert frame_masks(outputs[1])["fair"].all() and not frame_masks(outputs[1])["imu_alone"].any()
    m3 = frame_masks(outputs[2])
    assert m3["fair"].tolist() == [True, True, True, False]      # the all-NaN PVH row does not empty it
    assert m3["vision_alone"].tolist() == [False, False, False, True]


def test_every_row_over_the_same_frames(outputs):
    doc = summarize(outputs)
    t = doc["mpjpe_mm"]
    assert t["pvh"]["mean"] == pytest.approx(10.0) and t["pvh"]["frames"] == 7
    assert t["pvh"]["per_sequence"] == {"S1/walking2": pytest.approx(10.0), "S2/freestyle3": None}
    # IMU: 7 fair frames at 20 mm (S1), 5 at 30 (S4), 3 at 25 (S2)
    assert t["imu"]["frames"] == 15
    assert t["imu"]["mean"] == pytest.approx((7 * 20 + 5 * 30 + 3 * 25) / 15)
    assert t["fused_mean"]["mean"] == pytest.approx((7 * 15 + 3 * 18) / 10)
    assert t["pvh_tsp"] is None and t["fused_dl"] is None
    assert doc["frames"] == 19 and doc["fair_frames"] == 15


def test_coverage_and_own_frames(outputs):
    t = summarize(outputs)["mpjpe_mm"]
    cov = t["pvh"]["coverage"]
    assert cov["per_sequence"] == {"S1/walking2": pytest.approx(7 / 9), "S2/freestyle3": 0.0}
    assert cov["overall"] == pytest.approx(7 / 13)
    assert t["imu"]["coverage"]["per_sequence"] == {"S1/walking2": 1.0, "S4/acting3": 1.0,
                                                    "S2/freestyle3": pytest.approx(3 / 4)}
    assert t["imu"]["coverage"]["overall"] == pytest.approx(17 / 18)
    # the row over its own frames (the old table): S1's two IMU-only frames at 50 mm included
    assert t["imu"]["own"] == {"frames": 17, "mean": pytest.approx((2 * 50 + 7 * 20 + 5 * 30 + 3 * 25) / 17)}


def test_fallback_frames(outputs):
    t = summarize(outputs)["mpjpe_mm"]
    assert "fallback" not in t["pvh"]
    assert t["imu"]["fallback"] == {"frames": 2, "mean": pytest.approx(50.0),
                                    "per_sequence": {"S1/walking2": pytest.approx(50.0)}}
    assert t["fused_mean"]["fallback"]["frames"] == 2 and t["fused_mean"]["fallback"]["mean"] == pytest.approx(40.0)
    assert t["fused_mean"]["fallback_vision"] == {"frames": 1, "mean": pytest.approx(12.0),
                                                  "per_sequence": {"S2/freestyle3": pytest.approx(12.0)}}


def test_report_shows_coverage_and_fallback(outputs):
    lines = []
    print_report(summarize(outputs), out=lines.append)
    text = "\n".join(lines)
    assert "every row over the same 15 frames" in text
    assert "3D PVH 54 %" in text and "Solved IMU 94 %" in text
    assert "without vision (IMUs alone, 2 frames), absolute: Solved IMU 50.0, Fused-Mean 40.0 mm" in text
    assert "without IMUs (vision alone, 1 frames), absolute: Fused-Mean 12.0 mm" in text
