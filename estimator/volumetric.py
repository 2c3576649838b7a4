"""The 3D CNN of the visual branch: PVH volume -> the 21 Vicon joints, and its streaming use.

Frames and units
----------------
* Input: a subject-centred cubic PVH ``(B, n, n, n)`` (see :mod:`totalcap.estimator.pvh`),
  indexed ``[ix, iy, iz]`` along the world X, Y, Z axes, occupancy in [0, 1]
  (uint8 volumes are divided by 255).
* Output: joints ``(B, J, 3)`` in **grid-local coordinates** ``(p - center) / size``
  (the cube is [-0.5, 0.5]^3), ``J = 21`` in :data:`totalcap.sim.core.topology.TC_JOINTS` order.
  :meth:`totalcap.estimator.pvh.Grid.to_world` maps them back to metres, world Z-up.
  The volume does not depend on the rig, so one net serves any number of cameras.

Training (:func:`train_cnn`, and :mod:`totalcap.estimator.train` for the whole estimator)
---------------------------------------------------------------------------------
MSE on the grid-local targets. The optimiser is **Adam** by default (``optimizer="sgd"``
gives the paper's SGD with momentum): on the small, CPU-sized training sets of this
project Adam reaches a given loss in several times fewer epochs and needs no learning
rate schedule search, which matters more here than the paper's setting. Augmentation
(:func:`transform_z`), applied to the volume with ``grid_sample`` (trilinear) and to the
targets by the same map, so volume and joints stay consistent: a random rotation about
the vertical axis through the grid centre (the net cannot learn the rig's or the
studio's headings), and optionally a random vertical scaling about the floor's plane and
horizontal scaling about the centre (bodies taller, shorter, slimmer or heavier than the
training subjects, still standing on the floor).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from totalcap.sim.core.camera import Camera
from totalcap.sim.core.errors import UserError, atomic_path
from totalcap.sim.core.topology import TC_JOINTS

from totalcap.estimator import pvh as P


GRID_MARGIN = 0.1
"""Metres of the subject-centred grid below the floor (see :func:`totalcap.estimator.pvh.place_grids`)."""


def floor_local(size: float, margin: float = GRID_MARGIN) -> float:
    """The floor's grid-local height in a grid of edge ``size`` placed ``margin`` below it."""
    return -0.5 + margin / size


