"""Probabilistic visual hull (PVH): voxel occupancy from the soft mattes of calibrated cameras.

Conventions: world points are **metres, internal Z-up frame** (``totalcap.sim.core.conventions``);
cameras are :class:`totalcap.sim.core.camera.Camera` (``p_cam = R p_world + t``, OpenCV axes, one
radial term); mattes are ``(B, C, H, W)`` with ``u`` the column and ``v`` the row,
value = foreground probability (``uint8`` 0..255 or float 0..1).

The model (Trumble et al. 2017, Grauman et al. 2003)
----------------------------------------------------
Each voxel centre is projected into every camera with :meth:`CameraArray.pixel_index`
(``Camera.project`` in torch, tested against it) and the matte is read at the
nearest pixel (pixel ``(v, u)`` covers ``[u-0.5, u+0.5) x [v-0.5, v+0.5)``). Then

* ``p(occupied) = prod_c p_c`` over the cameras that **see** the voxel (the paper's
  PVH). With ``PVHConfig.drop_worst = k`` the ``k`` smallest factors are left out
  (a soft variant robust to ``k`` bad cameras, e.g. a hole in one matte); the
  default ``k = 0`` is the paper's product.
* With ``PVHConfig.footprint`` (default) the matte is read as its maximum over the
  voxel's image footprint, so coarse grids keep thin limbs (no change where a voxel
  spans under ~2 pixels, e.g. 1 cm voxels at 480 x 270).
* **Cameras that do not see a voxel abstain.** A camera does not see a voxel when
  the voxel is behind it (``z <= 0``) or projects outside its image. Abstaining
  means the factor is 1, *not* 0; to keep the hull from growing without bound
  where few cameras look, a voxel seen by fewer than ``min_views`` cameras gets
  0. Default ``min_views = ceil(0.75 C)`` (8 cameras -> 6, 6 -> 5, 4 -> 3).
* **A camera with an empty matte** (no pixel ``>= 0.5``) in a frame is taken as a
  failed camera: it abstains for that frame, :func:`pvh` warns, and the returned
  :class:`PVHInfo` flags it (``empty (B, C)``), rather than carving the whole volume.

Consequences (tested): with every camera seeing the region, leaving a camera out
never shrinks the hull (a product of fewer factors <= 1 is larger); on a 1 cm grid
the hull of a sphere from the 8-camera rig is within a few per cent of its volume, and
so is that of a box whose faces the rig looks along (a box turned 23 degrees has a
true visual hull ~30 % larger, an octagonal prism: 8 cameras in a ring give only 4
viewing directions).

Grids
-----
:class:`Grid` is an axis-aligned box of cubic-ish voxels: ``center`` (3,) metres,
``size`` edge lengths (scalar or (3,)) metres, ``n`` voxels per edge (int or (3,)).
Volumes are indexed ``vol[..., ix, iy, iz]`` (x, y, z world axes), voxel ``i`` has
centre ``center - size/2 + (i + 0.5) * size / n``.

* The fine grid (the paper: 1 cm voxels) covers a chosen region, computed in
  chunks (:func:`pvh` ``chunk``).
* The CNN's grid is subject-centred: a cube of fixed size (default 2.4 m, a
  person with raised arms) and ``n`` 30 (16 and 48 for the ablation), whose centre
  is the occupancy centroid of a coarse PVH over the capture region horizontally and
  stands on the floor vertically (:func:`place_grids`); the centre is stored with
  every sample.

Everything is batched torch, the same code on CPU and GPU (``device`` of the
mattes). :class:`PVHCache` stores per-sequence volumes on disk.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch

from totalcap.sim.core.camera import Camera
from totalcap.sim.core.errors import ModalityUnavailable, atomic_path


# ---------------------------------------------------------------------------
# Cameras in torch
# ---------------------------------------------------------------------------
class CameraArray:
    """``C`` cameras stacked as tensors; :meth:`pixel_index` is ``Camera.project`` in torch,
    down to the nearest pixel.

    Attributes (all tensors on ``device``): ``R (C,3,3)``, ``t (C,3)``, ``f (C,2)``
    (fx, fy), ``c (C,2)`` (cx, cy), ``k1 (C,)``; ``width``, ``height`` ints
    (all cameras must share the image size, since mattes are one ``(C,H,W)`` array).
    """

    def __init__(self, cams: Sequence[Camera], device=None, dtype=torch.float32):
        if not cams:
            raise ValueError("CameraArray: no cameras")
        sizes = {(c.width, c.height) for c in cams}
        if len(sizes) != 1:
            raise ValueError(f"CameraArray: cameras have different image sizes {sorted(sizes)}; "
                             "scale them to the matte size first (Camera.scaled)")
        self.cams = list(cams)
        self.names = [c.name for c in cams]
        (self.width, self.height), = sizes
        kw = dict(device=device, dtype=dtype)
        self.R = torch.tensor(np.stack([np.asarray(c.R, float) for c in cams]), **kw)
        self.t = torch.tensor(np.stack([np.asarray(c.t, float) for c in cams]), **kw)
        self.f = torch.tensor([[c.fx, c.fy] for c in cams], **kw)
        self.c = torch.tensor([[c.cx, c.cy] for c in cams], **kw)
        self.k1 = torch.tensor([c.k1 for c in cams], **kw)
        self._rotated: dict = {}  # (grid size, n, supersample, chunk) -> R @ offsets (C, 3, m)

    def rotated_offsets(self, key, offsets: torch.Tensor) -> torch.Tensor:
        """``R_c @ offsets`` ``(C, 3, m)`` for grid-local ``offsets (m, 3)``, cached under ``key``:
        a grid that only translates needs no rotation per frame (``R (c + o) + t``)."""
        Ro = self._rotated.get(key)
        if Ro is None:
            Ro = torch.einsum("cij,mj->cim", self.R, offsets)
            if len(self._rotated) < 64:
                self._rotated[key] = Ro
        return Ro

    def __len__(self) -> int:
        return len(self.cams)

    @property
    def device(self):
        return self.R.device

    def pixel_index(self, pc: torch.Tensor, cam: slice | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera-frame points ``(B, C, 3, N)`` (``R p + t``, metres) -> flat nearest-pixel index
        ``v * W + u`` ``(B, C, N)`` long (0 where unseen) and ``seen (B, C, N)`` bool (in front
        of the camera, ``z > 0``, and inside the image).

        The pixel is the one containing :meth:`totalcap.sim.core.camera.Camera.project`'s
        ``(u, v)`` (pixel ``(v, u)`` covers ``[u-0.5, u+0.5) x [v-0.5, v+0.5)``), computed in
        place for speed. With ``cam`` (a slice of the cameras), ``pc`` is ``(B, n, 3, N)`` in
        those cameras' frames."""
        sel = slice(None) if cam is None else cam
        k1, f, c = self.k1[None, sel, None], self.f[None, sel, :, None], self.c[None, sel, :, None]
        x, y, z = pc[:, :, 0], pc[:, :, 1], pc[:, :, 2]
        inv = torch.reciprocal(z)
        x = x * inv
        y = y * inv
        d = (x * x + y * y).mul_(k1).add_(1.0)
        u = (x * d).mul_(f[:, :, 0]).add_(c[:, :, 0] + 0.5)
        v = (y * d).mul_(f[:, :, 1]).add_(c[:, :, 1] + 0.5)
        seen = (z > 0) & (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)
        idx = (v.floor_().mul_(self.width).add_(u.floor_())).masked_fill_(~seen, 0).long()
        return idx, seen


