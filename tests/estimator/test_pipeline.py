"""End to end on a tiny generated dataset: train (all stages) -> resume -> evaluate -> JSON/table."""
import json

import numpy as np
import pytest

from totalcap.estimator.evaluate import evaluate, print_report, summarize
from totalcap.estimator.model import TotalCaptureModel
from totalcap.estimator.train import CHECKPOINT, TrainingConfig, train

from totalcap.sim.core.topology import TC_JOINTS

from totalcap.estimator.metrics import ROWS  # noqa: E402  (the table's six rows)


def _cfg():
    return TrainingConfig(seed=0, subjects=("S1",), sequences=("walking1",), cnn_epochs=2, cnn_batch=16,
                          cnn_width=4, cnn_hidden=32, tsp_hidden=16, tsp_layers=1, tsp_epochs=2,
                          fusion_hidden=16, fusion_epochs=2, device="cpu")


def test_train_resume_evaluate(tiny_dataset, tmp_path):
    out = tmp_path / "model"
    logs = []
    model = train([tiny_dataset], out, _cfg(), progress=False, log=logs.append)
    for f in ("model.pt", "config.json", "loss_curve.png", CHECKPOINT):
        assert (out / f).exists(), f
    assert all(x is not None for x in (model.cnn, model.tsp_vis, model.tsp_imu, model.fusion))
    # rerunning the same command resumes from the finished checkpoint and trains nothing new
    logs2 = []
    again = train([tiny_dataset], out, _cfg(), progress=False, log=logs2.append)
    assert not any(": epoch " in l for l in logs2), logs2
    for a, b in zip(model.cnn.state_dict().values(), again.cnn.state_dict().values()):
        assert (a == b).all()
    # the saved model loads and evaluates on the test split (walking2)
    loaded = TotalCaptureModel.load(out)
    doc = evaluate(tiny_dataset, loaded, split="test", align="start", log=None)   # "auto" may trim lag frames
    assert doc["frames"] == 80
    assert doc["joints"] == list(TC_JOINTS)
    for key in ("mpjpe_mm", "mpjpe_rel_mm", "mpjpe16_mm"):
        for row in ROWS:
            r = doc[key][row]
            assert r is not None and set(r["per_sequence"]) == {"S1/walking2"}
            assert np.isfinite(r["mean"]) and 0 < r["mean"] < 2000      # mm; an untrained-ish model, but finite
    json.dumps(doc)                                                        # serialisable
    lines = []
    print_report(doc, lines.append)
    assert "Fused-DL" in "\n".join(lines)


def test_changed_config_refuses_to_resume(tiny_dataset, tmp_path):
    out = tmp_path / "m"
    cfg = _cfg()
    cfg.cnn_epochs = 1
    cfg.tsp_epochs = cfg.fusion_epochs = 1
    train([tiny_dataset], out, cfg, progress=False, log=lambda *_: None)
    cfg.cnn_epochs = 3
    from totalcap.sim.core.errors import UserError

    with pytest.raises(UserError, match="another configuration"):
        train([tiny_dataset], out, cfg, progress=False, log=lambda *_: None)


def test_cnn_from_retrains_only_the_temporal_stages(tiny_dataset, tmp_path):
    """train(cnn_from=...) keeps that model's CNN bit for bit (even with other CNN settings in the
    config) and trains the LSTMs and the fusion on its estimates, with another symmetric-view count."""
    from dataclasses import replace

    from totalcap.estimator.model import EstimatorConfig

    first = train([tiny_dataset], tmp_path / "a", _cfg(), progress=False, log=lambda *_: None)
    cfg = replace(_cfg(), cnn_width=8, estimator=EstimatorConfig(cnn_views=4))
    logs = []
    second = train([tiny_dataset], tmp_path / "b", cfg, progress=False, log=logs.append, cnn_from=str(tmp_path / "a"))
    assert not any(l.startswith("cnn: epoch") for l in logs), logs
    assert any(l.startswith("tsp_vis: epoch") for l in logs), logs
    for a, b in zip(first.cnn.state_dict().values(), second.cnn.state_dict().values()):
        assert (a == b).all()
    loaded = TotalCaptureModel.load(tmp_path / "b")
    assert loaded.config.cnn_views == 4 and loaded.meta["cnn_from"] == str(tmp_path / "a")
    assert any((a != b).any() for a, b in zip(first.tsp_vis.state_dict().values(),
                                              loaded.tsp_vis.state_dict().values()))


