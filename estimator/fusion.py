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


class FusionLayer(nn.Module):
    """Learned fusion (Fused-DL). ``forward(vis, imu, vis_ok=None, imu_ok=None) -> (B, J, 3)``."""

    def __init__(self, cfg: FusionConfig = FusionConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.joints * 3
        self.net = nn.Sequential(nn.Linear(3 * d, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, cfg.hidden),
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
                imu_ok: torch.Tensor | None = None) -> torch.Tensor:
        B, J, _ = vis.shape
        vis_ok = torch.ones(B, dtype=torch.bool) if vis_ok is None else vis_ok.to(torch.bool)
        imu_ok = torch.ones(B, dtype=torch.bool) if imu_ok is None else imu_ok.to(torch.bool)
        # a missing modality's numbers may be NaN: replace before they reach the net
        vis_c = torch.where(vis_ok[:, None, None], vis, imu)
        imu_c = torch.where(imu_ok[:, None, None], imu, vis_c)
        root = 0.5 * (vis_c[:, :1] + imu_c[:, :1])
        feats = torch.cat([(vis_c - root).reshape(B, -1), (imu_c - root).reshape(B, -1),
                           (vis_c - imu_c).reshape(B, -1)], 1)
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


@torch.no_grad()
def apply_fusion(model: FusionLayer, vis: np.ndarray, imu: np.ndarray, vis_ok=None, imu_ok=None,
                 batch: int = 8192) -> np.ndarray:
    """Fused-DL over a sequence ``(T, J, 3)`` (frames are independent)."""
    model.eval()
    T = len(vis)
    vo = torch.ones(T, dtype=torch.bool) if vis_ok is None else torch.as_tensor(np.asarray(vis_ok, bool))
    io = torch.ones(T, dtype=torch.bool) if imu_ok is None else torch.as_tensor(np.asarray(imu_ok, bool))
    v = torch.as_tensor(np.nan_to_num(vis), dtype=torch.float32)
    i = torch.as_tensor(np.nan_to_num(imu), dtype=torch.float32)
    out = [model(v[s:s + batch], i[s:s + batch], vo[s:s + batch], io[s:s + batch]) for s in range(0, T, batch)]
    res = torch.cat(out).numpy().astype(np.float64)
    res[~(vo | io).numpy()] = np.nan
    return res