# ---------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------
class VolumetricPoseNet(nn.Module):
    """A small 3D CNN, PVH volume -> 21 joints, grid-local (see the module docstring).

    Two heads over the same kind of strided convolution trunk:

    * ``head="fc"`` (the paper's design): 4 conv blocks (the last three stride 2) and two
      fully connected layers regressing the ``3 J`` coordinates directly.
    * ``head="heatmap"`` (integral regression): 3 conv blocks to an ``m³`` lattice of cells
      (``m = ceil(n / 4)``, 8 for 30³), one dilated block for context plus a pooled
      whole-volume feature (which side is left), then per joint and per cell a logit and a
      3D offset; the joint is the softmax-weighted mean of ``cell centre + offset``. The
      output is still a position regressed on MSE, but the head is translation-equivariant:
      a body part is recognised wherever it lies in the grid, which generalises to unseen
      poses, heights and placements far better than the fully connected head on small
      training sets (measured in the README's model card), at about the same cost.

    Args:
        n: grid voxels per edge (16, 30, 48, ...).
        n_joints: joints to regress (21).
        width: channels of the first block (doubled at each stride).
        hidden: FC width (``"fc"`` head only).
        head: ``"fc"`` or ``"heatmap"``.
    ``forward(vol (B, n, n, n) or (B, 1, n, n, n)) -> (B, n_joints, 3)`` grid-local.
    """

    def __init__(self, n: int = 30, n_joints: int = len(TC_JOINTS), width: int = 16, hidden: int = 512,
                 head: str = "fc"):
        super().__init__()
        if head not in ("fc", "heatmap"):
            raise ValueError(f"VolumetricPoseNet: head must be 'fc' or 'heatmap', got {head!r}")
        self.config = {"n": int(n), "n_joints": int(n_joints), "width": int(width), "hidden": int(hidden)}
        if head != "fc":
            self.config["head"] = head          # a checkpoint without the field: "fc"
        self.head_kind = head
        w, J = width, n_joints

        def block(cin, cout, stride, dilation=1):
            return nn.Sequential(nn.Conv3d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation,
                                           bias=False),
                                 nn.BatchNorm3d(cout), nn.ReLU(inplace=True))

        m = n
        if head == "fc":
            self.features = nn.Sequential(block(1, w, 2), block(w, 2 * w, 1), block(2 * w, 4 * w, 2),
                                          block(4 * w, 4 * w, 2))
            for _ in range(3):
                m = (m - 1) // 2 + 1
            self.head = nn.Sequential(nn.Flatten(), nn.Linear(4 * w * m ** 3, hidden), nn.ReLU(inplace=True),
                                      nn.Linear(hidden, n_joints * 3))
            return
        self.features = nn.Sequential(block(1, w, 2), block(w, 2 * w, 1), block(2 * w, 4 * w, 2),
                                      block(4 * w, 4 * w, 1, dilation=2))
        self.context = nn.Linear(4 * w, 4 * w)
        self.head = nn.Conv3d(4 * w, 4 * J, 1)
        nn.init.zeros_(self.head.weight)        # starts with every cell equally likely, no offsets
        nn.init.zeros_(self.head.bias)
        # Cell centres in grid-local units: a stride-2 conv (kernel 3, padding 1) maps output
        # cell i to input voxel 2 i, twice: cell i covers voxel 4 i of the n-grid.
        for _ in range(2):
            m = (m - 1) // 2 + 1
        c = (4 * torch.arange(m, dtype=torch.float32) + 0.5) / n - 0.5
        cells = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), 0).reshape(3, -1)      # (3, m³) x, y, z
        self.register_buffer("cells", cells, persistent=False)
        self.cell = 4.0 / n                                  # one cell's edge, grid-local units

    def _decode(self, f: torch.Tensor) -> torch.Tensor:
        if self.head_kind == "fc":
            return self.head(f)
        B, J = f.shape[0], self.config["n_joints"]
        f = f + self.context(f.mean((2, 3, 4)))[:, :, None, None, None]
        out = self.head(f).flatten(2)                        # (B, 4 J, m³)
        prob = torch.softmax(out[:, :J], -1)                 # (B, J, m³)
        pts = self.cells + self.cell * out[:, J:].view(B, J, 3, -1)
        return (pts * prob[:, :, None]).sum(-1)

    def forward(self, vol: torch.Tensor) -> torch.Tensor:
        if vol.dtype == torch.uint8:
            vol = vol.float() / 255.0
        if vol.ndim == 4:
            vol = vol[:, None]
        B = vol.shape[0]
        if getattr(self, "_mkldnn", False):          # see fuse_for_inference
            return self._decode(self.features((vol - 0.5).to_mkldnn()).to_dense())[:B].reshape(B, -1, 3)
        if B == 1 and not self.training and vol.device.type == "cpu":
            # PyTorch's CPU conv picks its slow reference kernel for a batch of one small
            # 3D input (~10x slower than oneDNN here); a batch of two takes oneDNN.
            vol = vol.expand(2, -1, -1, -1, -1)
        return self._decode(self.features(vol - 0.5))[:B].reshape(B, -1, 3)


def fuse_for_inference(model: VolumetricPoseNet, mkldnn: bool | None = None) -> VolumetricPoseNet:
    """A copy of ``model`` in eval mode with each BatchNorm folded into its convolution
    (same outputs up to float rounding, fewer passes over the volume).

    ``mkldnn`` (default: on a CPU where PyTorch has oneDNN) also converts the convolutions to
    oneDNN's blocked layout, the volume being converted on the way in: at batch 1 that is
    ~2x faster again than the batch-of-two route of :meth:`VolumetricPoseNet.forward` (the
    copy is for inference only: no training, no state_dict round trip)."""
    from copy import deepcopy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    m = deepcopy(model).eval()
    for blk in m.features:
        blk[0] = fuse_conv_bn_eval(blk[0], blk[1])
        blk[1] = nn.Identity()
    dev = next(m.parameters()).device
    if mkldnn is None:
        mkldnn = dev.type == "cpu" and torch.backends.mkldnn.is_available()
    if mkldnn:
        from torch.utils.mkldnn import to_mkldnn

        m.features = to_mkldnn(m.features)
        m._mkldnn = True
    return m


VIEWS = (1, 2, 4, 8)
"""Symmetric views :class:`SymmetricViews` can average: 1 (none), 2 (0° and 180° about Z),
4 (the four quarter turns), 8 (those and their mirror images)."""


def _mirror_index(names: Sequence[str]) -> list[int]:
    """Joint index of each joint's mirror image (Left <-> Right, others themselves)."""
    def other(n: str) -> str:
        return n.replace("Left", "#").replace("Right", "Left").replace("#", "Right")

    return [list(names).index(other(n)) for n in names]


