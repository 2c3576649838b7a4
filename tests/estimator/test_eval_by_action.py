"""scripts/eval_by_action.py: motion classes from clip names and the per-class means."""
import json

from tests.conftest import load_script


def test_classes_of_hdm05_and_other_clips():
    m = load_script("eval_by_action")
    assert m.motion_class("/x/HDM_mm_kickLFront1Reps_019_120.amc") == "kickLFront"
    assert m.motion_class("HDM_tr_elbowToKnee1RepsLelbowStart_021_120.amc") == "elbowToKnee"
    assert m.motion_class("HDM_bd_depositFloorR_001_120.amc") == "depositFloorR"
    assert m.motion_class("/data/bvh/dataset-1_walk_normal_001.bvh") == "dataset-1_walk_normal_001"


def test_table_means_each_class_over_its_clips(tmp_path):
    m = load_script("eval_by_action")
    for k, src in ((0, "HDM_mm_squat1Reps_001_120.amc"), (1, "HDM_tr_squat3Reps_002_120.amc")):
        d = tmp_path / f"d{k}"
        d.mkdir()
        (d / "manifest.json").write_text(json.dumps({"shards": {f"S{k}/a": {"source": f"/c/{src}"}}}))
    per = lambda a, b: {"mean": (a + b) / 2, "per_sequence": {"S0/a": a, "S1/a": b}}  # noqa: E731
    doc = {"mpjpe_mm": {"pvh": per(100, 120), "fused_dl": per(20, 30), "imu_tsp": per(40, 50)},
           "mpjpe_rel_mm": {"imu_tsp": per(10, 14)}}
    lines = m.table(doc, m.sequence_classes([tmp_path / "d0", tmp_path / "d1"])).splitlines()
    assert lines[2] == "| squat | 2 | 110 | – | 45 (12) | 25 |"
