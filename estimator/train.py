"""Training the estimator: the 3D CNN, both TSP LSTMs and the fusion layer.

**Stage-wise**, in the paper's order: (1) the CNN on PVH volumes of the training
split; (2) the two LSTMs, each on its own branch's per-frame estimates of the
training sequences (the CNN's predictions; the IMU forward kinematics placed at the
CNN's root); (3) the fusion layer on the two LSTMs' outputs; (4) the learned root velocity
(:mod:`totalcap.estimator.imu_root`, the IMU-only root) on the ground-truth joints. Why not jointly: each
stage's inputs are the previous stage's outputs, so training in stages lets every
stage see its real input distribution, keeps each step cheap on a CPU (the CNN is
run once over the training set, not inside the LSTM loop), makes the per-stage
checkpoints natural resume points, and lets a user retrain only the fusion.

Reproducible: every random draw comes from one seeded ``torch.Generator`` per
stage (same seed + data + device -> same weights). Resumable: after every epoch
``MODEL_DIR/checkpoint.pt`` holds the stage, epoch, weights, optimiser state, the
generator state and the loss history; rerunning the same command continues from
there; the branches' estimates of the training sequences (the LSTMs' inputs) are kept per
sequence under ``MODEL_DIR/estimates/`` (:func:`cached_branch_estimates`). The typed config is
saved in every checkpoint and in the final ``model.pt``.

Data parallel: started under ``torchrun --nproc_per_node N`` (``WORLD_SIZE > 1``) the
same command trains with ``torch.distributed`` (gloo on CPU, nccl on GPU): every
rank draws the same permutation and takes its share of each batch; gradients are
all-reduced; rank 0 alone writes files.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from totalcap.sim.core.errors import UserError, atomic_path, atomic_write_text
from totalcap.sim.core.topology import SEEN_SUBJECTS, TC_JOINTS, TRAIN_SEQUENCES

from totalcap.estimator.fusion import FusionConfig, FusionLayer, reliability_features
from totalcap.estimator.model import EstimatorConfig, TotalCaptureModel, _hold_fill, visual_joints
from totalcap.estimator.temporal import TSP, TSPConfig, apply_tsp, windows
from totalcap.estimator.volumetric import VolumetricPoseNet, augment, floor_local

CHECKPOINT = "checkpoint.pt"
STAGES = ("cnn", "tsp_vis", "tsp_imu", "fusion", "root_vel", "done")


@dataclass
class TrainingConfig:
    """Everything `totalcap train` does, typed (JSON-serialisable; ``--config FILE`` overrides fields).

    Data: the training split is ``subjects`` × ``sequences`` (the official TotalCapture
    split by default; the name ``"non-test"`` stands for every sequence but walking2,
    freestyle3 and acting3, ``"all"`` for every sequence) of every ``--data`` root; ``stride`` keeps every k-th frame for the CNN;
    ``train_fraction`` keeps that share of the training sequences (the train-volume ablation).
    """

    seed: int = 0
    subjects: tuple = SEEN_SUBJECTS
    sequences: tuple = TRAIN_SEQUENCES
    stride: int = 1
    train_fraction: float = 1.0
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    cnn_epochs: int = 20
    cnn_batch: int = 32
    cnn_lr: float = 1e-3
    cnn_width: int = 16
    cnn_hidden: int = 512
    cnn_head: str = "heatmap"
    cnn_rotate: bool = True
    cnn_scale_z: float = 0.1
    cnn_scale_xy: float = 0.1
    tsp_window: int = 5
    tsp_hidden: int = 256
    tsp_layers: int = 2
    tsp_epochs: int = 30
    tsp_heading: bool = True      # the LSTMs work in each window's heading frame (estimator.temporal)
    tsp_batch: int = 256
    tsp_lr: float = 1e-3
    fusion_hidden: int = 256
    fusion_align: bool = True
    fusion_context: float = 1.0   # seconds of the fusion's reliability averages (estimator.fusion); 0: none
    fusion_epochs: int = 30
    fusion_batch: int = 256
    fusion_lr: float = 1e-3
    root_vel_epochs: int = 20     # the learned root velocity (estimator.imu_root); 0: none
    root_vel_window: int = 10
    root_vel_hidden: int = 128
    device: str = "auto"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["subjects"] = list(self.subjects)
        d["sequences"] = list(self.sequences)
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> "TrainingConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise UserError(f"{source}: unknown training settings {unknown}; known: {sorted(known)}")
        d = dict(d)
        if "estimator" in d and isinstance(d["estimator"], dict):
            ek = {f.name for f in fields(EstimatorConfig)}
            bad = sorted(set(d["estimator"]) - ek)
            if bad:
                raise UserError(f"{source}: unknown estimator settings {bad}; known: {sorted(ek)}")
            d["estimator"] = EstimatorConfig(**d["estimator"])
        for k in ("subjects", "sequences"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


def load_config(path: str | os.PathLike | None) -> TrainingConfig:
    if path is None:
        return TrainingConfig()
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except OSError as e:
        raise UserError(f"{p}: cannot read ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise UserError(f"{p}:{e.lineno}: not valid JSON ({e.msg})") from None
    if not isinstance(d, dict):
        raise UserError(f"{p}: expected a JSON object of settings")
    return TrainingConfig.from_dict(d, str(p))


# ---------------------------------------------------------------------------
# Distributed helpers
# ---------------------------------------------------------------------------
class _Dist:
    def __init__(self, device: torch.device):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.on = self.world > 1
        # nccl reduces CUDA tensors only: the scalars of mean() live on the training device there
        self.device = device if device.type == "cuda" else torch.device("cpu")
        if self.on and not torch.distributed.is_initialized():
            if device.type == "cuda":
                torch.cuda.set_device(device)
            torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self):
        if self.on:
            torch.distributed.barrier()

    def wrap(self, module):
        if not self.on:
            return module
        from torch.nn.parallel import DistributedDataParallel as DDP

        return DDP(module)

    def share(self, idx: torch.Tensor) -> torch.Tensor:
        """This rank's part of a batch of indices (every rank drew the same ``idx``)."""
        return idx[self.rank::self.world] if self.on else idx

    def mean(self, x: float) -> float:
        if not self.on:
            return x
        t = torch.tensor([x], dtype=torch.float64, device=self.device)
        torch.distributed.all_reduce(t)
        return float(t.item()) / self.world