class SymmetricViews(nn.Module):
    """Test-time symmetry averaging for a :class:`VolumetricPoseNet` (or its
    :func:`fuse_for_inference` copy): the PVH volume is also fed turned by quarter turns about
    the vertical axis (``torch.rot90`` on the voxel lattice: exact, no resampling; the grid is
    centred, so a turn maps it onto itself) and, with ``views=8``, mirrored across the X-Z
    plane; every answer is mapped back (the inverse turn; the mirror's ``y -> -y`` with Left
    and Right joints exchanged) and the answers are averaged.

    The net was trained with random rotations about the vertical, so each view is an equally
    valid input; their errors are partly independent (the heatmap lattice and the strided
    convolutions are not rotation-symmetric), and the average is measurably better (the
    README's model card). One call still processes one batch, ``views ×`` larger.

    ``forward(vol (B, n, n, n) or (B, 1, n, n, n)) -> (B, J, 3)`` grid-local, like the net.
    """

    def __init__(self, net: nn.Module, views: int = 8, joints: Sequence[str] = TC_JOINTS):
        super().__init__()
        if views not in VIEWS:
            raise ValueError(f"views must be one of {VIEWS}, got {views!r}")
        self.net, self.views = net, int(views)
        self.config = getattr(net, "config", {})
        ks = (0,) if views == 1 else (0, 2) if views == 2 else (0, 1, 2, 3)
        self._plan = [(k, False) for k in ks] + ([(k, True) for k in ks] if views == 8 else [])
        self._swap = _mirror_index(joints) if views == 8 else None

    def forward(self, vol: torch.Tensor) -> torch.Tensor:
        if vol.ndim == 5:
            vol = vol[:, 0]
        if self.views == 1:
            return self.net(vol)
        B = vol.shape[0]
        flipped = vol.flip(2) if self.views == 8 else None
        x = torch.cat([torch.rot90(flipped if m else vol, k, dims=(1, 2)) for k, m in self._plan])
        p = self.net(x).view(len(self._plan), B, -1, 3)
        out = torch.zeros_like(p[0])
        for i, (k, m) in enumerate(self._plan):
            q = p[i]
            for _ in range(k):                   # undo a quarter turn (x, y) -> (-y, x)
                q = torch.stack([q[..., 1], -q[..., 0], q[..., 2]], -1)
            if m:
                q = torch.stack([q[..., 0], -q[..., 1], q[..., 2]], -1)[:, self._swap]
            out = out + q
        return out / len(self._plan)


def save_model(path, model: VolumetricPoseNet, **meta) -> None:
    """Checkpoint with the net's config and ``meta`` (e.g. the training config), atomic; plain data only."""
    from totalcap.estimator.tensor_files import to_plain

    with atomic_path(path, suffix=".pt") as tmp:
        torch.save({"config": model.config, "state": model.state_dict(), "meta": to_plain(meta)}, tmp)


