"""Model and checkpoint files are data: a pickle that would run code is refused, and never run.

The payload files below are live: loaded the unsafe way (``weights_only=False``) they create
a marker file, which the tests check first (the oracle that the payload works). Every
loader of the estimator (the model, a CNN checkpoint, a training checkpoint, ``totalcap
evaluate --model``) must refuse them with one UserError naming the file, exit status 2
from the command line, and leave no marker.
"""
import builtins
import os
import pickle

import numpy as np
import pytest
import torch

from totalcap.cli import main
from totalcap.estimator import volumetric as V
from totalcap.estimator.model import TotalCaptureModel
from totalcap.estimator.tensor_files import load_tensor_file, to_plain
from totalcap.estimator.train import CHECKPOINT, Trainer, TrainingConfig, train
from totalcap.sim.core.errors import UserError


class _OpenPayload:
    """Unpickled, it calls ``open(marker, 'w')``: creates the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.open, (self.marker, "w"))


class _SystemPayload:
    """Unpickled, it runs ``touch marker`` through ``os.system``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


def _write_payload(path, marker, kind: str):
    obj = {"format": "totalcap-model-1", "config": {}, "cnn": None, "meta": {"x": None}}
    if kind == "torch-open":
        obj["meta"]["x"] = _OpenPayload(marker)
        torch.save(obj, path)
    elif kind == "torch-system":
        obj["meta"]["x"] = _SystemPayload(marker)
        torch.save(obj, path)
    else:                      # a bare pickle (no torch zip container), protocol 2 and the default
        obj["meta"]["x"] = _OpenPayload(marker)
        with open(path, "wb") as f:
            pickle.dump(obj, f, protocol=2 if kind == "pickle2" else pickle.DEFAULT_PROTOCOL)


KINDS = ("torch-open", "torch-system", "pickle2", "pickle")


def _unpickle_torch_archive(path):
    """What an unsafe ``torch.load`` does with the file: unpickle the archive's ``data.pkl`` with
    any class allowed (tensor storages, loaded by persistent id, are left out)."""
    import io
    import zipfile

    class _Unpickler(pickle.Unpickler):
        def persistent_load(self, pid):
            return None

    with zipfile.ZipFile(path) as z:
        data = z.read(next(n for n in z.namelist() if n.endswith("data.pkl")))
    _Unpickler(io.BytesIO(data)).load()


@pytest.mark.parametrize("kind", KINDS)
def test_the_payload_is_live_when_loaded_unsafely(tmp_path, kind):
    """The oracle: the same file does create its marker through an unsafe load."""
    marker = tmp_path / "pwned"
    _write_payload(tmp_path / "model.pt", marker, kind)
    assert not marker.exists()
    if kind.startswith("torch"):
        _unpickle_torch_archive(tmp_path / "model.pt")
    else:
        with open(tmp_path / "model.pt", "rb") as f:
            pickle.load(f)
    assert marker.exists()


@pytest.mark.parametrize("kind", KINDS)
def test_model_load_refuses_a_payload(tmp_path, kind):
    marker = tmp_path / "pwned"
    _write_payload(tmp_path / "model.pt", marker, kind)
    with pytest.raises(UserError, match="refused: it holds Python objects other than tensors") as e:
        TotalCaptureModel.load(tmp_path)
    assert str(tmp_path / "model.pt") in str(e.value)
    assert not marker.exists()


def test_cnn_checkpoint_and_training_resume_refuse_a_payload(tmp_path):
    marker = tmp_path / "pwned"
    _write_payload(tmp_path / "cnn.pt", marker, "torch-open")
    with pytest.raises(UserError, match="refused"):
        V.load_model(tmp_path / "cnn.pt")
    out = tmp_path / "run"
    out.mkdir()
    _write_payload(out / CHECKPOINT, marker, "torch-system")
    with pytest.raises(UserError, match=f"{CHECKPOINT}: refused"):
        train([tmp_path], out, TrainingConfig(device="cpu"), progress=False, log=lambda *_: None)
    assert not marker.exists()