def _device(name: str) -> torch.device:
    """``'auto'``: CUDA when available, else CPU; a bare ``'cuda'`` under torchrun is this
    process's GPU (``LOCAL_RANK``), not every rank on GPU 0."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    dev = torch.device(name)
    if dev.type == "cuda" and dev.index is None:
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return dev


# ---------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------
def training_sequences(roots, cfg: TrainingConfig):
    """``[(root, SequenceRef)]`` of the training split in every root (sorted, then the
    first ``train_fraction`` of them by a seeded shuffle)."""
    from totalcap.sim.formats.totalcapture import discover

    from totalcap.sim.core.topology import TEST_SEQUENCES

    subj = {s.lower() for s in cfg.subjects}
    seqs = {s.lower() for s in cfg.sequences}
    non_test = "non-test" in seqs
    every = "all" in seqs

    def wanted(r):
        s = r.seq.lower()
        return r.subject.lower() in subj and (every or s in seqs or (non_test and s not in TEST_SEQUENCES))

    refs = []
    for root in roots:
        found = discover(root)
        if not found:
            raise UserError(f"{root}: no TotalCapture sequence found")
        refs += [(Path(root), r) for r in found if wanted(r)]
    if not refs:
        raise UserError(f"no training sequences ({', '.join(cfg.subjects)} × {', '.join(cfg.sequences)}) in "
                        f"{', '.join(map(str, roots))}")
    if cfg.train_fraction < 1.0:
        rng = np.random.default_rng(cfg.seed)
        k = max(1, int(round(cfg.train_fraction * len(refs))))
        refs = [refs[i] for i in sorted(rng.permutation(len(refs))[:k])]
    return refs


def _load(root, ref):
    from totalcap.sim.preprocess.streams import load_clean_sequence

    return load_clean_sequence(root, ref.subject, ref.seq, align="auto")


# ---------------------------------------------------------------------------
# A generic resumable epoch loop
# ---------------------------------------------------------------------------
class Trainer:
    """Stage runner with checkpoints, progress bars and the loss history."""

    def __init__(self, out: Path, cfg: TrainingConfig, roots, progress: bool = True, log=print):
        self.out = Path(out)
        self.cfg = cfg
        self.roots = [Path(r) for r in roots]
        self.progress = progress
        self.log = log
        self.device = _device(cfg.device)
        self.dist = _Dist(self.device)
        self.ck: dict = {"config": cfg.to_dict(), "stage": "cnn", "epoch": 0, "history": {}, "states": {}}
        p = self.out / CHECKPOINT
        if p.exists():
            from totalcap.estimator.tensor_files import load_tensor_file

            ck = load_tensor_file(p, what="a totalcap training checkpoint")   # tensors and plain containers
            if TrainingConfig.from_dict(ck.get("config") or {}, str(p)).to_dict() != cfg.to_dict():
                raise UserError(f"{p} was written with another configuration; use another --out or delete it "
                                "to start afresh")
            self.ck = ck
            if self.dist.main:
                self.log(f"resuming from {p}: stage {ck['stage']}, epoch {ck['epoch']}")

    def save(self):
        from totalcap.estimator.tensor_files import to_plain

        if not self.dist.main:
            return
        with atomic_path(self.out / CHECKPOINT, suffix=".pt") as tmp:
            torch.save(to_plain(self.ck), tmp)      # loadable with weights_only=True

    def fit(self, stage: str, module: torch.nn.Module, loss_fn, n_items: int, epochs: int, batch: int, lr: float):
        """Train ``module`` for ``epochs`` over ``n_items`` (``loss_fn(module, idx, gen) -> loss``), resumably.

        ``gen`` given to ``loss_fn`` is a fresh generator per batch, seeded from the stage's
        generator: under data parallelism every rank draws the same permutation and the same
        batch seeds whatever its share of the batch consumes, so the ranks stay in step. A final
        batch smaller than the number of ranks is skipped (some rank would have no item)."""
        st = self.ck["states"].get(stage)
        gen = torch.Generator().manual_seed(self.cfg.seed * 1000 + STAGES.index(stage))
        opt = torch.optim.Adam(module.parameters(), lr=lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
        start = 0
        if st is not None and self.ck["stage"] == stage:
            module.load_state_dict(st["model"])
            opt.load_state_dict(st["opt"])
            sched.load_state_dict(st["sched"])
            gen.set_state(st["gen"])
            start = self.ck["epoch"]
        net = self.dist.wrap(module)
        hist = self.ck["history"].setdefault(stage, [])
        for epoch in range(start, epochs):
            net.train()
            perm = torch.randperm(n_items, generator=gen)
            batches = range(0, n_items, batch)
            bar = None
            if self.progress and self.dist.main:
                from tqdm import tqdm

                bar = tqdm(batches, desc=f"{stage} epoch {epoch + 1}/{epochs}", unit="batch", leave=False)
            tot, cnt = 0.0, 0
            for b in bar if bar is not None else batches:
                bgen = torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,), generator=gen)))
                full = perm[b:b + batch]
                if len(full) < self.dist.world:
                    continue
                idx = self.dist.share(full)
                loss = loss_fn(net, idx, bgen)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                tot += float(loss.detach()) * len(idx)
                cnt += len(idx)
                if bar is not None:
                    bar.set_postfix(loss=f"{float(loss):.3g}")
            sched.step()
            mean = self.dist.mean(tot / max(cnt, 1))
            hist.append(mean)
            if self.dist.main:
                self.log(f"{stage}: epoch {epoch + 1}/{epochs} loss {mean:.4g}")
            self.ck.update(stage=stage, epoch=epoch + 1)
            self.ck["states"][stage] = {"model": module.state_dict(), "opt": opt.state_dict(),
                                        "sched": sched.state_dict(), "gen": gen.get_state()}
            self.save()
        module.eval()
        return module

    def finish_stage(self, stage: str, nxt: str):
        self.ck.update(stage=nxt, epoch=0)
        self.save()


# ---------------------------------------------------------------------------
# The stages
# ---------------------------------------------------------------------------
def _cnn_stage(tr: Trainer, refs, init: VolumetricPoseNet | None = None) -> VolumetricPoseNet:
    from totalcap.estimator.pvh import PVHCache, PVHConfig
    from totalcap.estimator.volumetric import sequence_volumes

    cfg, ec = tr.cfg, tr.cfg.estimator
    pcfg = PVHConfig(min_views=ec.min_views, drop_worst=ec.drop_worst)
    # rank 0 fills the PVH cache first, the other ranks then read it
    if tr.dist.on and not tr.dist.main:
        tr.dist.barrier()
    V, Y = [], []
    for root, ref in refs:
        seq = _load(root, ref)
        if seq.gt_pos is None or not seq.matte_paths:
            continue
        vols, cens = sequence_volumes(seq, n=ec.grid_n, size=ec.grid_size, cfg=pcfg,
                                      cache=PVHCache(root / ".pvh_cache"), progress=tr.progress and tr.dist.main)
        T = min(len(vols), len(seq.gt_pos))
        idx = np.arange(0, T, cfg.stride)
        gt = np.asarray(seq.gt_pos[:T], float)
        keep = idx[np.isfinite(cens[idx]).all(1) & np.isfinite(gt[idx]).all((1, 2))]
        V.append(vols[keep])
        Y.append((gt[keep] - cens[keep][:, None, :]) / ec.grid_size)
    if tr.dist.on and tr.dist.main:
        tr.dist.barrier()
    if not V:
        raise UserError("no training sequence has both mattes and ground truth: cannot train the CNN")
    vols = torch.from_numpy(np.concatenate(V))
    targets = torch.from_numpy(np.concatenate(Y)).float()
    if tr.dist.main:
        tr.log(f"CNN: {len(vols)} training volumes of {ec.grid_n}³")
    gen0 = torch.Generator().manual_seed(cfg.seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(torch.randint(0, 2**62, (1,), generator=gen0)))
        net = VolumetricPoseNet(**init.config) if init is not None else \
            VolumetricPoseNet(ec.grid_n, len(TC_JOINTS), cfg.cnn_width, cfg.cnn_hidden, cfg.cnn_head)
    if init is not None:                 # fine-tuning: that net's architecture and weights to start from
        net.load_state_dict(init.state_dict())
        if tr.dist.main:
            tr.log("CNN: starting from the given model's weights")
    net = net.to(tr.device)
    dev = tr.device

    def loss_fn(model, idx, gen):
        v = vols[idx].to(dev).float() / 255.0
        y = targets[idx].to(dev)
        v, y = augment(v, y, gen, math.pi if cfg.cnn_rotate else 0.0, cfg.cnn_scale_xy, cfg.cnn_scale_z,
                       floor_local(ec.grid_size))
        return F.mse_loss(model(v), y)

    return tr.fit("cnn", net, loss_fn, len(vols), cfg.cnn_epochs, cfg.cnn_batch, cfg.cnn_lr)


def branch_estimates(model: TotalCaptureModel, refs, progress=False):
    """Per training sequence: (vis (T,21,3), vis_ok, imu (T,21,3) or None, imu_ok, gt)."""
    from totalcap.estimator.inertial import estimate_sequence
    from totalcap.estimator.pvh import PVHCache
    import warnings

    out = []
    for root, ref in refs:
        seq = _load(root, ref)
        if seq.gt_pos is None:
            continue
        vis = visual_joints(model, seq, cache=PVHCache(root / ".pvh_cache"), progress=progress)
        gt = np.asarray(seq.gt_pos, float)
        T = len(gt) if vis is None else min(len(gt), len(vis))
        vis_ok = None if vis is None else np.isfinite(vis[:T]).all(axis=(1, 2))
        imu = imu_ok = None
        if seq.imu is not None:
            root_traj = _hold_fill(vis[:T, 0], vis_ok) if vis is not None and vis_ok.any() else gt[:T, 0]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = estimate_sequence(seq, root=root_traj, calibration=model.config.calibration,
                                        calib_seconds=model.config.calib_seconds,
                                        bone_posture=model.config.bone_posture)
            imu = res.joints[:T]
            if vis is not None and vis_ok.any():        # laid on the visual estimate as at inference
                from totalcap.estimator.imu_root import visual_anchor

                rel = imu - root_traj[:, None, :]
                imu = rel + _hold_fill(visual_anchor(vis[:T], rel, model.config.imu_anchor), vis_ok)[:, None, :]
            imu_ok = ~res.lost[:T].all(axis=1)
        out.append(dict(vis=None if vis is None else vis[:T], vis_ok=vis_ok, imu=imu, imu_ok=imu_ok, gt=gt[:T]))
    return out


ESTIMATES = "estimates"
"""Folder of ``MODEL_DIR`` holding :func:`cached_branch_estimates`' per-sequence files."""