def load_model(path, map_location="cpu") -> VolumetricPoseNet:
    """A checkpoint of :func:`save_model` (read with ``weights_only=True``: tensors and plain containers only)."""
    from totalcap.estimator.tensor_files import load_tensor_file

    ck = load_tensor_file(path, map_location, what="a CNN checkpoint")
    try:
        model = VolumetricPoseNet(**ck["config"])
        model.load_state_dict(ck["state"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise UserError(f"{path}: not a usable CNN checkpoint ({type(e).__name__}: {e})") from None
    model.meta = ck.get("meta", {})
    return model.eval()


# ---------------------------------------------------------------------------
# Rotation about the vertical axis
# ---------------------------------------------------------------------------
def rot_z_matrices(angles: torch.Tensor) -> torch.Tensor:
    """``(B,)`` radians -> ``(B, 3, 3)`` rotations about +Z (counter-clockwise seen from above)."""
    c, s = torch.cos(angles), torch.sin(angles)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).view(-1, 3, 3)


def rotate_z(vol: torch.Tensor, targets: torch.Tensor | None, angles: torch.Tensor):
    """Rotate volumes and targets by ``angles`` about the vertical axis through the grid centre.

    Args:
        vol: ``(B, n, n, n)`` float, indexed ``[ix, iy, iz]``.
        targets: ``(B, J, 3)`` grid-local points, or None.
        angles: ``(B,)`` radians.
    Returns:
        ``(vol', targets')``: ``vol'(q) = vol(R^T q)`` (trilinear, 0 outside) and
        ``targets' = R targets``, so a rotated subject gives rotated joints.
    """
    return transform_z(vol, targets, angles)


def transform_z(vol: torch.Tensor, targets: torch.Tensor | None, angles: torch.Tensor,
                scale_xy: torch.Tensor | None = None, scale_z: torch.Tensor | None = None, z0: float = 0.0):
    """Rotate about the vertical axis and scale volumes and targets alike (training augmentation).

    The map is ``p' = A (p - o) + o`` with ``A = R_z(angle) diag(s_xy, s_xy, s_z)`` and
    ``o = (0, 0, z0)`` grid-local: rotation about the vertical through the grid centre,
    horizontal scaling about it (girth) and vertical scaling about the height ``z0`` (the
    floor's, so a scaled subject still stands on the floor: a taller or shorter body).

    Args:
        vol: ``(B, n, n, n)`` float, indexed ``[ix, iy, iz]``.
        targets: ``(B, J, 3)`` grid-local points, or None.
        angles: ``(B,)`` radians (counter-clockwise seen from above).
        scale_xy, scale_z: ``(B,)`` factors (None: 1).
        z0: grid-local height of the vertical scaling's fixed plane.
    Returns:
        ``(vol', targets')`` with ``vol'(q) = vol(A⁻¹ (q - o) + o)`` (trilinear, 0 outside)
        and ``targets' = A (targets - o) + o``.
    """
    B, nx, ny, nz = vol.shape
    A = rot_z_matrices(angles.to(vol.dtype))
    if scale_xy is not None or scale_z is not None:
        one = torch.ones(B, dtype=vol.dtype, device=vol.device)
        sxy = one if scale_xy is None else scale_xy.to(vol.dtype)
        sz = one if scale_z is None else scale_z.to(vol.dtype)
        A = A @ torch.diag_embed(torch.stack([sxy, sxy, sz], -1))
    o = torch.tensor([0.0, 0.0, float(z0)], dtype=vol.dtype, device=vol.device)
    # grid_sample sees vol as (N, C, D=x, H=y, W=z); its grid's last axis is (z, y, x) in [-1, 1].
    lin = [(torch.arange(k, device=vol.device, dtype=vol.dtype) + 0.5) / k - 0.5 for k in (nx, ny, nz)]
    q = torch.stack(torch.meshgrid(*lin, indexing="ij"), -1)                    # (nx, ny, nz, 3) grid-local
    src = torch.einsum("bij,xyzj->bxyzi", torch.linalg.inv(A), q - o) + o       # A⁻¹ (q - o) + o
    out = F.grid_sample(vol[:, None], (2 * src).flip(-1), mode="bilinear", padding_mode="zeros",
                        align_corners=False)[:, 0]
    if targets is None:
        return out, None
    return out, (targets - o) @ A.transpose(1, 2) + o


def augment(v: torch.Tensor, y: torch.Tensor, gen: torch.Generator, max_angle: float = math.pi,
            scale_xy: float = 0.0, scale_z: float = 0.0, floor_z: float = 0.0):
    """A random :func:`transform_z` of a batch (angles uniform in ``±max_angle``, scales
    log-uniform in ``±scale``), drawn from ``gen`` in a fixed order (reproducible)."""
    B = len(v)
    a = (torch.rand(B, generator=gen) * 2 - 1) * max_angle
    sxy = torch.exp((torch.rand(B, generator=gen) * 2 - 1) * scale_xy) if scale_xy > 0 else None
    sz = torch.exp((torch.rand(B, generator=gen) * 2 - 1) * scale_z) if scale_z > 0 else None
    if max_angle == 0 and sxy is None and sz is None:
        return v, y
    to = (lambda t: None if t is None else t.to(v.device))
    return transform_z(v, y, a.to(v.device), to(sxy), to(sz), floor_z)


# ---------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """Training settings, stored in the checkpoint.

    Attributes:
        epochs, batch_size, lr, weight_decay: as usual (lr for Adam; SGD wants ~1e-2).
        optimizer: ``"adam"`` (default, see the module docstring) or ``"sgd"`` (momentum 0.9).
        rotate: random rotation about the vertical axis, uniform in ``[-max_angle, max_angle]`` rad.
        scale_z, scale_xy: random body scaling, log-uniform in ``[-s, s]``: vertical about the
            floor's plane ``floor_z`` (grid-local), horizontal about the grid centre
            (:func:`transform_z`): other heights and girths than the training subjects'.
        width, hidden, head: the net (see :class:`VolumetricPoseNet`).
        device: ``"cpu"`` or ``"cuda"``.
    """

    epochs: int = 30
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    optimizer: str = "adam"
    rotate: bool = True
    max_angle: float = math.pi
    scale_z: float = 0.0
    scale_xy: float = 0.0
    floor_z: float = floor_local(2.4)
    width: int = 16
    hidden: int = 512
    head: str = "fc"
    device: str = "cpu"


def _optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    """``cfg.optimizer``: Adam, or SGD with momentum 0.9, at ``cfg.lr`` and ``cfg.weight_decay``."""
    if cfg.optimizer == "adam":
        return torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=0.9, weight_decay=cfg.weight_decay)
    raise ValueError(f"TrainConfig.optimizer: 'adam' or 'sgd', got {cfg.optimizer!r}")


def _train_epoch(model: nn.Module, opt, volumes: torch.Tensor, targets: torch.Tensor, cfg: TrainConfig,
                 g: torch.Generator, dev) -> float:
    """One shuffled, augmented pass over the training set; the summed per-sample MSE."""
    model.train()
    N = len(volumes)
    perm = torch.randperm(N, generator=g)
    tot = 0.0
    for i in range(0, N, cfg.batch_size):
        idx = perm[i:i + cfg.batch_size]
        v = volumes[idx].to(dev)
        v = v.float() / 255.0 if v.dtype == torch.uint8 else v.float()
        y = targets[idx].to(dev).float()
        v, y = augment(v, y, g, cfg.max_angle if cfg.rotate else 0.0, cfg.scale_xy, cfg.scale_z, cfg.floor_z)
        loss = F.mse_loss(model(v), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        tot += float(loss.detach()) * len(idx)
    return tot


def train_cnn(volumes: torch.Tensor, targets: torch.Tensor, cfg: TrainConfig = TrainConfig(),
              generator: torch.Generator | None = None, *, val: tuple[torch.Tensor, torch.Tensor] | None = None,
              log: Callable[[str], None] | None = print) -> VolumetricPoseNet:
    """Train a :class:`VolumetricPoseNet` on MSE.

    Args:
        volumes: ``(N, n, n, n)`` uint8 (x 255) or float occupancy.
        targets: ``(N, J, 3)`` grid-local joint positions.
        cfg: :class:`TrainConfig`.
        generator: ``torch.Generator`` for initialisation, shuffling and augmentation
            (same seed -> same model on the same device).
        val: optional ``(volumes, targets)`` to report the validation error each epoch.
        log: where per-epoch lines go (None: silent). Errors are reported in grid units
            and, for a 2.4 m grid, x 2400 mm.
    Returns:
        the trained model in eval mode (``model.history`` holds per-epoch losses).
    """
    if volumes.ndim != 4 or targets.ndim != 3 or len(volumes) != len(targets):
        raise ValueError(f"train_cnn: volumes (N,n,n,n) and targets (N,J,3), got {tuple(volumes.shape)}, "
                         f"{tuple(targets.shape)}")
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    dev = torch.device(cfg.device)
    n = volumes.shape[1]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(torch.randint(0, 2 ** 62, (1,), generator=g)))
        model = VolumetricPoseNet(n, targets.shape[1], cfg.width, cfg.hidden, cfg.head).to(dev)
    opt = _optimizer(model, cfg)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, cfg.epochs))
    N = len(volumes)
    history = []
    for epoch in range(cfg.epochs):
        t0 = time.perf_counter()
        tot = _train_epoch(model, opt, volumes, targets, cfg, g, dev)
        sched.step()
        rec = {"epoch": epoch + 1, "train_mse": tot / N, "seconds": time.perf_counter() - t0}
        if val is not None:
            rec["val_mpjpe_grid"] = float(mpjpe(predict(model, val[0]), val[1].to(dev)))
        history.append(rec)
        if log:
            msg = f"epoch {epoch + 1}/{cfg.epochs} train rmse {math.sqrt(rec['train_mse']):.4f}"
            if "val_mpjpe_grid" in rec:
                msg += f"  val MPJPE {rec['val_mpjpe_grid']:.4f} grid = {rec['val_mpjpe_grid'] * 2400:.1f} mm @2.4 m"
            log(msg + f"  ({rec['seconds']:.1f} s)")
    model.eval()
    model.history = history
    model.train_config = asdict(cfg)
    return model


@torch.no_grad()
def predict(model: VolumetricPoseNet, volumes: torch.Tensor, batch_size: int = 256, views: int = 1) -> torch.Tensor:
    """``(N, n, n, n)`` -> ``(N, J, 3)`` grid-local, in eval mode, on the model's device; ``views`` > 1
    averages the symmetric views of :class:`SymmetricViews` (the batch shrinks to keep memory)."""
    model.eval()
    dev = next(model.parameters()).device
    net = model if views == 1 else SymmetricViews(model, views)
    bs = max(1, batch_size // max(views, 1))
    return torch.cat([net(volumes[i:i + bs].to(dev)) for i in range(0, len(volumes), bs)])


def mpjpe(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean per-joint position error: mean over ``(..., J)`` of the Euclidean distance (same unit as inputs)."""
    return (pred - target).norm(dim=-1).mean()


# ---------------------------------------------------------------------------
# Dataset-level samples: (volume, target, grid) from a TotalCapture-layout root
# ---------------------------------------------------------------------------
@dataclass
class VolumeSamples:
    """Training / test samples.

    Attributes:
        volumes: ``(N, n, n, n)`` uint8 occupancy x 255.
        targets: ``(N, J, 3)`` float32 grid-local joints (NaN-free).
        centers: ``(N, 3)`` float64 grid centres, metres, world Z-up.
        size: the grid's edge, metres.
        keys: ``N`` ``(subject, sequence, frame)``.
        gt_world: ``(N, J, 3)`` float64 joints, metres, world Z-up.
    """

    volumes: torch.Tensor
    targets: torch.Tensor
    centers: np.ndarray
    size: float
    keys: list = field(default_factory=list)
    gt_world: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.volumes)

    def to_world(self, local: torch.Tensor | np.ndarray) -> np.ndarray:
        """Grid-local predictions ``(N, J, 3)`` -> metres, world Z-up."""
        local = local.detach().cpu().numpy() if isinstance(local, torch.Tensor) else np.asarray(local)
        return local * self.size + self.centers[:, None, :]