@pytest.mark.parametrize("kind", ("torch-open", "torch-system", "pickle"))
def test_cli_evaluate_refuses_a_payload_model(tmp_path, capsys, kind):
    marker = tmp_path / "pwned"
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    _write_payload(model_dir / "model.pt", marker, kind)
    (tmp_path / "data").mkdir()
    rc = main(["evaluate", "--data", str(tmp_path / "data"), "--model", str(model_dir), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "refused: it holds Python objects other than tensors" in err and str(model_dir / "model.pt") in err
    assert not marker.exists()


@pytest.mark.parametrize("content", (b"", b"not a torch file\n", None))
def test_truncated_empty_or_foreign_files_are_user_errors(tmp_path, content):
    p = tmp_path / "model.pt"
    if content is None:        # a real model file cut short
        torch.save({"format": "totalcap-model-1", "w": torch.zeros(1000)}, p)
        p.write_bytes(p.read_bytes()[:200])
    else:
        p.write_bytes(content)
    with pytest.raises(UserError, match="not a totalcap model"):
        TotalCaptureModel.load(p)
    torch.save([1, 2, 3], p)                                      # loads, but is no dict
    with pytest.raises(UserError, match="not a totalcap model"):
        TotalCaptureModel.load(p)
    torch.save({"format": "totalcap-model-1", "cnn": {"config": {"n": 8}, "state": {"bogus": torch.ones(1)}}}, p)
    with pytest.raises(UserError, match="not a usable totalcap model"):
        TotalCaptureModel.load(p)


def test_bundled_model_loads_with_weights_only():
    m = TotalCaptureModel.load("bundled")
    assert m.cnn is not None and m.fusion is not None


def test_saved_files_hold_plain_data_only(tmp_path):
    """What the estimator writes loads with weights_only=True, whatever meta it was given."""
    cfg = TrainingConfig(seed=3)
    meta = {"training": cfg, "arr": np.arange(3.0), "n": np.int64(4), "where": tmp_path, "tags": {"b", "a"}}
    net = V.VolumetricPoseNet(8, width=2, hidden=4)
    V.save_model(tmp_path / "cnn.pt", net, **meta)
    back = V.load_model(tmp_path / "cnn.pt").meta
    assert back["training"]["seed"] == 3 and back["training"]["estimator"]["grid_n"] == 30
    assert torch.equal(back["arr"], torch.arange(3.0, dtype=torch.float64))
    assert back["n"] == 4 and back["where"] == str(tmp_path) and back["tags"] == ["a", "b"]
    model = TotalCaptureModel(net, None, None, None, meta=meta)
    model.save(tmp_path / "m")
    ck = load_tensor_file(tmp_path / "m" / "model.pt")
    assert ck["meta"]["training"]["seed"] == 3
    with pytest.raises(TypeError, match="tensors and plain containers"):
        to_plain({"f": object()})


def test_training_checkpoint_loads_with_weights_only_and_resumes(tmp_path):
    """A checkpoint after one epoch (weights, Adam and scheduler states, generator state, history)
    loads with weights_only=True; a new Trainer resumes from it and ends where one run of two epochs does."""
    X = torch.linspace(-1, 1, 16).view(-1, 1)
    Y = 3 * X + 1

    calls = {"n": 0, "stop_at": None}

    def loss_fn(m, idx, gen):
        calls["n"] += 1
        if calls["n"] == calls["stop_at"]:
            raise KeyboardInterrupt          # interrupted in the second epoch (4 batches per epoch)
        noise = 0.01 * torch.randn(len(idx), 1, generator=gen)
        return torch.nn.functional.mse_loss(m(X[idx] + noise), Y[idx])

    def run(out):
        torch.manual_seed(0)
        tr = Trainer(out, TrainingConfig(device="cpu"), [], progress=False, log=lambda *_: None)
        return tr, tr.fit("fusion", torch.nn.Linear(1, 1), loss_fn, 16, 2, 4, 0.05)

    _, once = run(tmp_path / "a")
    calls.update(n=0, stop_at=6)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "b")
    calls.update(stop_at=None)
    ck = torch.load(tmp_path / "b" / CHECKPOINT, weights_only=True)
    st = ck["states"]["fusion"]
    assert ck["epoch"] == 1 and {"model", "opt", "sched", "gen"} <= set(st) and len(ck["history"]["fusion"]) == 1
    tr, resumed = run(tmp_path / "b")
    assert tr.ck["epoch"] == 2 and len(tr.ck["history"]["fusion"]) == 2
    for a, b in zip(once.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