_ESTIMATE_KEYS = ("vis", "vis_ok", "imu", "imu_ok", "gt")


def _estimates_key(model: TotalCaptureModel, refs) -> str:
    """What the branch estimates depend on: the estimator settings, the sequences, each dataset
    root's ``manifest.json`` (a generated dataset's record of every file's hash; a root without
    one is taken by its path alone) and the CNN's weights."""
    import hashlib

    h = hashlib.sha256(json.dumps(asdict(model.config), sort_keys=True).encode())
    h.update(json.dumps([f"{root}/{r.subject}/{r.seq}" for root, r in refs]).encode())
    for root in sorted({str(root) for root, _ in refs}):
        manifest = Path(root) / "manifest.json"
        if manifest.is_file():
            h.update(hashlib.sha256(manifest.read_bytes()).digest())
    if model.cnn is not None:
        for k, v in sorted(model.cnn.state_dict().items()):
            h.update(k.encode())
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def cached_branch_estimates(tr: "Trainer", model: TotalCaptureModel, refs) -> list:
    """:func:`branch_estimates`, one file per sequence under ``MODEL_DIR/estimates/`` (numpy arrays,
    written atomically), so that an interrupted run goes on from the next sequence. The folder is
    emptied when its key (:func:`_estimates_key`) is not this run's."""
    import shutil

    d = tr.out / ESTIMATES
    key = _estimates_key(model, refs)
    kf = d / "key.txt"
    if tr.dist.main and (not kf.exists() or kf.read_text().strip() != key):
        shutil.rmtree(d, ignore_errors=True)
        atomic_write_text(kf, key + "\n")
    tr.dist.barrier()
    out, done = [], 0
    for i, rr in enumerate(refs):
        f = d / f"{i:05d}.npz"
        if f.exists():
            with np.load(f, allow_pickle=False) as z:
                e = {k: (z[k] if k in z.files else None) for k in _ESTIMATE_KEYS} if "gt" in z.files else None
        else:
            got = branch_estimates(model, [rr])
            e = got[0] if got else None
            if tr.dist.main:
                with atomic_path(f, suffix=".npz") as tmp:
                    np.savez(tmp, **({} if e is None else {k: v for k, v in e.items() if v is not None}))
            done += 1
        if e is not None:
            out.append(e)
        if tr.dist.main and done and (done % 25 == 0 or i == len(refs) - 1):
            tr.log(f"branch estimates: {i + 1}/{len(refs)} sequences")
    return out