def cameras_for_mattes(cams: Sequence[Camera], width: int, height: int) -> list[Camera]:
    """``cams`` at the matte resolution: each camera whose size differs is :meth:`Camera.scaled`.

    Raises ``ValueError`` when the aspect ratio differs by more than 1 %
    (the mattes are then not images of that camera).
    """
    out = []
    for c in cams:
        if (c.width, c.height) != (width, height):
            if abs(c.width / c.height - width / height) > 0.01 * width / height:
                raise ModalityUnavailable(f"{c.name}: calibration is {c.width}x{c.height}, mattes are "
                                          f"{width}x{height}: aspect ratios differ")
            c = c.scaled(width, height)
        out.append(c)
    return out


# ---------------------------------------------------------------------------
# Grids
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Grid:
    """An axis-aligned voxel box (see the module docstring).

    Attributes:
        center: ``(3,)`` box centre, metres, world Z-up.
        size: ``(3,)`` edge lengths, metres (a scalar gives a cube).
        n: ``(3,)`` voxels per edge (an int gives the same count on every axis).
    """

    center: tuple
    size: tuple
    n: tuple

    def __init__(self, center, size, n):
        c = tuple(float(x) for x in np.broadcast_to(np.asarray(center, float), (3,)))
        s = tuple(float(x) for x in np.broadcast_to(np.asarray(size, float), (3,)))
        k = tuple(int(x) for x in np.broadcast_to(np.asarray(n), (3,)))
        if min(s) <= 0 or min(k) <= 0:
            raise ValueError(f"Grid: size {s} and n {k} must be positive")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "size", s)
        object.__setattr__(self, "n", k)

    @classmethod
    def from_bounds(cls, lo, hi, voxel: float) -> "Grid":
        """The grid of ``voxel``-metre cubes covering the box ``[lo, hi]`` (rounded up)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        n = np.maximum(1, np.ceil((hi - lo) / voxel - 1e-9)).astype(int)
        return cls((lo + hi) / 2, n * voxel, n)

    @property
    def voxel(self) -> np.ndarray:
        """``(3,)`` voxel edge lengths, metres."""
        return np.asarray(self.size) / np.asarray(self.n)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.n

    def with_center(self, center) -> "Grid":
        return Grid(center, self.size, self.n)

    def window(self, center, size) -> "Grid":
        """The sub-grid of this grid's own voxels covering about ``size`` metres around
        ``center`` (rounded to whole voxels, clipped to this grid): same lattice, so a PVH
        over the window equals the PVH over this grid on the window's voxels."""
        lo = np.asarray(self.center) - np.asarray(self.size) / 2
        vox, n = self.voxel, np.asarray(self.n)
        c, s = np.asarray(center, float), np.broadcast_to(np.asarray(size, float), (3,))
        i0 = np.clip(np.round((c - s / 2 - lo) / vox), 0, n - 1).astype(int)
        i1 = np.clip(np.round((c + s / 2 - lo) / vox), i0 + 1, n).astype(int)
        return Grid(lo + (i0 + i1) / 2 * vox, (i1 - i0) * vox, i1 - i0)

    def centers(self) -> np.ndarray:
        """Voxel centres ``(nx, ny, nz, 3)``, metres, world."""
        axes = [self.center[a] - self.size[a] / 2 + (np.arange(self.n[a]) + 0.5) * self.voxel[a] for a in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def to_local(self, p):
        """World points ``(..., 3)`` -> grid-local ``(p - center) / size`` (the box is [-0.5, 0.5]^3)."""
        return (p - np.asarray(self.center)) / np.asarray(self.size)

    def to_world(self, q):
        """Grid-local points ``(..., 3)`` -> world metres (inverse of :meth:`to_local`)."""
        return np.asarray(q) * np.asarray(self.size) + np.asarray(self.center)

    def to_dict(self) -> dict:
        return {"center": list(self.center), "size": list(self.size), "n": list(self.n)}

    @classmethod
    def from_dict(cls, d: dict) -> "Grid":
        return cls(d["center"], d["size"], d["n"])


def _local_offsets(size, n, supersample: int, device, dtype) -> torch.Tensor:
    """Sample-point offsets from the grid centre ``(N * s^3, 3)``, ordered so that a
    reshape to ``(nx, s, ny, s, nz, s)`` groups each voxel's sub-samples."""
    axes = []
    for a in range(3):
        m = n[a] * supersample
        axes.append((torch.arange(m, device=device, dtype=torch.float64) + 0.5) * (size[a] / m) - size[a] / 2)
    g = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)
    return g.reshape(-1, 3).to(dtype)