def _matte_cameras(seq, cameras: Sequence[str] | None) -> list:
    """The cameras of ``seq`` with both a calibration and a matte video (those named in
    ``cameras`` when given); ``ValueError`` when a named one lacks either, or none has both."""
    cams = [c for c in (seq.cameras or []) if c.name in seq.matte_paths
            and (cameras is None or c.name in set(cameras))]
    if cameras is not None and len(cams) != len(set(cameras)):
        missing = sorted(set(cameras) - {c.name for c in cams})
        raise ValueError(f"cameras without calibration or matte video: {missing}")
    if not cams:
        raise ValueError(f"{seq.subject} {seq.seq}: no camera has both a calibration and a matte video")
    return cams


def _batches(frames, batch: int):
    """Lists of up to ``batch`` frames (``np.asarray`` of each) from the iterable ``frames``."""
    buf = []
    for frame in frames:
        buf.append(np.asarray(frame))
        if len(buf) == batch:
            yield buf
            buf = []
    if buf:
        yield buf


def _subject_volumes(m: torch.Tensor, arr: P.CameraArray, region: P.Grid, size: float, n: int,
                     cfg: P.PVHConfig, floor, margin) -> tuple[np.ndarray, np.ndarray]:
    """Mattes ``(B, C, H, W)`` -> ``(volumes (B, n, n, n) uint8, centers (B, 3))`` of the
    subject-centred grids (:func:`totalcap.estimator.pvh.place_grids`); 0 and NaN where a
    frame has no hull."""
    grids = P.place_grids(m, arr, region, size, n, cfg, floor, margin)
    ok = [i for i, g in enumerate(grids) if g is not None]
    out = np.zeros((len(m), n, n, n), np.uint8)
    cen = np.full((len(m), 3), np.nan)
    if ok:
        sub = m if len(ok) == len(grids) else m[ok]
        out[ok] = P.to_uint8(P.pvh(sub, arr, [grids[i] for i in ok], cfg))
        cen[ok] = [grids[i].center for i in ok]
    return out, cen


