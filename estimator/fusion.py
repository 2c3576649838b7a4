"""Fusion of the visual and inertial estimates.

* **Fused-Mean**: the plain per-joint mean of the two TSP outputs (the paper's
  baseline).
* **Fused-DL**: a learned layer over both TSP outputs (the paper's fully connected
  fusion). Ours predicts, per joint, the weight of the visual estimate
  ``α ∈ (0, 1)`` and a small residual correction from both estimates (root-relative)
  and their disagreement: ``fused = α·vis + (1-α)·imu + δ``.
  With ``align`` (the default of new models) the inertial skeleton is first moved
  as a whole onto the visual joints: the IMUs fix the pose's shape and
  orientation but not its position (the inertial branch is placed at the visual
  root, one joint), so the translation is re-estimated from *all* visual joints,
  ``t = Σ_j w_j (vis_j − imu_j)``, with weights ``w`` (a softmax over joints)
  predicted per frame by the same net: the visual branch's per-joint errors
  average out instead of the root joint's error moving the whole skeleton.

With ``context`` (seconds, > 0) the net also sees how reliable each branch has been lately:
per joint, an exponential moving average (time constant ``context``) of each branch's squared
jitter (the second difference of its root-relative joints between frames) and of the squared
root-relative disagreement between the branches, as ``log(1e-6 + ·)`` (:class:`Reliability`,
causal). A noisier IMU stream or a noisier matte stream then shifts ``α``: the per-frame inputs
alone cannot tell a noisy sequence from an unusual pose.

Missing or bad modalities degrade gracefully: a frame whose visual estimate is
flagged bad (empty mattes) gets ``α = 0`` and no residual, i.e. the IMU estimate;
a frame whose IMU estimate is flagged (packet loss on every sensor) gets ``α = 1``.
Shapes: joints ``(B, J, 3)`` metres; flags ``(B,)`` bool, True = usable.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class FusionConfig:
    joints: int = 21
    hidden: int = 256
    align: bool = False      # a model file without the field: False
    context: float = 0.0     # seconds of the reliability averages (0: none; a model file without the field)
    fps: float = 60.0        # the frame rate ``context`` is counted at


class Reliability:
    """The fusion's reliability context, frame by frame (causal): ``step(vis, imu, vis_ok, imu_ok)``
    with one frame's ``(J, 3)`` estimates returns the ``(3 J,)`` features ``log(1e-6 + EMA)`` of the
    squared visual jitter, the squared inertial jitter (second differences of the root-relative
    joints, summed over x y z) and the squared root-relative disagreement, per joint. An average
    is updated only on frames where its inputs are usable (the jitter needs three usable frames in
    a row); before its first update it reads 0."""

    def __init__(self, joints: int, context_s: float, fps: float):
        self.k = 1.0 - float(np.exp(-1.0 / (max(context_s, 1e-9) * fps)))
        self.J = joints
        self.reset()

    def reset(self) -> None:
        self.ema = np.zeros((3, self.J))
        self.seen = np.zeros(3, bool)
        self.hist = {"vis": [], "imu": []}

    def _jitter(self, key: str, x, ok: bool):
        h = self.hist[key]
        if not ok:
            h.clear()
            return None
        h.append(np.asarray(x, float) - np.asarray(x, float)[:1])
        del h[:-3]
        return None if len(h) < 3 else ((h[2] - 2 * h[1] + h[0]) ** 2).sum(-1)

    def _update(self, i: int, v) -> None:
        if v is None or not np.isfinite(v).all():
            return
        self.ema[i] = v if not self.seen[i] else self.ema[i] + self.k * (v - self.ema[i])
        self.seen[i] = True

    def step(self, vis, imu, vis_ok: bool, imu_ok: bool) -> np.ndarray:
        self._update(0, self._jitter("vis", vis, bool(vis_ok)))
        self._update(1, self._jitter("imu", imu, bool(imu_ok)))
        if vis_ok and imu_ok:
            v, i = np.asarray(vis, float), np.asarray(imu, float)
            self._update(2, (((v - v[:1]) - (i - i[:1])) ** 2).sum(-1))
        return np.where(self.seen[:, None], np.log(1e-6 + self.ema), 0.0).reshape(-1)


def reliability_features(vis: np.ndarray, imu: np.ndarray, vis_ok=None, imu_ok=None, *, context_s: float,
                         fps: float) -> np.ndarray:
    """:class:`Reliability` over a sequence: ``(T, 3 J)`` float32 from ``vis``, ``imu`` ``(T, J, 3)``."""
    T, J = vis.shape[:2]
    vo = np.ones(T, bool) if vis_ok is None else np.asarray(vis_ok, bool)
    io = np.ones(T, bool) if imu_ok is None else np.asarray(imu_ok, bool)
    r = Reliability(J, context_s, fps)
    return np.stack([r.step(vis[t], imu[t], vo[t], io[t]) for t in range(T)]).astype(np.float32) if T else \
        np.zeros((0, 3 * J), np.float32)


class FusionLayer(nn.Module):
    """Learned fusion (Fused-DL). ``forward(vis, imu, vis_ok=None, imu_ok=None, ctx=None) -> (B, J, 3)``;
    ``ctx (B, 3 J)``: the reliability features (:func:`reliability_features`) when ``cfg.context > 0``."""

    def __init__(self, cfg: FusionConfig = FusionConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.joints * 3
        extra = 3 * cfg.joints if cfg.context > 0 else 0
        self.net = nn.Sequential(nn.Linear(3 * d + extra, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, cfg.hidden),
                                 nn.ReLU())
        self.alpha = nn.Linear(cfg.hidden, cfg.joints)
        self.delta = nn.Linear(cfg.hidden, d)
        if cfg.align:
            self.weights = nn.Linear(cfg.hidden, cfg.joints)
            nn.init.zeros_(self.weights.weight)
            nn.init.zeros_(self.weights.bias)   # starts as the plain mean over joints
        nn.init.zeros_(self.alpha.weight)
        nn.init.zeros_(self.alpha.bias)      # starts as Fused-Mean
        nn.init.zeros_(self.delta.weight)
        nn.init.zeros_(self.delta.bias)

    def forward(self, vis: torch.Tensor, imu: torch.Tensor, vis_ok: torch.Tensor | None = None,
                imu_ok: torch.Tensor | None = None, ctx: torch.Tensor | None = None) -> torch.Tensor:
        B, J, _ = vis.shape
        vis_ok = torch.ones(B, dtype=torch.bool) if vis_ok is None else vis_ok.to(torch.bool)
        imu_ok = torch.ones(B, dtype=torch.bool) if imu_ok is None else imu_ok.to(torch.bool)
        # a missing modality's numbers may be NaN: replace before they reach the net
        vis_c = torch.where(vis_ok[:, None, None], vis, imu)
        imu_c = torch.where(imu_ok[:, None, None], imu, vis_c)
        root = 0.5 * (vis_c[:, :1] + imu_c[:, :1])
        parts = [(vis_c - root).reshape(B, -1), (imu_c - root).reshape(B, -1), (vis_c - imu_c).reshape(B, -1)]
        if self.cfg.context > 0:
            if ctx is None:
                raise ValueError("this fusion layer needs its reliability context (ctx)")
            parts.append(ctx.to(vis.dtype))
        feats = torch.cat(parts, 1)
        h = self.net(feats)
        a = torch.sigmoid(self.alpha(h))                                 # (B, J)
        both = (vis_ok & imu_ok).to(vis.dtype)
        if self.cfg.align:
            w = torch.softmax(self.weights(h), -1)[..., None]            # (B, J, 1)
            shift = (w * (vis_c - imu_c)).sum(1, keepdim=True)           # (B, 1, 3), 0 if one is missing
            imu_c = imu_c + shift * both[:, None, None]
        a = torch.where(vis_ok[:, None], a, torch.zeros_like(a))
        a = torch.where(imu_ok[:, None], a, torch.ones_like(a))
        delta = self.delta(h).reshape(B, J, 3) * both[:, None, None]
        return a[..., None] * vis_c + (1 - a[..., None]) * imu_c + delta

    def config_dict(self) -> dict:
        return asdict(self.cfg)


def fuse_mean(vis: np.ndarray, imu: np.ndarray, vis_ok: np.ndarray | None = None,
              imu_ok: np.ndarray | None = None) -> np.ndarray:
    """Fused-Mean ``(T, J, 3)``: the mean where both are usable, else the usable one (NaN if neither)."""
    vis = np.asarray(vis, float)
    imu = np.asarray(imu, float)
    T = vis.shape[0]
    vis_ok = np.ones(T, bool) if vis_ok is None else np.asarray(vis_ok, bool)
    imu_ok = np.ones(T, bool) if imu_ok is None else np.asarray(imu_ok, bool)
    out = 0.5 * (vis + imu)
    out[vis_ok & ~imu_ok] = vis[vis_ok & ~imu_ok]
    out[~vis_ok & imu_ok] = imu[~vis_ok & imu_ok]
    out[~vis_ok & ~imu_ok] = np.nan
    return out


def fusion_context(model: FusionLayer, vis: np.ndarray, imu: np.ndarray, vis_ok=None, imu_ok=None) -> np.ndarray | None:
    """The reliability features ``(T, 3 J)`` the layer ``model`` needs for a sequence (None without context)."""
    if model.cfg.context <= 0:
        return None
    return reliability_features(np.asarray(vis, float), np.asarray(imu, float), vis_ok, imu_ok,
                                context_s=model.cfg.context, fps=model.cfg.fps)


@torch.no_grad()
def apply_fusion(model: FusionLayer, vis: np.ndarray, imu: np.ndarray, vis_ok=None, imu_ok=None,
                 batch: int = 8192, ctx: np.ndarray | None = None) -> np.ndarray:
    """Fused-DL over a sequence ``(T, J, 3)``: each frame from its own estimates and, with context,
    the reliability features of that frame and the ones before (``ctx``: given, e.g. one streamed
    frame's; else computed over the sequence)."""
    model.eval()
    T = len(vis)
    vo = torch.ones(T, dtype=torch.bool) if vis_ok is None else torch.as_tensor(np.asarray(vis_ok, bool))
    io = torch.ones(T, dtype=torch.bool) if imu_ok is None else torch.as_tensor(np.asarray(imu_ok, bool))
    if ctx is None:
        ctx = fusion_context(model, vis, imu, vo.numpy(), io.numpy())
    c = None if ctx is None else torch.as_tensor(np.asarray(ctx), dtype=torch.float32)
    v = torch.as_tensor(np.nan_to_num(vis), dtype=torch.float32)
    i = torch.as_tensor(np.nan_to_num(imu), dtype=torch.float32)
    out = [model(v[s:s + batch], i[s:s + batch], vo[s:s + batch], io[s:s + batch],
                 None if c is None else c[s:s + batch]) for s in range(0, T, batch)]
    res = torch.cat(out).numpy().astype(np.float64)
    res[~(vo | io).numpy()] = np.nan
    return res
