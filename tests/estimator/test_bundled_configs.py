"""The training configs under scripts/ load, and the bundled model is what the last fine-tuning step trains."""
import json
from pathlib import Path

import torch

from totalcap.estimator.model import BUNDLED_DIR
from totalcap.estimator.train import load_config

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


def test_bundled_model_was_trained_by_the_last_step():
    m = torch.load(BUNDLED_DIR / "model.pt", map_location="cpu", weights_only=True)
    stored = m["meta"]["training"]
    want = load_config(SCRIPTS / STEPS[-1]).to_dict()
    # settings added after the bundled model was trained (defaults: root_vel_*, estimator.imu_root, ...)
    want = {k: v for k, v in want.items() if k in stored}
    want["estimator"] = {k: v for k, v in want["estimator"].items() if k in stored["estimator"]}
    # the stored config went through JSON: compare in that form
    assert json.loads(json.dumps(stored)) == json.loads(json.dumps(want))
    assert m["config"]["cnn_views"] == 2
    assert len(m["meta"]["history"]["cnn"]) == want["cnn_epochs"]


def test_sequence_names_all_and_non_test_select_the_training_split(tiny_dataset):
    from totalcap.estimator.train import TrainingConfig, training_sequences

    def picked(seqs):
        cfg = TrainingConfig(subjects=("S1",), sequences=seqs)
        return [r.seq for _, r in training_sequences([tiny_dataset], cfg)]

    assert picked(("non-test",)) == ["walking1"]            # walking2 is a TotalCapture test sequence
    assert picked(("all",)) == ["walking1", "walking2"]
    assert picked(("walking2",)) == ["walking2"]