def _tsp_data(est, key, window):
    X, Y = [], []
    for e in est:
        x, ok = e[key], e[key + "_ok"]
        if x is None or not ok.any():
            continue
        xf = _hold_fill(x, ok)
        w = windows(xf, window)
        X.append(w[ok])
        Y.append(torch.as_tensor(e["gt"][ok], dtype=torch.float32))
    if not X:
        return None, None
    return torch.cat(X), torch.cat(Y)


def _tsp_stage(tr: Trainer, name: str, X, Y) -> TSP:
    cfg = tr.cfg
    torch.manual_seed(cfg.seed + (1 if name == "tsp_vis" else 2))
    net = TSP(TSPConfig(window=cfg.tsp_window, hidden=cfg.tsp_hidden, layers=cfg.tsp_layers,
                        heading=cfg.tsp_heading)).to(tr.device)
    dev = tr.device

    def loss_fn(model, idx, gen):
        return F.mse_loss(model(X[idx].to(dev)), Y[idx].to(dev))

    stage_key = f"tsp_{name[-3:]}"
    return _fit_sub(tr, stage_key, net, loss_fn, len(X), cfg.tsp_epochs, cfg.tsp_batch, cfg.tsp_lr)


def _fit_sub(tr: Trainer, key, net, loss_fn, n, epochs, batch, lr):
    """Sub-stages (tsp_vis, tsp_imu, fusion) share the resume logic of :meth:`Trainer.fit`."""
    done = tr.ck.get("done_sub", {})
    if key in done:
        net.load_state_dict(done[key])
        return net.eval()
    saved_stage = tr.ck["stage"]
    if saved_stage != key:
        tr.ck.update(stage=key, epoch=0)
    tr.fit(key, net, loss_fn, n, epochs, batch, lr)
    tr.ck.setdefault("done_sub", {})[key] = net.state_dict()
    tr.save()
    return net