def test_cnn_init_fine_tunes_from_a_model(tiny_dataset, tmp_path):
    """train(cnn_init=...) starts the CNN from that model's weights and architecture (not the config's
    width) and trains it further; it cannot be combined with cnn_from."""
    from dataclasses import replace

    from totalcap.sim.core.errors import UserError

    first = train([tiny_dataset], tmp_path / "a", _cfg(), progress=False, log=lambda *_: None)
    cfg = replace(_cfg(), cnn_width=8, cnn_epochs=1, cnn_lr=1e-4)
    logs = []
    tuned = train([tiny_dataset], tmp_path / "b", cfg, progress=False, log=logs.append, cnn_init=str(tmp_path / "a"))
    assert any("starting from the given model" in l for l in logs) and any(l.startswith("cnn: epoch") for l in logs)
    assert tuned.cnn.config == first.cnn.config                    # width 4 as the source, not the config's 8
    diffs = [float((a - b).abs().max()) for a, b in zip(first.cnn.state_dict().values(),
                                                         tuned.cnn.state_dict().values()) if a.is_floating_point()]
    assert 0 < max(diffs) < 0.5                                     # moved a little from where it started
    assert TotalCaptureModel.load(tmp_path / "b").meta["cnn_init"] == str(tmp_path / "a")
    with pytest.raises(UserError, match="exclude"):
        train([tiny_dataset], tmp_path / "c", cfg, progress=False, log=lambda *_: None, cnn_from="bundled",
              cnn_init="bundled")


def test_branch_estimates_are_kept_per_sequence_and_reused(tiny_dataset, tmp_path, monkeypatch):
    """The LSTMs' inputs are written once per sequence; a rerun reads them back (the same arrays,
    nothing recomputed); another estimator setting empties the folder and computes them again."""
    from dataclasses import replace

    import totalcap.estimator.train as T

    cfg = replace(_cfg(), sequences=("all",))
    tr = T.Trainer(tmp_path, cfg, [tiny_dataset], progress=False, log=lambda *a: None)
    refs = T.training_sequences(tr.roots, cfg)
    model = TotalCaptureModel(None, None, None, None, cfg.estimator)
    first = T.cached_branch_estimates(tr, model, refs)
    assert len(refs) == 2 and len(sorted((tmp_path / T.ESTIMATES).glob("*.npz"))) == 2
    assert first[0]["vis"] is None and first[0]["imu"].shape == first[0]["gt"].shape
    calls = []
    real = T.branch_estimates
    monkeypatch.setattr(T, "branch_estimates", lambda m, r, *a, **k: calls.append(r) or real(m, r, *a, **k))
    again = T.cached_branch_estimates(tr, model, refs)
    assert calls == []
    for a, b in zip(first, again):
        assert a.keys() == b.keys()
        for k in a:
            assert (a[k] is None and b[k] is None) or np.array_equal(a[k], b[k]), k
    other = replace(model, config=replace(model.config, bone_posture="none"))
    T.cached_branch_estimates(tr, other, refs)
    assert len(calls) == 2
    # a dataset regenerated in place (its manifest changed) has another key
    root = tmp_path / "regenerated"
    root.mkdir()
    moved = [(root, r) for _, r in refs]
    (root / "manifest.json").write_text((tiny_dataset / "manifest.json").read_text())
    key = T._estimates_key(other, moved)
    assert key == T._estimates_key(other, moved)
    (root / "manifest.json").write_text((tiny_dataset / "manifest.json").read_text() + " ")
    assert T._estimates_key(other, moved) != key
