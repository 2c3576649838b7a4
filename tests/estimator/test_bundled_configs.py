"""The training configs under scripts/ load, the bundled model is what scripts/bundled_v2_config.json
trains, and scripts/ship_bundled.py changes only what it is told."""
import json
from pathlib import Path

import torch

from totalcap.estimator.model import BUNDLED_DIR
from totalcap.estimator.train import TrainingConfig, load_config

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"
STEPS = ("finetune_config.json", "finetune_config_2.json", "finetune_config_3.json", "finetune_config_4.json")


def test_every_shipped_config_loads():
    files = sorted(SCRIPTS.glob("*config*.json"))
    assert len(files) >= 4
    for f in files:
        load_config(f)          # raises UserError naming the file on an unknown setting or bad JSON


def test_fine_tuning_steps_change_only_the_schedule_and_add_subjects():
    cfgs = [load_config(SCRIPTS / f).to_dict() for f in STEPS]
    for c in cfgs[1:3]:
        assert {k for k in c if c[k] != cfgs[0][k]} == {"cnn_epochs", "cnn_lr"}
    assert [c["cnn_lr"] for c in cfgs[:3]] == sorted((c["cnn_lr"] for c in cfgs[:3]), reverse=True)
    last = cfgs[3]
    assert {k for k in last if last[k] != cfgs[2][k]} == {"subjects", "cnn_lr"}
    assert set(cfgs[0]["subjects"]) < set(last["subjects"])


def test_bundled_model_was_trained_by_the_v2_configs_on_mesh_bodies():
    """scripts/train_bundled_v2.sh: the CNN of the finetune stage (16 epochs from the first
    round's), then the LSTMs, fusion and root velocity of the lstms stage on it, whose config
    differs from the finetune one only in laying the IMU skeleton on all visual joints."""
    m = torch.load(BUNDLED_DIR / "model.pt", map_location="cpu", weights_only=True)
    stored = TrainingConfig.from_dict(m["meta"]["training"]).to_dict()    # later settings at their defaults
    want = load_config(SCRIPTS / "bundled_v2_lstm_config.json").to_dict()
    # the stored config went through JSON: compare in that form
    assert json.loads(json.dumps(stored)) == json.loads(json.dumps(want))
    finetune = load_config(SCRIPTS / "bundled_v2_finetune_config.json").to_dict()
    assert {k for k in want if want[k] != finetune[k]} == {"estimator"}
    assert {k for k in want["estimator"] if want["estimator"][k] != finetune["estimator"][k]} == {"imu_anchor"}
    assert m["meta"]["bodies"] == ["mesh"] and m["meta"]["cnn_from"].endswith("model_b")
    assert len(m["meta"]["history"]["cnn"]) == finetune["cnn_epochs"]
    assert m["config"]["imu_anchor"] == "joints"
    assert m["config"]["cnn_views"] == 2
    # shipped by scripts/ship_bundled.py: the IMU root on foot contact alone (the model card)
    assert m["config"]["imu_root"] == "contact"
    assert m["meta"]["inference_overrides"] == {"imu_root": {"trained": "auto", "shipped": "contact"}}
    assert "bones" in m and "root_vel" in m


def test_bundled_training_sources_allow_redistributing_the_weights():
    doc = json.loads((BUNDLED_DIR / "training_sources.json").read_text())
    assert {s["licence"] for s in doc["sources"]} == {"CC-BY-SA-3.0"}
    assert len(doc["clips"]) == 189 and {c["licence"] for c in doc["clips"]} == {"CC-BY-SA-3.0"}
    actors = {c["clip"].rsplit("/", 1)[-1].split("_")[1] for c in doc["clips"]}
    assert actors == {"bd", "bk", "dg"}            # mm and tr are held out (the held-out-motion table)


def test_sequence_names_all_and_non_test_select_the_training_split(tiny_dataset):
    from totalcap.estimator.train import TrainingConfig, training_sequences

    def picked(seqs):
        cfg = TrainingConfig(subjects=("S1",), sequences=seqs)
        return [r.seq for _, r in training_sequences([tiny_dataset], cfg)]

    assert picked(("non-test",)) == ["walking1"]            # walking2 is a TotalCapture test sequence
    assert picked(("all",)) == ["walking1", "walking2"]
    assert picked(("walking2",)) == ["walking2"]


def test_ship_script_changes_only_the_named_inference_settings(tmp_path, capsys):
    from tests.conftest import load_script
    from totalcap.estimator.model import TotalCaptureModel

    ship = load_script("ship_bundled")
    src = TotalCaptureModel.load("bundled")
    want = "hold" if src.config.imu_root != "hold" else "contact"
    assert ship.main(["--model", "bundled", "--set", f"imu_root={want}", "--set", "root_blend_s=0.25",
                      "--out", str(tmp_path)]) == 0
    got = TotalCaptureModel.load(tmp_path)
    assert got.config.imu_root == want and got.config.root_blend_s == 0.25
    assert got.meta["inference_overrides"]["imu_root"] == {"trained": src.config.imu_root, "shipped": want}
    for a, b in zip(src.cnn.state_dict().values(), got.cnn.state_dict().values()):
        assert torch.equal(a, b)
    assert ship.main(["--model", "bundled", "--set", "no_such_field=1", "--out", str(tmp_path / "x")]) == 2
    assert "no_such_field" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_ship_script_lists_each_source_clip_once(tmp_path):
    from tests.conftest import load_script

    ship = load_script("ship_bundled")
    src = {"sources": [{"name": "hdm05", "licence": "CC-BY-SA-3.0"}],
           "clips": [{"source_clip": f"train/{n}.amc", "source": "hdm05", "licence": "CC-BY-SA-3.0", "sha256": n * 4,
                      "augmentation": aug} for n, aug in (("b", []), ("a", []), ("a", ["mirror"]))]}
    (tmp_path / "sources.json").write_text(json.dumps(src))
    assert ship.main(["--model", "bundled", "--sources", str(tmp_path / "sources.json"), "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "training_sources.json").read_text())
    assert [c["clip"] for c in doc["clips"]] == ["train/a.amc", "train/b.amc"]
    assert doc["sources"] == src["sources"] and doc["clips"][0]["sha256"] == "aaaa"
    (tmp_path / "bad.json").write_text(json.dumps({"clips": [{}]}))
    assert ship.main(["--model", "bundled", "--sources", str(tmp_path / "bad.json"), "--out", str(tmp_path / "n")]) == 2
    assert not (tmp_path / "n").exists()
