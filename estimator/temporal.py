"""Temporal sequence prediction (TSP): one causal LSTM per modality.

As in Total Capture (Trumble et al. 2017, Sec. 3.3): the LSTM sees the previous
``window`` (default 5) frames of one modality's joint estimates, the current one
included, and predicts a refined estimate of the current frame. Being causal, it
runs live, one frame at a time (:class:`StreamingTSP`).

Representation: joints are given in metres, ``(T, J, 3)``. The network works on
positions relative to the current frame's root estimate (so it learns pose
dynamics, not where the subject is in the room), predicts a residual correction
of the current frame, and adds the root back: translation invariant by design.
With ``heading`` the window is also turned about Z into the current frame's heading
frame (its hip line across, facing +X) and the correction turned back: invariant to
which way the subject faces as well, so a motion facing a way the training data
rarely did is refined like any other.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from totalcap.sim.core.topology import TC_JOINTS


@dataclass
class TSPConfig:
    """Architecture of one modality's LSTM (saved with every checkpoint)."""

    joints: int = 21
    window: int = 5          # frames seen, current one included (the paper: 5)
    hidden: int = 256
    layers: int = 2
    dropout: float = 0.0
    heading: bool = False    # turn each window into its current frame's heading frame (a model file without it: off)


class TSP(nn.Module):
    """Causal LSTM refining frame t from frames t-window+1 .. t of one modality.

    ``forward(x)``: ``x (B, W, J, 3)`` metres, oldest first, the last frame is the one
    refined; returns ``(B, J, 3)`` metres in the same frame as ``x``.
    """

    def __init__(self, cfg: TSPConfig = TSPConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.joints * 3
        self.lstm = nn.LSTM(d, cfg.hidden, num_layers=cfg.layers, batch_first=True,
                            dropout=cfg.dropout if cfg.layers > 1 else 0.0)
        self.head = nn.Linear(cfg.hidden, d)
        nn.init.zeros_(self.head.weight)   # starts as the identity (residual 0)
        nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, W, J, _ = x.shape
        root = x[:, -1:, :1, :]                      # current frame's root estimate (B,1,1,3)
        rel = x - root
        if self.cfg.heading:
            c, s = _heading(x[:, -1])
            rel = _turn(rel, c[:, None, None], -s[:, None, None])   # into the heading frame
        h, _ = self.lstm(rel.reshape(B, W, J * 3))
        delta = self.head(h[:, -1]).reshape(B, J, 3)
        if self.cfg.heading:
            delta = _turn(delta, c[:, None], s[:, None])              # back into the world
        return x[:, -1] + delta

    def config_dict(self) -> dict:
        return asdict(self.cfg)


_LHIP, _RHIP = TC_JOINTS.index("LeftUpLeg"), TC_JOINTS.index("RightUpLeg")


def _heading(frame: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(cos, sin)`` of each frame's heading ``(B,)`` from ``frame (B, J, 3)``: the direction
    ``left × up`` of its hip line (LeftUpLeg − RightUpLeg); 0 rad for a degenerate line."""
    left = frame[:, _LHIP] - frame[:, _RHIP]
    fx, fy = left[:, 1], -left[:, 0]
    n = torch.sqrt(fx * fx + fy * fy)
    ok = n > 1e-9
    safe = torch.where(ok, n, torch.ones_like(n))
    return torch.where(ok, fx / safe, torch.ones_like(n)), torch.where(ok, fy / safe, torch.zeros_like(n))


def _turn(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """``v (..., 3)`` turned about Z by the angle of ``(c, s)`` (broadcast over ``v``'s leading axes)."""
    x, y = v[..., 0], v[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y, v[..., 2]], -1)


def windows(seq: np.ndarray | torch.Tensor, window: int) -> torch.Tensor:
    """Causal windows of a sequence ``(T, J, 3)`` -> ``(T, window, J, 3)``.

    Frame t's window is frames ``t-window+1 .. t``; before the start the first
    frame is repeated (what a live system has on its first frames).
    """
    x = torch.as_tensor(seq, dtype=torch.float32)
    pad = x[:1].expand(window - 1, *x.shape[1:])
    xp = torch.cat([pad, x], 0)
    idx = torch.arange(x.shape[0])[:, None] + torch.arange(window)[None, :]
    return xp[idx]


@torch.no_grad()
def apply_tsp(model: TSP, seq: np.ndarray, batch: int = 4096) -> np.ndarray:
    """Refine a whole sequence ``(T, J, 3)`` causally (identical to streaming it)."""
    model.eval()
    w = windows(seq, model.cfg.window)
    out = [model(w[i:i + batch]) for i in range(0, len(w), batch)]
    return torch.cat(out).numpy().astype(np.float64) if out else np.zeros_like(seq)


class StreamingTSP:
    """Live use: push one frame ``(J, 3)`` at a time, get the refined frame back."""

    def __init__(self, model: TSP):
        self.model = model.eval()
        self.buf: list[torch.Tensor] = []

    @torch.no_grad()
    def push(self, frame: np.ndarray) -> np.ndarray:
        f = torch.as_tensor(frame, dtype=torch.float32)
        if not self.buf:
            self.buf = [f] * self.model.cfg.window
        else:
            self.buf = self.buf[1:] + [f]
        return self.model(torch.stack(self.buf)[None])[0].numpy().astype(np.float64)