# ---------------------------------------------------------------------------
# The PVH
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PVHConfig:
    """How the per-camera matte probabilities combine (see the module docstring).

    Attributes:
        min_views: a voxel seen by fewer cameras gets 0; ``None`` = ``ceil(0.75 C)``.
        drop_worst: leave out the ``k`` smallest per-camera factors (0 = the paper's product).
        supersample: ``s`` sample points per voxel edge; the occupancy is the mean of the
            ``s^3`` sub-samples' PVH (the paper computes 1 cm and downsamples; ``s = 1``
            samples the voxel centre only).
        empty_threshold: a matte with no pixel ``>= empty_threshold`` (probability) is empty.
        footprint: read each camera's matte as its maximum over the voxel's footprint, a
            square of ``2 round(f v / (sqrt(2) z)) + 1`` pixels (``v`` the voxel edge, ``z`` the
            grid centre's depth in that camera: half a face diagonal) instead of at the centre
            pixel alone: a voxel is
            foreground in a view when any pixel it covers is (the footprint test of voxel
            carving). It keeps limbs thinner than a coarse voxel, which centre sampling
            drops; where a voxel spans under ~2 pixels the square is one pixel.
    """

    min_views: int | None = None
    drop_worst: int = 0
    supersample: int = 1
    empty_threshold: float = 0.5
    footprint: bool = True

    def views_needed(self, C: int) -> int:
        k = math.ceil(0.75 * C) if self.min_views is None else int(self.min_views)
        return max(1, min(k, C))