def _take_cnn(tr: "Trainer", cnn_from) -> None:
    """Put the CNN of the model ``cnn_from`` (and its training history) into the checkpoint as
    the finished CNN stage, so that training goes on with the temporal models."""
    src = TotalCaptureModel.load(cnn_from)
    if src.cnn is None:
        raise UserError(f"--cnn-from {cnn_from}: that model has no CNN")
    tr.ck.update(cnn_final=src.cnn.state_dict(), cnn_config=dict(src.cnn.config), cnn_from=str(cnn_from),
                 stage="tsp_vis", epoch=0)
    if src.meta.get("history", {}).get("cnn"):
        tr.ck["history"]["cnn"] = list(src.meta["history"]["cnn"])
    tr.save()


def _trained_cnn(tr: "Trainer", refs, cnn_init) -> VolumetricPoseNet:
    """The CNN of the checkpoint when its stage is done, else trained now (from the CNN of the
    model ``cnn_init`` when given) and stored in the checkpoint; on the CPU, in eval mode."""
    cfg = tr.cfg
    ec = cfg.estimator
    if "cnn_final" in tr.ck:
        cc = tr.ck.get("cnn_config")
        cnn = VolumetricPoseNet(**cc) if cc else VolumetricPoseNet(ec.grid_n, len(TC_JOINTS), cfg.cnn_width,
                                                                   cfg.cnn_hidden, cfg.cnn_head)
        cnn.load_state_dict(tr.ck["cnn_final"])
        cnn.eval()
        return cnn
    init = None
    if cnn_init is not None:
        init = TotalCaptureModel.load(cnn_init).cnn
        if init is None:
            raise UserError(f"--cnn-init {cnn_init}: that model has no CNN")
        tr.ck["cnn_init"] = str(cnn_init)
    cnn = _cnn_stage(tr, refs, init).cpu()
    tr.ck["cnn_final"] = cnn.state_dict()
    tr.ck["cnn_config"] = dict(cnn.config)
    tr.finish_stage("cnn", "tsp_vis")
    return cnn


