"""`totalcap train` under torchrun: 2 CPU processes (gloo) on the tiny dataset.

The command runs through a probe (written below into the test's folder) that records,
per rank, every file the run writes through ``totalcap.sim.core.errors.atomic_path`` /
``atomic_write_text`` (the project's only writers) and whether torch.distributed was
up with 2 ranks; then calls ``totalcap.cli.main`` exactly as the ``totalcap`` script does.
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from totalcap.estimator.model import TotalCaptureModel
from totalcap.estimator.train import TrainingConfig

REPO = Path(__file__).resolve().parents[2]

PROBE = r'''
import contextlib, json, os, sys
import totalcap.sim.core.errors as E

rank = os.environ.get("RANK", "?")
log = open(os.path.join(os.environ["PROBE_DIR"], f"writes_rank{rank}.txt"), "a")
_path, _text = E.atomic_path, E.atomic_write_text

@contextlib.contextmanager
def atomic_path(path, *a, **k):
    log.write(f"{path}\n"); log.flush()
    with _path(path, *a, **k) as tmp:
        yield tmp

def atomic_write_text(path, *a, **k):
    log.write(f"{path}\n"); log.flush()
    return _text(path, *a, **k)

E.atomic_path, E.atomic_write_text = atomic_path, atomic_write_text   # before estimator imports them
from totalcap.cli import main
rc = main(sys.argv[1:])
import torch.distributed as dist
info = {"rc": rc, "initialized": dist.is_initialized(),
        "world": dist.get_world_size() if dist.is_initialized() else 1}
with open(os.path.join(os.environ["PROBE_DIR"], f"info_rank{rank}.json"), "w") as f:
    json.dump(info, f)
if dist.is_initialized():
    dist.destroy_process_group()
sys.exit(rc)
'''


FIT_PROBE = r'''
import json, os, sys
import torch
from totalcap.estimator.train import Trainer, TrainingConfig

tr = Trainer(os.environ["OUT"], TrainingConfig(device="cpu", seed=3), [], progress=False, log=lambda *a: None)
X = torch.linspace(-1, 1, 9)[:, None]
seen = []

def loss_fn(m, idx, gen):
    seen.append(idx.tolist())
    noise = 0.1 * torch.rand(len(idx), 1, generator=gen)       # consumes as much as this rank's share
    return ((m(X[idx] + noise) - 1.0) ** 2).mean()

torch.manual_seed(0)
m = tr.fit("fusion", torch.nn.Linear(1, 1), loss_fn, n_items=9, epochs=3, batch=4, lr=0.1)
with open(os.path.join(os.environ["OUT"], f"fit_rank{tr.dist.rank}.json"), "w") as f:
    json.dump({"seen": seen, "w": m.weight.item(), "b": m.bias.item(), "hist": tr.ck["history"]["fusion"]}, f)
torch.distributed.destroy_process_group()
'''


def test_fit_keeps_ranks_in_step_with_uneven_and_short_batches(tmp_path):
    """9 items in batches of 4 on 2 ranks: shares of 2/2, 2/2 and a last batch of 1 (skipped: one rank
    would get nothing); the per-batch generators keep both ranks on the same permutation every epoch."""
    (tmp_path / "fit.py").write_text(FIT_PROBE)
    env = dict(os.environ, OUT=str(tmp_path), PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        str(tmp_path / "fit.py")], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    r0, r1 = (json.loads((tmp_path / f"fit_rank{k}.json").read_text()) for k in (0, 1))
    assert len(r0["seen"]) == len(r1["seen"]) == 3 * 2                  # 2 full batches per epoch, the short one skipped
    for a, b in zip(r0["seen"], r1["seen"]):
        assert len(a) == len(b) == 2 and not set(a) & set(b)            # disjoint halves of the same batch
    for e in range(3):
        items = sum(r0["seen"][2 * e:2 * e + 2] + r1["seen"][2 * e:2 * e + 2], [])
        assert len(set(items)) == 8 and set(items) <= set(range(9))     # one permutation, shared
    assert r0["seen"][:2] != r0["seen"][2:4]                            # epochs draw new permutations
    assert (r0["w"], r0["b"]) == (r1["w"], r1["b"])                     # gradients all-reduced
    assert r0["hist"] == r1["hist"] and all(math.isfinite(x) for x in r0["hist"])
    assert (tmp_path / "checkpoint.pt").exists()


def _tiny_config(path: Path) -> Path:
    cfg = TrainingConfig(seed=0, subjects=("S1",), sequences=("walking1",), cnn_epochs=2, cnn_batch=15,
                         cnn_width=4, cnn_hidden=32, tsp_hidden=16, tsp_layers=1, tsp_epochs=2, tsp_batch=33,
                         fusion_hidden=16, fusion_epochs=2, fusion_batch=79, device="cpu")
    # odd batches: the ranks' shares differ by one item; fusion: 80 items = 79 + a last batch of 1
    path.write_text(json.dumps(cfg.to_dict()))
    return path


def _torchrun(probe_dir: Path, args: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, PROBE_DIR=str(probe_dir), PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(probe_dir / "probe.py"), *args]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)


def _writes(probe_dir: Path, rank: int) -> list[Path]:
    f = probe_dir / f"writes_rank{rank}.txt"
    return [Path(x) for x in f.read_text().split()] if f.exists() else []


@pytest.mark.slow
def test_torchrun_two_cpu_processes_train_and_only_rank0_writes(tiny_dataset, tmp_path):
    probe = tmp_path / "probe"
    probe.mkdir()
    (probe / "probe.py").write_text(PROBE)
    out = tmp_path / "model"
    args = ["train", "--data", str(tiny_dataset), "--out", str(out), "--config",
            str(_tiny_config(tmp_path / "tiny.json")), "--device", "cpu", "--quiet"]
    r = _torchrun(probe, args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for rank in (0, 1):
        info = json.loads((probe / f"info_rank{rank}.json").read_text())
        assert info == {"rc": 0, "initialized": True, "world": 2}, (rank, info)
    w0, w1 = _writes(probe, 0), _writes(probe, 1)
    names0 = {p.name for p in w0 if p.parent == out}
    assert {"model.pt", "config.json", "loss_curve.png", "checkpoint.pt"} <= names0
    assert not [p for p in w1 if p.parent == out], w1           # rank 1 wrote nothing of the model
    assert not [p for p in w1 if ".pvh_cache" in str(p)], w1     # nor the PVH cache (rank 0 fills it)
    assert r.stdout.count("model written to") == 1               # rank 0 alone logs
    model = TotalCaptureModel.load(out)
    assert all(x is not None for x in (model.cnn, model.tsp_vis, model.tsp_imu, model.fusion))
    hist = model.meta["history"]
    assert [len(hist[k]) for k in ("cnn", "tsp_vis", "tsp_imu", "fusion")] == [2, 2, 2, 2]
    assert all(torch.isfinite(torch.tensor(v)).all() for v in hist.values())
    # rerunning the same command under torchrun resumes from the finished checkpoint: no epoch trained
    r2 = _torchrun(probe, args)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert "resuming from" in r2.stdout and ": epoch " not in r2.stdout, r2.stdout[-2000:]
    again = TotalCaptureModel.load(out)
    for a, b in zip(model.cnn.state_dict().values(), again.cnn.state_dict().values()):
        assert torch.equal(a, b)