def sequence_volumes(seq, *, n: int = 30, size: float = 2.4, cameras: Sequence[str] | None = None,
                     cfg: P.PVHConfig = P.PVHConfig(), coarse_voxel: float = 0.15, floor: float | None = 0.0,
                     margin: float = GRID_MARGIN, batch: int = 32,
                     cache: P.PVHCache | None = None, device: str = "cpu",
                     progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Subject-centred PVH volumes of every frame of a loaded sequence.

    Args:
        seq: a ``totalcap.sim.formats.totalcapture.Sequence`` (``.cameras``, ``.matte_paths``).
        n, size: the cubic grid (voxels per edge, metres).
        cameras: names of the cameras to use (all when None): the 4/6/8 camera ablation.
        cfg, coarse_voxel: PVH settings and the voxel of the placement hull (metres).
        floor, margin: vertical placement (see :func:`totalcap.estimator.pvh.place_grids`).
        cache: a :class:`totalcap.estimator.pvh.PVHCache`; the key is the digest of the matte
            videos and ``calibration.cal`` plus every parameter above.
    Returns:
        ``volumes (T, n, n, n) uint8`` and ``centers (T, 3)`` metres (NaN rows where no
        hull was found; their volumes are 0).
    """
    from totalcap.sim.formats.totalcapture import iter_mattes

    cams = _matte_cameras(seq, cameras)
    key = None
    if cache is not None:
        digest = P.file_digest([seq.matte_paths[c.name] for c in cams])  # calibration: in the key below
        key = cache.key(digest, n=n, size=size, cameras=[c.name for c in cams], pvh=P.config_dict(cfg),
                        coarse_voxel=coarse_voxel, floor=floor, margin=margin,
                        frames=[int(getattr(seq, "offsets", {}).get("video", 0)), int(getattr(seq, "num_frames", -1))],
                        camera_params=[P.camera_signature(c) for c in cams])
        hit = cache.load(key)
        if hit is not None:
            return hit["volumes"], hit["centers"]
    vols, cens = [], []
    arr = region = None
    it = iter_mattes(seq, cams=[c.name for c in cams])
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"PVH {getattr(seq, 'subject', '')} {getattr(seq, 'seq', '')}", unit="frame")
    for frames in _batches(it, batch):
        m = torch.from_numpy(np.stack(frames)).to(device)
        if arr is None:
            cs = P.cameras_for_mattes(cams, m.shape[-1], m.shape[-2])
            arr = P.CameraArray(cs, device=device)
            region = P.capture_region(cs, coarse_voxel, cfg=cfg)
        out, cen = _subject_volumes(m, arr, region, size, n, cfg, floor, margin)
        vols.append(out)
        cens.append(cen)
    volumes = np.concatenate(vols) if vols else np.zeros((0, n, n, n), np.uint8)
    centers = np.concatenate(cens) if cens else np.zeros((0, 3))
    if cache is not None:
        cache.save(key, volumes, centers, [size] * 3, [n] * 3)
    return volumes, centers


def build_samples(root, subjects: Sequence[str] | None = None, sequences: Sequence[str] | None = None, *,
                  n: int = 30, size: float = 2.4, cameras: Sequence[str] | None = None,
                  cfg: P.PVHConfig = P.PVHConfig(), cache_dir=None, stride: int = 1, device: str = "cpu",
                  progress: bool = False) -> VolumeSamples:
    """(volume, target, grid) samples of a dataset root (TotalCapture layout), via the reader.

    ``subjects`` / ``sequences`` filter :func:`totalcap.sim.formats.totalcapture.discover` (all when
    None); every ``stride``-th frame is kept; frames without a hull or with NaN ground
    truth are dropped. Volumes are cached under ``cache_dir`` (default ``root/.pvh_cache``).
    """
    from totalcap.sim.formats.totalcapture import discover, load_sequence

    cache = P.PVHCache(Path(cache_dir) if cache_dir else Path(root) / ".pvh_cache")
    subj = None if subjects is None else {s.lower() for s in subjects}
    seqs = None if sequences is None else {s.lower() for s in sequences}
    V, Tg, C, K, Gw = [], [], [], [], []
    for ref in discover(root):
        if (subj is not None and ref.subject.lower() not in subj) or (seqs is not None and ref.seq.lower() not in seqs):
            continue
        seq = load_sequence(root, ref.subject, ref.seq)
        vols, cens = sequence_volumes(seq, n=n, size=size, cameras=cameras, cfg=cfg, cache=cache, device=device,
                                      progress=progress)
        T = min(len(vols), len(seq.gt_pos))
        idx = np.arange(0, T, stride)
        gt = np.asarray(seq.gt_pos[:T], float)
        keep = idx[np.isfinite(cens[idx]).all(1) & np.isfinite(gt[idx]).all((1, 2))]
        V.append(vols[keep])
        C.append(cens[keep])
        Gw.append(gt[keep])
        Tg.append((gt[keep] - cens[keep][:, None, :]) / size)
        K += [(ref.subject, ref.seq, int(i)) for i in keep]
    if not V:
        raise ValueError(f"build_samples: no sequence of {root} matches subjects={subjects} sequences={sequences}")
    return VolumeSamples(torch.from_numpy(np.concatenate(V)), torch.from_numpy(np.concatenate(Tg)).float(),
                         np.concatenate(C), float(size), K, np.concatenate(Gw))


# ---------------------------------------------------------------------------
# Streaming inference
# ---------------------------------------------------------------------------
class VisualEstimator:
    """Mattes -> PVH -> CNN -> 21 joints in world coordinates (metres, Z up), frame by frame.

    Args:
        model: a trained :class:`VolumetricPoseNet` (its ``n`` sets the grid).
        cams: the cameras of the mattes' channels, in order (any number, any rig).
        size: the grid's edge in metres (as in training).
        cfg: PVH settings (as in training); ``coarse_voxel`` the placement hull's voxel;
            ``floor``, ``margin``: vertical placement (see :func:`totalcap.estimator.pvh.place_grids`).
        device: where to compute.
        quantize: round the PVH to uint8 steps (1/255) before the CNN, as the training
            volumes are (:func:`sequence_volumes`, :class:`totalcap.estimator.pvh.PVHCache`): then a
            stream gives the batch run's numbers to float rounding (off: up to ~0.02 mm apart).
        views: symmetric views averaged (:class:`SymmetricViews`; 1 = the net alone).

    :meth:`step` keeps the last grid centre and computes the placement hull only in a
    window of the capture region around it (same lattice, so the same centre as the
    whole region whenever the hull lies inside the window; it falls back to the whole
    region when the hull touches the window's border or was lost).
    """

    def __init__(self, model: VolumetricPoseNet, cams: Sequence[Camera], size: float = 2.4,
                 cfg: P.PVHConfig = P.PVHConfig(), coarse_voxel: float = 0.15, window: float = 3.0,
                 floor: float | None = 0.0, margin: float = GRID_MARGIN, device: str = "cpu", quantize: bool = False,
                 views: int = 1):
        self.model = SymmetricViews(fuse_for_inference(model.to(device)), views)
        self.quantize = bool(quantize)
        self.n = model.config["n"]
        self.size, self.cfg, self.device = float(size), cfg, device
        self.cams = list(cams)
        self.window = float(window)
        self.floor, self.margin = floor, float(margin)
        self._arr = None
        self._region = None
        self._coarse_voxel = coarse_voxel
        self.last_center = None
        self.last_grid = None

    def _setup(self, W: int, H: int):
        if self._arr is None or (self._arr.width, self._arr.height) != (W, H):
            cs = P.cameras_for_mattes(self.cams, W, H)
            self._arr = P.CameraArray(cs, device=self.device)
            self._region = P.capture_region(cs, self._coarse_voxel, cfg=self.cfg)

    @torch.no_grad()
    def estimate(self, mattes: torch.Tensor | np.ndarray) -> np.ndarray:
        """``(B, C, H, W)`` mattes -> ``(B, 21, 3)`` joints, metres, world Z-up (NaN where no hull)."""
        m = torch.as_tensor(mattes).to(self.device)
        self._setup(m.shape[-1], m.shape[-2])
        grids = P.place_grids(m, self._arr, self._region, self.size, self.n, self.cfg, self.floor, self.margin)
        return self._joints(m, grids)

    def _joints(self, m, grids) -> np.ndarray:
        out = np.full((len(grids), self.model.config["n_joints"], 3), np.nan)
        ok = [i for i, g in enumerate(grids) if g is not None]
        if ok:
            sub = m if len(ok) == len(grids) else m[ok]
            vol = P.pvh(sub, self._arr, [grids[i] for i in ok], self.cfg)
            if self.quantize:
                vol = torch.round(vol.clamp_(0, 1).mul_(255)).to(torch.uint8)   # as P.to_uint8
            local = self.model(vol).double().cpu().numpy()
            out[ok] = local * self.size + np.array([grids[i].center for i in ok])[:, None, :]
        return out

    @torch.no_grad()
    def step(self, mattes: torch.Tensor | np.ndarray) -> np.ndarray:
        """One frame ``(C, H, W)`` -> ``(21, 3)`` joints, metres, world Z-up (NaN if no hull)."""
        m = torch.as_tensor(mattes).to(self.device)[None]
        self._setup(m.shape[-1], m.shape[-2])
        grid = None
        if self.last_center is not None:
            win = self._region.window(self.last_center, (self.window, self.window, np.inf))  # full height
            coarse = P.pvh(m, self._arr, win, replace(self.cfg, supersample=1),
                           footprint_at=self._region.center)  # as over the whole region
            occ = coarse[0] >= 0.5
            border = bool(occ[[0, -1]].any() or occ[:, [0, -1]].any())
            if occ.any() and not border:
                grid = P.grids_from_coarse(coarse, win, self.size, self.n, self.floor, self.margin)[0]
        if grid is None:
            grid = P.place_grids(m, self._arr, self._region, self.size, self.n, self.cfg, self.floor, self.margin)[0]
        self.last_center = None if grid is None else np.asarray(grid.center)
        self.last_grid = grid
        return self._joints(m, [grid])[0]