@dataclass
class PVHInfo:
    """Per-frame diagnostics of :func:`pvh`.

    Attributes:
        empty: ``(B, C)`` bool, camera's matte was empty (it abstained).
        camera_names: the ``C`` camera names.
    """

    empty: torch.Tensor
    camera_names: list[str] = field(default_factory=list)

    def empty_cameras(self, b: int = 0) -> list[str]:
        return [n for n, e in zip(self.camera_names, self.empty[b].tolist()) if e]


def footprint_radii(cams: CameraArray, voxel: float, at: np.ndarray) -> np.ndarray:
    """``(B, C)`` footprint radii in pixels: half the face diagonal of a ``voxel``-metre cube
    seen by camera ``c`` at the depth of point ``at[b]`` (metres, world), rounded
    (0 = one pixel). ``at (B, 3)``."""
    at = np.atleast_2d(np.asarray(at, float))
    out = np.zeros((len(at), len(cams)), int)
    for i, c in enumerate(cams.cams):
        z = c.to_camera(at)[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.round(max(c.fx, c.fy) * voxel * math.sqrt(0.5) / z)
        out[:, i] = np.where(z > 0, np.clip(r, 0, 31), 0)
    return out


def _max_filter(x: torch.Tensor, r: int) -> torch.Tensor:
    """``(..., H, W)`` non-negative values -> max over a ``2 r + 1`` square, zero outside the
    image (separable, log-doubling windows: ~log2(r) + 3 ops per axis, any dtype, any device)."""
    w = 2 * r + 1
    for dim in (-1, -2):
        n = x.shape[dim]
        shape = list(x.shape)
        shape[dim] = r
        z = torch.zeros(shape, dtype=x.dtype, device=x.device)
        y, L = torch.cat([z, x, z], dim=dim), 1       # y[i] = max of the padded row over [i, i + L)
        while 2 * L <= w:
            m = y.shape[dim] - L
            y, L = torch.maximum(y.narrow(dim, 0, m), y.narrow(dim, L, m)), 2 * L
        x = torch.maximum(y.narrow(dim, 0, n), y.narrow(dim, w - L, n))
    return x


def _footprint_max(mattes: torch.Tensor, radii: np.ndarray) -> torch.Tensor:
    """``(B, C, H, W)`` -> each image max-filtered with its radius ``radii[b, c]``.

    On a CPU (uint8 or float32 mattes) by OpenCV's dilation with a square kernel (the same
    maximum, zero outside the image; ~3x faster than the torch filter), else by :func:`_max_filter`."""
    if not radii.any():
        return mattes
    if mattes.device.type == "cpu" and mattes.dtype in (torch.uint8, torch.float32):
        import cv2

        src = mattes.contiguous().numpy()
        res = src.copy()
        for (b, c), r in np.ndenumerate(radii):
            if r:
                cv2.dilate(src[b, c], np.ones((2 * r + 1, 2 * r + 1), np.uint8), dst=res[b, c],
                           borderType=cv2.BORDER_CONSTANT, borderValue=0)
        return torch.from_numpy(res)
    out = mattes.clone()
    for c in range(radii.shape[1]):
        rs = np.unique(radii[:, c])
        if len(rs) == 1:  # the usual case: one radius for the whole batch (views, no copies)
            if rs[0]:
                out[:, c] = _max_filter(mattes[:, c], int(rs[0]))
            continue
        for r in rs:
            if r:
                b = torch.from_numpy(np.nonzero(radii[:, c] == r)[0]).to(mattes.device)
                out[b, c] = _max_filter(mattes[b, c], int(r))
    return out


def _as_prob_scale(mattes: torch.Tensor) -> float:
    return 255.0 if mattes.dtype == torch.uint8 else 1.0


_EARLY_OUT = True   # CPU: evaluate the cameras one after the other (see _occupancy_early_out)


def _occupancy_early_out(flat: torch.Tensor, cams: CameraArray, Ro: torch.Tensor, shift: torch.Tensor,
                         empty: torch.Tensor, need: int, scale: float, batch_below: int = 4096) -> torch.Tensor:
    """The product rule of :func:`pvh` (``drop_worst = 0``) camera after camera, each camera
    evaluating only the voxels whose product so far is not 0: a seen factor of 0 (background)
    makes the voxel 0 whatever the other cameras say, and most of a subject-centred grid is
    background in the first views. Once fewer than ``batch_below`` voxels are left, the
    remaining cameras go in one pass. Same operations in the same order as the all-camera
    path (the product runs over the cameras in order), so the same numbers; several times less
    work on a CPU (on a GPU the compaction is not worth it).

    ``flat (B, C, H*W)`` mattes, ``Ro (C, 3, m)`` rotated voxel offsets, ``shift (B, C, 3)``,
    ``empty (B, C)``; returns ``(B, m)`` occupancy."""
    B, C, HW = flat.shape
    m = Ro.shape[-1]
    dev = flat.device
    occ = torch.ones(B * m, dtype=torch.float32, device=dev)
    nseen = torch.zeros(B * m, dtype=torch.int32, device=dev)
    act = torch.arange(B * m, device=dev)                             # active (frame, voxel) pairs
    values = flat.reshape(-1)
    c = 0
    while c < C and len(act):
        c1 = c + 1 if len(act) >= batch_below else C
        cs = slice(c, c1)
        cams_idx = torch.arange(c, c1, device=dev)[:, None]          # (n, 1)
        if B == 1:
            R = Ro[cs] if len(act) == m else Ro[cs][:, :, act]
            pc = R + shift[0, cs][:, :, None]                         # (n, 3, K)
            base = cams_idx * HW
            usable = ~empty[0, cs][:, None]
        else:
            b = torch.div(act, m, rounding_mode="floor")
            pc = Ro[cs][:, :, act - b * m] + shift[b, cs].permute(1, 2, 0)
            base = (b[None] * C + cams_idx) * HW
            usable = ~empty[b, cs].T
        idx, seen = cams.pixel_index(pc[None], cam=cs)
        seen = seen[0] & usable
        p = values[idx[0] + base].float().mul_(1.0 / scale).masked_fill_(~seen, 1.0)   # (n, K)
        o = torch.cat([occ[act][None], p]).prod(dim=0)
        occ[act] = o
        nseen[act] += seen.sum(0, dtype=torch.int32)
        act = act[o > 0]
        c = c1
    return occ.masked_fill_(nseen < need, 0.0).view(B, m)


def _checked_inputs(mattes: torch.Tensor, cams, grids) -> tuple[CameraArray, list[Grid]]:
    """:func:`pvh`'s cameras as a :class:`CameraArray` of the matte size and its grids as a
    list of ``B``; ``ValueError`` when the shapes do not fit."""
    if mattes.ndim != 4:
        raise ValueError(f"pvh: mattes must be (B, C, H, W), got {tuple(mattes.shape)}")
    B, C, H, W = mattes.shape
    if not isinstance(cams, CameraArray):
        cams = CameraArray(cameras_for_mattes(cams, W, H), device=mattes.device)
    if len(cams) != C or (cams.width, cams.height) != (W, H):
        raise ValueError(f"pvh: {len(cams)} cameras of {cams.width}x{cams.height} for mattes {tuple(mattes.shape)}")
    grids = [grids] * B if isinstance(grids, Grid) else list(grids)
    if len(grids) != B or len({(g.size, g.n) for g in grids}) != 1:
        raise ValueError("pvh: give one grid or B grids sharing size and n")
    return cams, grids


def _read_mattes(mattes: torch.Tensor, cams: CameraArray, grids: list[Grid], cfg: PVHConfig, footprint_at):
    """``(flat (B, C, H*W), empty (B, C))``: the mattes as :func:`pvh` reads them (max over the
    voxel footprint with ``cfg.footprint``) and the empty ones (warned about)."""
    B, C, H, W = mattes.shape
    empty = mattes.reshape(B, C, H * W).amax(dim=2).float() < cfg.empty_threshold * _as_prob_scale(mattes)
    if cfg.footprint:
        at = np.array([g.center for g in grids]) if footprint_at is None else footprint_at
        mattes = _footprint_max(mattes, footprint_radii(cams, float(max(grids[0].voxel)), np.broadcast_to(at, (B, 3))))
    if bool(empty.any()):
        bad = sorted({cams.names[c] for c in torch.nonzero(empty)[:, 1].tolist()})
        warnings.warn(f"pvh: empty matte in camera(s) {', '.join(bad)}; they abstain in those frames",
                      RuntimeWarning, stacklevel=3)
    return mattes.reshape(B, C, H * W), empty


def pvh(mattes: torch.Tensor, cams: Sequence[Camera] | CameraArray, grids: Grid | Sequence[Grid],
        cfg: PVHConfig = PVHConfig(), *, chunk: int = 1 << 17, footprint_at=None, return_info: bool = False):
    """Occupancy probability of every voxel.

    Args:
        mattes: ``(B, C, H, W)`` uint8 (0..255) or float (0..1) foreground probability,
            on the device to compute on; camera ``c`` of ``cams`` took ``mattes[:, c]``.
        cams: ``C`` cameras (world Z-up, metres), or a prebuilt :class:`CameraArray`
            (on the mattes' device). Cameras whose size differs from ``(W, H)`` are scaled.
        grids: one :class:`Grid` for all frames, or ``B`` grids of the same ``size`` and
            ``n`` (different centres).
        cfg: :class:`PVHConfig`.
        chunk: about this many (frame x camera x voxel sample) triples per step: small enough
            for the temporaries to stay in cache (the loop is memory bound).
        footprint_at: ``(3,)`` or ``(B, 3)`` metres, the point whose depth sets the footprint
            size (``cfg.footprint``); default each frame's grid centre.
        return_info: also return a :class:`PVHInfo`.

    Returns:
        ``(B, nx, ny, nz)`` float32 occupancy in [0, 1] (and the info).
    """
    cams, grids = _checked_inputs(mattes, cams, grids)
    B, C, H, W = mattes.shape
    device = mattes.device
    g0 = grids[0]
    s = int(cfg.supersample)
    centers = torch.tensor([g.center for g in grids], device=device, dtype=torch.float32)  # (B, 3)
    offsets = _local_offsets(g0.size, g0.n, s, device, torch.float32)                      # (M, 3)

    scale = _as_prob_scale(mattes)
    flat, empty = _read_mattes(mattes, cams, grids, cfg, footprint_at)
    need = cfg.views_needed(C)
    k = min(int(cfg.drop_worst), C - 1)

    M = offsets.shape[0]
    early_out = _EARLY_OUT and k == 0 and device.type == "cpu"
    step = max(256, chunk // max(1, B * (1 if early_out else C)))   # early out: the first camera's pass
    shift = torch.einsum("cij,bj->bci", cams.R, centers) + cams.t[None]                    # (B, C, 3)
    out = torch.empty(B, M, device=device, dtype=torch.float32)
    for i in range(0, M, step):
        Ro = cams.rotated_offsets((g0.size, g0.n, s, i, step), offsets[i:i + step])          # (C, 3, m)
        if early_out:
            out[:, i:i + step] = _occupancy_early_out(flat, cams, Ro, shift, empty, need, scale)
            continue
        idx, seen = cams.pixel_index(Ro[None] + shift[..., None])                          # (B, C, m)
        seen &= ~empty[:, :, None]
        p = torch.gather(flat, 2, idx).float().mul_(1.0 / scale).masked_fill_(~seen, 1.0)
        if k:
            p = torch.sort(p, dim=1).values[:, k:]
        occ = p.prod(dim=1)
        out[:, i:i + step] = occ.masked_fill_(seen.sum(dim=1) < need, 0.0)
    nx, ny, nz = g0.n
    vol = out.reshape(B, nx, s, ny, s, nz, s).mean(dim=(2, 4, 6)) if s > 1 else out.reshape(B, nx, ny, nz)
    if return_info:
        return vol, PVHInfo(empty=empty, camera_names=list(cams.names))
    return vol


# ---------------------------------------------------------------------------
# Subject-centred grids
# ---------------------------------------------------------------------------
def capture_region(cams: Sequence[Camera], voxel: float = 0.15, height: float = 2.5,
                   cfg: PVHConfig = PVHConfig()) -> Grid:
    """The coarse grid over the capture volume: where enough cameras see the floor.

    The floor (z = 0) is sampled every ``voxel`` metres over the cameras' horizontal
    extent; the region is the bounding box of the floor points seen by at least
    ``cfg.views_needed(C)`` cameras (and of the same points at ``height``),
    from z = -voxel to ``height`` metres.
    """
    cc = np.stack([c.center for c in cams])
    lo, hi = cc[:, :2].min(0), cc[:, :2].max(0)
    xs = np.arange(lo[0], hi[0] + voxel, voxel)
    ys = np.arange(lo[1], hi[1] + voxel, voxel)
    P = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    need = cfg.views_needed(len(cams))
    ok = np.ones(len(P), bool)
    for z in (0.0, height):
        pts = np.concatenate([P, np.full((len(P), 1), z)], 1)
        n_seen = np.zeros(len(P), int)
        for c in cams:
            uv, depth = c.project(pts)
            with np.errstate(invalid="ignore"):
                n_seen += ((depth > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < c.width - 0.5)
                           & (uv[:, 1] >= -0.5) & (uv[:, 1] < c.height - 0.5))
        ok &= n_seen >= need
    if not ok.any():
        raise ModalityUnavailable("capture_region: no floor point is seen by enough cameras")
    P = P[ok]
    return Grid.from_bounds([*P.min(0) - voxel, -voxel], [*P.max(0) + voxel, height], voxel)


def occupancy_centroid(vol: torch.Tensor, grid: Grid | Sequence[Grid], threshold: float = 0.5) -> torch.Tensor:
    """Centroid ``(B, 3)`` (metres, world) of the voxels with occupancy ``>= threshold``,
    weighted by occupancy; NaN for a frame with none."""
    B = vol.shape[0]
    grids = [grid] * B if isinstance(grid, Grid) else list(grid)
    w = torch.where(vol >= threshold, vol, torch.zeros_like(vol)).reshape(B, -1)
    offs = _local_offsets(grids[0].size, grids[0].n, 1, vol.device, vol.dtype)             # (N, 3)
    tot = w.sum(1, keepdim=True)
    cen = (w @ offs) / tot
    base = torch.tensor([g.center for g in grids], device=vol.device, dtype=vol.dtype)
    return torch.where(tot > 0, cen + base, torch.full_like(cen, float("nan")))


def place_grids(mattes: torch.Tensor, cams: Sequence[Camera] | CameraArray, region: Grid,
                size: float = 2.4, n: int = 30, cfg: PVHConfig = PVHConfig(),
                floor: float | None = 0.0, margin: float = 0.1) -> list[Grid | None]:
    """Subject-centred cubic grids, one per frame, from a coarse PVH over ``region``
    (see :func:`capture_region`).

    The horizontal centre is the coarse hull's :func:`occupancy_centroid`. Vertically the
    cube stands ``margin`` metres below ``floor`` (its centre at ``floor - margin + size/2``,
    1.1 m for the 2.4 m default: feet to raised hands of a 1.95 m subject), since the
    hull's centroid height moves with the pose and would cut the feet off; with
    ``floor=None`` the centroid's height is used too. ``None`` for a frame whose coarse
    hull is empty. ``mattes (B, C, H, W)``; ``size`` metres; ``n`` voxels per edge.
    """
    coarse = pvh(mattes, cams, region, replace(cfg, supersample=1))
    return grids_from_coarse(coarse, region, size, n, floor, margin)


def grids_from_coarse(coarse: torch.Tensor, region: Grid, size: float, n: int, floor: float | None = 0.0,
                      margin: float = 0.1) -> list[Grid | None]:
    """The placement rule of :func:`place_grids` applied to a coarse hull ``(B, ...)`` over ``region``."""
    cen = occupancy_centroid(coarse, region).cpu().numpy()
    if floor is not None:
        cen[:, 2] = floor - margin + size / 2
    return [None if np.isnan(c).any() else Grid(c, size, n) for c in cen]


# ---------------------------------------------------------------------------
# Mesh of a level set (no scikit-image: the surface of the occupied voxels)
# ---------------------------------------------------------------------------
def voxel_surface(vol: np.ndarray, grid: Grid, level: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The boundary faces of the voxels with ``vol >= level`` as a triangle mesh.

    Returns ``vertices (V, 3)`` metres (world) and ``faces (F, 3)`` int, outward
    (counter-clockwise seen from outside). A blocky stand-in for marching cubes.
    """
    occ = np.pad(np.asarray(vol) >= level, 1)
    quads = []
    for axis in range(3):
        for sign in (-1, 1):
            nb = np.roll(occ, -sign, axis=axis)
            face = occ & ~nb
            idx = np.argwhere(face) - 1                                          # voxel indices
            if not len(idx):
                continue
            base = idx + (sign > 0) * np.eye(3, dtype=int)[axis]                  # corner on the face plane
            a, b = [(axis + 1) % 3, (axis + 2) % 3]
            ea, eb = np.eye(3, dtype=int)[a], np.eye(3, dtype=int)[b]
            corners = [base, base + ea, base + ea + eb, base + eb]                # ccw about +axis
            if sign < 0:
                corners = corners[::-1]
            quads.append(np.stack(corners, 1))
    if not quads:
        return np.zeros((0, 3)), np.zeros((0, 3), int)
    q = np.concatenate(quads)                                                     # (Q, 4, 3) lattice corners
    uniq, inv = np.unique(q.reshape(-1, 3), axis=0, return_inverse=True)
    inv = inv.reshape(-1, 4)
    faces = np.concatenate([inv[:, [0, 1, 2]], inv[:, [0, 2, 3]]])
    verts = np.asarray(grid.center) - np.asarray(grid.size) / 2 + uniq * grid.voxel
    return verts, faces


# ---------------------------------------------------------------------------
# On-disk cache of per-sequence volumes
# ---------------------------------------------------------------------------
def file_digest(paths: Iterable[str | os.PathLike]) -> str:
    """SHA-256 over the bytes of ``paths`` (in the given order) and their names."""
    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode() + b"\0")
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


class PVHCache:
    """Volumes on disk, one ``.npz`` per key (key = data digest + grid and PVH parameters).

    Stored arrays: ``volumes (T, n, n, n) uint8`` (occupancy x 255, rounded),
    ``centers (T, 3) float64`` metres (NaN where the frame had no hull), ``size (3,)``,
    ``n (3,)``. Writes are atomic, so a killed run leaves no half file.
    """

    VERSION = 1

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def key(self, data_digest: str, **params) -> str:
        blob = json.dumps({"v": self.VERSION, "data": data_digest, **params}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    def path(self, key: str) -> Path:
        return self.root / f"pvh_{key}.npz"

    def load(self, key: str) -> dict | None:
        p = self.path(key)
        if not p.exists():
            return None
        with np.load(p) as z:
            return {k: z[k] for k in z.files}

    def save(self, key: str, volumes: np.ndarray, centers: np.ndarray, size, n, **extra) -> Path:
        p = self.path(key)
        with atomic_path(p, suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, volumes=np.asarray(volumes, np.uint8), centers=np.asarray(centers, float),
                                    size=np.asarray(size, float), n=np.asarray(n, int), **extra)
        return p


def to_uint8(vol: torch.Tensor) -> np.ndarray:
    """Occupancy in [0, 1] -> uint8 0..255 (rounded), numpy."""
    return torch.round(vol.clamp(0, 1) * 255).to(torch.uint8).cpu().numpy()


def camera_signature(cam: Camera) -> list:
    """A camera's name, size and parameters as a JSON-able list (for cache keys)."""
    return [cam.name, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.k1,
            np.asarray(cam.R, float).round(12).ravel().tolist(), np.asarray(cam.t, float).round(12).tolist()]


def config_dict(cfg: PVHConfig) -> dict:
    return asdict(cfg)