def _fusion_stage(tr: "Trainer", model: TotalCaptureModel, est: list) -> FusionLayer:
    """Train the fusion layer on the two TSP outputs of the frames where both branches have a pose."""
    cfg = tr.cfg
    fc = FusionConfig(hidden=cfg.fusion_hidden, align=cfg.fusion_align, context=cfg.fusion_context)
    V, I, G, C = [], [], [], []
    for e in est:
        if e["vis"] is None or e["imu"] is None:
            continue
        ok = e["vis_ok"] & e["imu_ok"]
        v = apply_tsp(model.tsp_vis, _hold_fill(e["vis"], e["vis_ok"]))
        i = apply_tsp(model.tsp_imu, _hold_fill(e["imu"], e["imu_ok"]))
        if fc.context > 0:      # the reliability features over the whole sequence, as at inference
            C.append(reliability_features(v, i, e["vis_ok"], e["imu_ok"], context_s=fc.context, fps=fc.fps)[ok])
        V.append(v[ok])
        I.append(i[ok])
        G.append(e["gt"][ok])
    V, I, G = (torch.as_tensor(np.concatenate(a), dtype=torch.float32) for a in (V, I, G))
    Cx = torch.as_tensor(np.concatenate(C)) if C else None
    torch.manual_seed(cfg.seed + 3)
    fus = FusionLayer(fc).to(tr.device)
    dev = tr.device

    def loss_fn(m, idx, gen):
        ctx = None if Cx is None else Cx[idx].to(dev)
        return F.mse_loss(m(V[idx].to(dev), I[idx].to(dev), None, None, ctx), G[idx].to(dev))

    return _fit_sub(tr, "fusion", fus, loss_fn, len(V), cfg.fusion_epochs, cfg.fusion_batch, cfg.fusion_lr)


def _root_vel_stage(tr: "Trainer", est: list):
    """The learned root velocity (:class:`totalcap.estimator.imu_root.RootVelocityNet`) on the training
    sequences' ground-truth joints; None with ``root_vel_epochs = 0`` or no usable frame."""
    from totalcap.estimator.imu_root import RootVelocityConfig, RootVelocityNet, root_velocity_data, root_velocity_loss

    cfg = tr.cfg
    if cfg.root_vel_epochs <= 0:
        return None
    rc = RootVelocityConfig(window=cfg.root_vel_window, hidden=cfg.root_vel_hidden)
    X, Y = root_velocity_data([e["gt"] for e in est], rc.window, rc.fps, cfg.estimator.floor_z)
    if not len(X):
        return None
    torch.manual_seed(cfg.seed + 4)
    net = RootVelocityNet(rc).to(tr.device)
    dev = tr.device

    def loss_fn(m, idx, gen):
        return root_velocity_loss(m, X[idx].to(dev), Y[idx].to(dev), gen)

    return _fit_sub(tr, "root_vel", net, loss_fn, len(X), cfg.root_vel_epochs, cfg.tsp_batch, cfg.tsp_lr).cpu()


def training_bodies(roots) -> list[str]:
    """The visible bodies of the training datasets' mattes, from their manifests (``config.body``;
    a manifest without the field, or no manifest, is the capsule mannequin)."""
    from totalcap.sim.formats.totalcapture import read_manifest

    return sorted({str(((read_manifest(r) or {}).get("config") or {}).get("body", "capsules")) for r in roots})


def train(roots, out, cfg: TrainingConfig | None = None, progress: bool = True, log=print,
          cnn_from: str | None = None, cnn_init: str | None = None) -> TotalCaptureModel:
    """Run every stage (resuming from ``out/checkpoint.pt``) and write ``out/model.pt``,
    ``out/config.json`` and ``out/loss_curve.png``.

    ``cnn_from`` (a model directory or ``'bundled'``): take that model's CNN and train only the
    two LSTMs and the fusion on its estimates (e.g. after changing ``EstimatorConfig.cnn_views``);
    ``cfg``'s CNN settings are then not used. ``cnn_init``: train the CNN too, starting from that
    model's CNN (its architecture; fine-tuning, e.g. on more subjects or motions)."""
    if cnn_from is not None and cnn_init is not None:
        raise UserError("--cnn-from and --cnn-init exclude each other (keep a CNN, or start from one)")
    cfg = cfg or TrainingConfig()
    out = Path(out)
    tr = Trainer(out, cfg, roots, progress, log)
    refs = training_sequences(tr.roots, cfg)    # bad data fails here, before any output
    out.mkdir(parents=True, exist_ok=True)
    if cnn_from is not None and "cnn_final" not in tr.ck:
        _take_cnn(tr, cnn_from)
    if tr.dist.main:
        log(f"training on {len(refs)} sequences: " + ", ".join(f"{r.subject}/{r.seq}" for _, r in refs))
    ec = cfg.estimator
    model = TotalCaptureModel(_trained_cnn(tr, refs, cnn_init), None, None, None, ec)
    est = cached_branch_estimates(tr, model, refs)
    Xv, Yv = _tsp_data(est, "vis", cfg.tsp_window)
    Xi, Yi = _tsp_data(est, "imu", cfg.tsp_window)
    model.tsp_vis = None if Xv is None else _tsp_stage(tr, "tsp_vis", Xv, Yv).cpu()
    model.tsp_imu = None if Xi is None else _tsp_stage(tr, "tsp_imu", Xi, Yi).cpu()
    if model.tsp_vis is not None and model.tsp_imu is not None:
        model.fusion = _fusion_stage(tr, model, est).cpu()
    model.root_vel = _root_vel_stage(tr, est)
    model.meta = {"training": cfg.to_dict(), "history": tr.ck["history"], "cnn_from": tr.ck.get("cnn_from"),
                  "cnn_init": tr.ck.get("cnn_init"),
                  "data": [str(r) for r in tr.roots],
                  "bodies": training_bodies(tr.roots),
                  "sequences": [f"{r.subject}/{r.seq}" for _, r in refs]}
    tr.ck.update(stage="done")
    if tr.dist.main:
        tr.save()
        model.save(out)
        atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")
        plot_history(tr.ck["history"], out / "loss_curve.png")
        log(f"model written to {out / 'model.pt'}; loss curve {out / 'loss_curve.png'}")
    tr.dist.barrier()
    return model


def plot_history(history: dict, path) -> None:
    """One panel per stage: mean training loss per epoch (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = [k for k, v in history.items() if v]
    if not stages:
        return
    fig, axes = plt.subplots(1, len(stages), figsize=(4 * len(stages), 3.2), squeeze=False)
    for ax, k in zip(axes[0], stages):
        ax.semilogy(np.arange(1, len(history[k]) + 1), history[k], marker=".")
        ax.set_title(k)
        ax.set_xlabel("epoch")
        ax.set_ylabel("MSE (grid units²)" if k == "cnn" else "MSE (m²)")
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
