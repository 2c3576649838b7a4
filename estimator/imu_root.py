"""The root when the cameras lose the subject: foot contact plus a learned root velocity.

The inertial branch knows the body's shape and orientation but not where it is; in
:func:`totalcap.estimator.model.run_sequence` its skeleton stands on the visual branch's root.
This module gives that root where the visual branch has no trustworthy estimate, from the
IMU skeleton alone, as IMU-only capture methods do:

1. **Which frames have no trustworthy visual estimate** (:func:`visual_trust`): no hull, or the
   body mostly out of the rig's views. The PVH keeps a voxel only where
   ``min_views`` cameras see it (:class:`totalcap.estimator.pvh.PVHConfig`), so a body
   part outside that volume is cut off the hull and the CNN's joints are drawn inwards.
   A joint is in view when it, and every point ``margin`` metres beside it horizontally
   (hands, head, feet reach past their joints), is seen by ``min_views`` cameras (in front of
   the camera, inside its image) (:func:`joints_in_view`). A frame with some joint out is
   *partly* out of view (reported); one whose root or half of whose joints are out is not
   trusted. The same test on the ground-truth joints is the oracle the flag is checked against.
2. **Foot contact** (:func:`contact_steps`): a stance foot stays on the floor, so the root
   moves by minus the displacement of the planted foot relative to the root. Each foot is
   a heel and a toe-tip point (:class:`totalcap.estimator.contact.FootModel`, rotated by the
   inertial foot orientation) or the ankle alone; the planted point is the lowest one,
   taken softly (weights ``exp(-(z - z_min) / soft)``), and the root step is minus the
   weighted sum of the points' own displacements (the weights of a frame times each
   point's motion, so that a change of the supporting point is no jump). The root's
   height puts that lowest point on the floor.
3. **Learned root velocity** (:class:`RootVelocityNet`): a small MLP over the last
   ``window`` frames of the root-relative joints in the heading frame (the current frame's
   hip line turned to face +X) predicts the root's horizontal velocity in that frame (m/s)
   and its height above the floor (m). Trained on ground-truth joint sequences
   (:func:`root_velocity_data`, :func:`fit_root_velocity`; ``totalcap train``'s ``root_vel``
   stage) and stored with the model (``TotalCaptureModel.root_vel``, optional).
4. **Combined** (:func:`root_steps`): per frame, the contact step where a foot is planted,
   the learned one otherwise; "planted" is "low" (the soft lowest point above) and "slow":
   under the learned velocity that point moves less than ``slow[0]`` m/s in the world (full
   weight), more than ``slow[1]`` (none), linearly in between. Without a learned model: the
   contact step alone.
5. **Back onto the cameras** (:func:`root_trajectory`): over a stretch without a trusted
   visual frame the root is integrated from the last trusted visual root (before the first
   one: backwards from it); when the cameras see the subject again the difference between
   the integrated and the visual root is blended out over ``blend`` frames (linearly, no
   jump); the height's offset at the start of a stretch likewise. With ``fit_steps`` the
   steps are first corrected by a scale and a turn about Z fitted to the cameras
   (:class:`StepFit`): the contact steps of a real IMU skeleton are off by a few per cent in
   length (its leg and foot orientations are), which over a few seconds out of view is the
   largest error.

Causal: each frame's estimate uses that frame and earlier ones only (except before the first
trusted visual frame, whose root comes from that frame). Units and frames: metres, seconds,
Z-up internal world, rotation matrices on column vectors; joints ``(T, 21, 3)`` in
:data:`totalcap.sim.core.topology.TC_JOINTS` order.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from totalcap.sim.core.topology import TC_JOINTS

HIPS = TC_JOINTS.index("Hips")
_LHIP, _RHIP = TC_JOINTS.index("LeftUpLeg"), TC_JOINTS.index("RightUpLeg")
_FEET = (TC_JOINTS.index("LeftFoot"), TC_JOINTS.index("RightFoot"))


# ---------------------------------------------------------------------------
# 1. Is the subject in the views?
# ---------------------------------------------------------------------------
def views_seeing(points: np.ndarray, cams, margin_px: float = 0.0) -> np.ndarray:
    """How many of ``cams`` see each point: ``points (..., 3)`` metres -> ``(...)`` int (in front of
    the camera and inside its image, ``margin_px`` pixels in from the border). NaN points: 0."""
    p = np.asarray(points, float)
    flat = p.reshape(-1, 3)
    n = np.zeros(len(flat), int)
    for c in cams:
        with np.errstate(invalid="ignore"):
            uv, depth = c.project(flat)
            n += ((depth > 0) & (uv[:, 0] >= margin_px - 0.5) & (uv[:, 0] < c.width - 0.5 - margin_px)
                  & (uv[:, 1] >= margin_px - 0.5) & (uv[:, 1] < c.height - 0.5 - margin_px))
    return n.reshape(p.shape[:-1])


def joints_in_view(joints: np.ndarray, cams, need: int, margin: float = 0.1) -> np.ndarray:
    """``(T, J)`` bool: the joint of ``joints (T, J, 3)``, and the points ``margin`` metres beside it
    along ±X and ±Y, are seen by at least ``need`` of ``cams``. A non-finite joint is not in view."""
    j = np.asarray(joints, float)
    offs = np.array([[0, 0, 0], [margin, 0, 0], [-margin, 0, 0], [0, margin, 0], [0, -margin, 0]], float)
    ok = views_seeing(j[:, :, None, :] + offs, cams) >= need                # (T, J, 5)
    return ok.all(axis=2) & np.isfinite(j).all(axis=2)


def in_view(joints: np.ndarray, cams, need: int, margin: float = 0.1) -> np.ndarray:
    """``(T,)`` bool: the whole body in view, every joint (:func:`joints_in_view`)."""
    return joints_in_view(joints, cams, need, margin).all(axis=1)


def visual_trust(joints: np.ndarray, cams, need: int, margin: float = 0.1,
                 fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """``(trusted (T,), partly (T,))`` for the visual estimate ``joints (T, J, 3)`` (NaN: no hull).

    ``partly``: some joint out of view (the hull is cut there). ``trusted``: a hull, with the root
    and at least ``fraction`` of the joints in view. The CNN's joints of a cut hull are drawn
    inwards, so on them only a body mostly gone shows (``fraction`` 0.5); the IMU skeleton placed
    at the visual root keeps its limbs and shows a cut body (:func:`totalcap.estimator.model.run_sequence`
    tests both, ``EstimatorConfig.imu_view_fraction``)."""
    inside = joints_in_view(joints, cams, need, margin)
    hull = np.isfinite(np.asarray(joints, float)).all(axis=(1, 2))
    partly = hull & ~inside.all(axis=1)
    trusted = hull & inside[:, HIPS] & (inside.mean(axis=1) >= fraction - 1e-9)
    return trusted, partly


ANCHORS = ("hips", "joints")
"""How the IMU skeleton is laid on a visual estimate (:func:`visual_anchor`)."""


def visual_anchor(vis: np.ndarray, rel: np.ndarray, how: str = "joints") -> np.ndarray:
    """Where the IMU skeleton's root goes on frames with a visual estimate: ``(T, 3)`` metres.

    ``vis (T, 21, 3)``: the visual joints (NaN: none); ``rel (T, 21, 3)``: the IMU skeleton about
    its root. ``'hips'``: the visual Hips. ``'joints'``: the translation that lays the IMU
    skeleton onto all 21 visual joints in least squares (the mean of ``vis - rel`` over the
    joints); the CNN places the body as a whole better than its one Hips joint, and the IMU
    skeleton's shape is the better of the two. The visual Hips where ``rel`` is not finite."""
    if how not in ANCHORS:
        raise ValueError(f"imu_anchor must be one of {ANCHORS}, got {how!r}")
    hips = np.asarray(vis, float)[:, HIPS]
    if how == "hips":
        return hips
    with np.errstate(invalid="ignore"):
        a = np.mean(np.asarray(vis, float) - np.asarray(rel, float), axis=1)
    bad = ~np.isfinite(a).all(axis=-1)
    a[bad] = hips[bad]
    return a


def frame_ranges(mask: np.ndarray) -> list[list[int]]:
    """``[[first, last], ...]`` (inclusive) of the runs of True in ``mask (T,)``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(int))
    starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1
    return [[int(a), int(b)] for a, b in zip(starts, ends)]


# ---------------------------------------------------------------------------
# 2. Foot contact
# ---------------------------------------------------------------------------
def foot_points(rel: np.ndarray, foot_rot: np.ndarray | None = None, foot=None) -> np.ndarray:
    """The feet's contact points relative to the root, world orientation: ``(T, P, 3)``.

    ``rel (T, 21, 3)`` root-relative joints; with ``foot_rot (T, 2, 3, 3)`` (the LeftFoot and
    RightFoot bone rotations, rest = identity) and ``foot`` (:class:`~totalcap.estimator.contact.FootModel`)
    the toe tip and heel of each foot (P = 4), else the two ankles (P = 2)."""
    ankles = np.asarray(rel, float)[:, list(_FEET)]                             # (T, 2, 3)
    if foot_rot is None or foot is None:
        return ankles
    pts = ankles[:, :, None, :] + np.einsum("tfij,pj->tfpi", np.asarray(foot_rot, float), foot.points())
    return pts.reshape(len(ankles), -1, 3)


def contact_steps(points: np.ndarray, soft: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Foot-contact dead reckoning from the contact points ``points (T, P, 3)`` (root-relative).

    Returns ``(step (T, 2), height (T,), weights (T, P))``: the root's horizontal displacement
    from frame t-1 to t (minus the planted points' own displacement, weighted by frame t's
    weights; 0 at t = 0 and where a point is not finite), the root's height above the floor
    when the lowest point stands on it (``-Σ w z``), and the soft-lowest weights."""
    p = np.asarray(points, float)
    z = p[..., 2]
    zmin = np.nanmin(np.where(np.isfinite(z), z, np.inf), axis=1, keepdims=True)
    w = np.exp(-(z - zmin) / soft)
    w = np.where(np.isfinite(w), w, 0.0)
    w = w / np.maximum(w.sum(1, keepdims=True), 1e-12)
    dp = np.zeros_like(p[..., :2])
    dp[1:] = p[1:, :, :2] - p[:-1, :, :2]
    dp = np.where(np.isfinite(dp), dp, 0.0)
    step = -(w[..., None] * dp).sum(1)
    height = -(w * np.where(np.isfinite(z), z, 0.0)).sum(1)
    height = np.where(np.isfinite(zmin[:, 0]), height, np.nan)
    return step, height, w


# ---------------------------------------------------------------------------
# 3. Learned root velocity
# ---------------------------------------------------------------------------
@dataclass
class RootVelocityConfig:
    """Architecture of :class:`RootVelocityNet` (saved with the model).

    Attributes:
        joints: joints per frame (21).
        window: frames seen, the current one included (causal).
        hidden: width of the two hidden layers.
        fps: the frame rate the velocities were learned at (frames per second).
    """

    joints: int = 21
    window: int = 10
    hidden: int = 128
    fps: float = 60.0


class RootVelocityNet(nn.Module):
    """``forward(x (B, window, J, 3)) -> (B, 3)``: the root's horizontal velocity in the heading
    frame (m/s, x forward, y left) and its height above the floor (m), from root-relative joints
    in the current frame's heading frame (:func:`heading_windows`)."""

    def __init__(self, cfg: RootVelocityConfig = RootVelocityConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.window * cfg.joints * 3
        self.net = nn.Sequential(nn.Linear(d, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, cfg.hidden), nn.ReLU(),
                                 nn.Linear(cfg.hidden, 3))
        nn.init.zeros_(self.net[-1].weight)
        with torch.no_grad():
            self.net[-1].bias.copy_(torch.tensor([0.0, 0.0, 0.9]))     # standing still, hips 0.9 m up

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.reshape(x.shape[0], -1))

    def config_dict(self) -> dict:
        return asdict(self.cfg)


def heading_yaw(joints: np.ndarray) -> np.ndarray:
    """``(T,)`` radians about Z: the direction ``left × up`` of each frame's hip line (LeftUpLeg − RightUpLeg)."""
    j = np.asarray(joints, float)
    left = j[:, _LHIP] - j[:, _RHIP]
    return np.arctan2(-left[:, 0], left[:, 1])          # forward = left × z = (left_y, -left_x)


def _rotz(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(np.shape(yaw) + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def heading_windows(joints: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Causal windows of root-relative joints in the current frame's heading frame:
    ``(x (T, window, J, 3), yaw (T,))``. Frame t's window is frames ``t-window+1 .. t`` (the first
    frame repeated before the start), each relative to its own root and turned by ``-yaw[t]``."""
    j = np.asarray(joints, float)
    rel = j - j[:, HIPS:HIPS + 1]
    yaw = heading_yaw(j)
    T = len(j)
    idx = np.clip(np.arange(T)[:, None] + np.arange(window)[None, :] - (window - 1), 0, None)
    R = _rotz(-yaw)                                                       # world -> heading
    x = np.einsum("tij,twkj->twki", R, rel[idx])
    return x, yaw


def root_velocity_data(sequences, window: int, fps: float, floor_z: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Training pairs from ground-truth joint sequences ``[(T, 21, 3) metres, ...]``:
    ``X (N, window, 21, 3)`` (:func:`heading_windows`) and ``Y (N, 3)``: the root's backward-difference
    velocity in the heading frame (m/s) and its height above ``floor_z``. Frames with a non-finite
    joint in the window or the target are left out."""
    X, Y = [], []
    for seq in sequences:
        j = np.asarray(seq, float)
        if len(j) < 2:
            continue
        x, yaw = heading_windows(j, window)
        root = j[:, HIPS]
        v = np.zeros_like(root)
        v[1:] = (root[1:] - root[:-1]) * fps
        v = np.einsum("tij,tj->ti", _rotz(-yaw), v)
        y = np.concatenate([v[:, :2], root[:, 2:] - floor_z], 1)
        ok = np.isfinite(x).all(axis=(1, 2, 3)) & np.isfinite(y).all(1)
        ok[0] = False                                                     # no velocity at the first frame
        X.append(x[ok])
        Y.append(y[ok])
    if not X or not sum(len(x) for x in X):
        return torch.zeros(0, window, len(TC_JOINTS), 3), torch.zeros(0, 3)
    return (torch.as_tensor(np.concatenate(X), dtype=torch.float32),
            torch.as_tensor(np.concatenate(Y), dtype=torch.float32))


def root_velocity_loss(net: nn.Module, X: torch.Tensor, Y: torch.Tensor, gen: torch.Generator,
                       noise: float = 0.01) -> torch.Tensor:
    """MSE of :class:`RootVelocityNet` on a batch, the inputs jittered by ``noise`` metres (Gaussian,
    from ``gen``: the IMU skeleton is not the ground truth's)."""
    jitter = torch.randn(X.shape, generator=gen, dtype=X.dtype).to(X.device) * noise
    return torch.nn.functional.mse_loss(net(X + jitter), Y)


def fit_root_velocity(sequences, cfg: RootVelocityConfig = RootVelocityConfig(), *, epochs: int = 20,
                      batch: int = 256, lr: float = 1e-3, seed: int = 0, floor_z: float = 0.0) -> RootVelocityNet:
    """Train a :class:`RootVelocityNet` on ground-truth joint sequences (see :func:`root_velocity_data`),
    Adam with a cosine schedule, every draw from ``seed``. For the trainer's resumable stage see
    ``totalcap.estimator.train``; this is the same loss in one call."""
    X, Y = root_velocity_data(sequences, cfg.window, cfg.fps, floor_z)
    if not len(X):
        raise ValueError("no training frames (sequences too short or not finite)")
    gen = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = RootVelocityNet(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    for _ in range(epochs):
        perm = torch.randperm(len(X), generator=gen)
        for b in range(0, len(X), batch):
            idx = perm[b:b + batch]
            loss = root_velocity_loss(net, X[idx], Y[idx], gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        sched.step()
    return net.eval()


@torch.no_grad()
def predict_root_motion(net: RootVelocityNet, joints: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(step (T, 2), height (T,))``: the learned root displacement per frame (world, metres; the
    velocity over ``fps``) and height above the floor, from ``joints (T, 21, 3)`` (any root: only
    the root-relative pose is used). NaN where a window is not finite."""
    x, yaw = heading_windows(joints, net.cfg.window)
    ok = np.isfinite(x).all(axis=(1, 2, 3))
    out = np.full((len(x), 3), np.nan)
    if ok.any():
        out[ok] = net.eval()(torch.as_tensor(x[ok], dtype=torch.float32)).double().numpy()
    v = np.concatenate([out[:, :2], np.zeros((len(out), 1))], 1)
    v = np.einsum("tij,tj->ti", _rotz(yaw), v)[:, :2]
    return v / fps, out[:, 2]


# ---------------------------------------------------------------------------
# 4. Contact and learned velocity together
# ---------------------------------------------------------------------------
def root_steps(rel: np.ndarray, fps: float, *, foot_rot=None, foot=None, net: RootVelocityNet | None = None,
               soft: float = 0.01, slow: tuple = (0.3, 0.6)) -> dict:
    """The root's per-frame horizontal step and height from the IMU skeleton (module docstring, 4).

    ``rel (T, 21, 3)``: joints relative to their root (world orientation). Returns a dict of
    ``step (T, 2)`` metres, ``height (T,)`` metres above the floor, ``contact (T,)`` the weight of
    the contact estimate (1 without ``net``)."""
    pts = foot_points(rel, foot_rot, foot)
    step_c, h_c, w = contact_steps(pts, soft)
    if net is None:
        return {"step": step_c, "height": h_c, "contact": np.ones(len(rel))}
    step_l, h_l = predict_root_motion(net, rel, fps)
    # the planted point's world velocity if the learned root velocity were right
    dp = np.zeros_like(pts[..., :2])
    dp[1:] = pts[1:, :, :2] - pts[:-1, :, :2]
    u = np.linalg.norm(step_l + (w[..., None] * np.nan_to_num(dp)).sum(1), axis=1) * fps
    c = np.clip((slow[1] - u) / max(slow[1] - slow[0], 1e-9), 0.0, 1.0)
    c = np.where(np.isfinite(u), c, 1.0)
    step = np.where(np.isfinite(step_l), c[:, None] * step_c + (1 - c[:, None]) * step_l, step_c)
    height = np.where(np.isfinite(h_l), c * h_c + (1 - c) * h_l, h_c)
    return {"step": step, "height": height, "contact": c}


# ---------------------------------------------------------------------------
# 5. The trajectory: integrated without vision, blended back onto it
# ---------------------------------------------------------------------------
class StepFit:
    """The scale and turn that map the IMU root steps onto the cameras' root, fitted causally.

    Over runs of trusted frames the IMU steps and the visual root's displacements are summed in
    chunks of ``chunk`` frames (a chunk's sums are far less noisy than one frame's, whose noise
    would bias a least-squares fit towards 0); each closed chunk adds to exponentially forgotten
    (``memory`` frames) sums, and the factor is the complex least-squares ``c = Σ conj(z_imu) z_vis /
    Σ |z_imu|²`` (``z = x + i y``: ``|c|`` the scale, ``arg c`` the turn). It is 1 until the chunks
    hold ``min_path`` metres of IMU path, and clipped to ``scale`` and ``±max_turn`` radians."""

    def __init__(self, chunk: int = 30, memory: float = 600.0, min_path: float = 1.0,
                 scale: tuple = (0.7, 1.3), max_turn: float = 0.26):
        self.chunk, self.min_path, self.scale, self.max_turn = int(chunk), float(min_path), scale, float(max_turn)
        self.lam = float(np.exp(-self.chunk / float(memory)))
        self.s_ii = self.path = 0.0
        self.s_iv = 0j
        self.break_chunk()

    def break_chunk(self) -> None:
        """Drop the open chunk (the run of trusted frames ended)."""
        self._zi, self._zv, self._n = 0j, 0j, 0

    def update(self, step: np.ndarray, moved: np.ndarray) -> None:
        """Add one trusted frame: the IMU ``step (2,)`` and the visual root's displacement ``moved (2,)``
        from the frame before (also trusted)."""
        if not (np.isfinite(step).all() and np.isfinite(moved).all()):
            self.break_chunk()
            return
        self._zi += complex(step[0], step[1])
        self._zv += complex(moved[0], moved[1])
        self._n += 1
        if self._n == self.chunk:
            self.s_ii = self.lam * self.s_ii + abs(self._zi) ** 2
            self.s_iv = self.lam * self.s_iv + np.conj(self._zi) * self._zv
            self.path = self.lam * self.path + abs(self._zi)
            self.break_chunk()

    def factor(self) -> complex:
        """The current correction ``c`` (1 before ``min_path`` metres were seen)."""
        if self.path < self.min_path or self.s_ii <= 0:
            return 1.0 + 0j
        c = self.s_iv / self.s_ii
        return float(np.clip(abs(c), *self.scale)) * np.exp(1j * float(np.clip(np.angle(c), -self.max_turn,
                                                                                  self.max_turn)))

    @staticmethod
    def apply(c: complex, step: np.ndarray) -> np.ndarray:
        """``step (..., 2)`` scaled and turned by ``c``."""
        z = c * (step[..., 0] + 1j * step[..., 1])
        return np.stack([z.real, z.imag], -1)


def root_trajectory(anchor: np.ndarray, trusted: np.ndarray, step: np.ndarray, height: np.ndarray,
                    floor_z: float = 0.0, blend: int = 30, close: bool = False,
                    fit_steps: bool = False) -> np.ndarray:
    """The root ``(T, 3)``: ``anchor`` (the visual root) on ``trusted`` frames, the IMU root elsewhere
    (module docstring, 5).

    Args:
        anchor: ``(T, 3)`` metres, the visual branch's root (used where ``trusted``).
        trusted: ``(T,)`` bool; at least one True.
        step: ``(T, 2)`` the root's horizontal displacement from frame t-1 to t (metres).
        height: ``(T,)`` the root's height above the floor from the IMUs (NaN: hold the last).
        blend: frames over which the offset to the visual root is blended out (0: a jump).
        close: not causal: the offset found when the cameras see the subject again is spread over
            the stretch without vision instead (linearly, none at its start, all at its end), and
            nothing is blended after it (a batch run, which knows where the stretch ends).
        fit_steps: correct the steps of each stretch by the :class:`StepFit` of the trusted
            frames before it (causal; before the first trusted frame: uncorrected).
    """
    anchor = np.asarray(anchor, float)
    ok = np.asarray(trusted, bool)
    T = len(ok)
    step = np.where(np.isfinite(step), step, 0.0)
    if fit_steps:
        step = _fitted_steps(anchor, ok, step)
    h = np.asarray(height, float) + floor_z
    if not np.isfinite(h).all():
        h = _fill_nan(h)
    out = np.array(anchor, float, copy=True)
    first = int(np.argmax(ok))
    # before the first trusted frame: backwards from it, the height offset held
    for t in range(first - 1, -1, -1):
        out[t, :2] = out[t + 1, :2] - step[t + 1]
    out[:first, 2] = h[:first] + (anchor[first, 2] - h[first])
    t = first
    while t < T:
        if ok[t]:
            t += 1
            continue
        a = t                                            # a stretch without vision: a .. b-1
        b = a + int(np.argmax(ok[a:])) if ok[a:].any() else T
        dz0 = out[a - 1, 2] - h[a - 1]
        for k in range(a, b):
            out[k, :2] = out[k - 1, :2] + step[k]
            fade = max(0.0, 1.0 - (k - a + 1) / (blend + 1)) if blend > 0 else 0.0
            out[k, 2] = h[k] + dz0 * fade
        if b < T:                                        # the cameras see the subject again
            pred = np.concatenate([out[b - 1, :2] + step[b], [out[b - 1, 2] + h[b] - h[b - 1]]])
            off = pred - anchor[b]
            if close:
                out[a:b] -= off * (np.arange(1, b - a + 1) / (b - a + 1))[:, None]
                t = b
                continue
            for k in range(b, min(T, b + blend)):
                if not ok[k]:
                    break
                out[k] = anchor[k] + off * (1.0 - (k - b + 1) / (blend + 1))
        t = b
    return out


class LiveRoot:
    """:func:`root_steps` and :func:`root_trajectory` (``close=False``) one frame at a time, for a
    capture running now (:class:`totalcap.estimator.streaming.LiveEstimator`).

    :meth:`step` takes a frame's root-relative IMU joints, its foot bone rotations and the visual
    root when that frame's visual estimate is trusted, and returns the root. From the first trusted
    frame on it equals the batch functions' root to float rounding (tested); before it there is no
    root (None: the batch run integrates backwards from that frame, which a live system cannot).

    Args:
        fps: frames per second.
        net: the learned root velocity (None: foot contact alone).
        foot: :class:`~totalcap.estimator.contact.FootModel` (None: the ankles alone).
        floor_z: the floor's height in the world (metres).
        blend: frames over which the offset to the visual root is blended out.
        fit_steps: correct the steps by a :class:`StepFit` to the cameras (:func:`root_trajectory`).
    """

    def __init__(self, fps: float, net: RootVelocityNet | None = None, foot=None, floor_z: float = 0.0,
                 blend: int = 30, soft: float = 0.01, slow: tuple = (0.3, 0.6), fit_steps: bool = False):
        self.fps, self.net, self.foot = float(fps), net, foot
        self.floor_z, self.blend, self.soft, self.slow = float(floor_z), int(blend), soft, slow
        self.fit_steps = bool(fit_steps)
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new recording)."""
        self._pts = None          # the previous frame's contact points (P, 3)
        self._window: list = []   # the last ``net.cfg.window`` root-relative poses
        self._h_prev = np.nan     # the previous frame's IMU height (floor_z added, held over NaN)
        self._out = None          # the previous frame's root (3,)
        self._dz0 = 0.0           # height offset at the start of the current stretch without vision
        self._k = 0               # frames into that stretch (0: the last frame was trusted)
        self._off = None          # the offset being blended out after vision came back
        self._since = 0           # frames since then
        self._fit = StepFit() if self.fit_steps else None
        self._c = 1.0 + 0j        # the step correction of the current stretch
        self._prev_anchor = None  # the previous frame's visual root, when it was trusted

    def _fitted(self, step: np.ndarray, anchor: np.ndarray | None) -> np.ndarray:
        """``step`` corrected as :func:`root_trajectory` with ``fit_steps`` does; the fit updated on
        consecutive trusted frames."""
        if self._fit is None:
            return step
        prev, self._prev_anchor = self._prev_anchor, anchor
        if anchor is not None and prev is not None:
            self._fit.update(step, anchor[:2] - prev[:2])
            return step
        if anchor is None and prev is not None:
            self._c = self._fit.factor()
        self._fit.break_chunk()
        return StepFit.apply(self._c, step)

    def _motion(self, rel: np.ndarray, foot_rot) -> tuple[np.ndarray, float]:
        """This frame's root step (2,) and height above the floor, as :func:`root_steps` gives them."""
        fr = None if foot_rot is None or self.foot is None else np.asarray(foot_rot, float)[None]
        pts = foot_points(rel[None], fr, self.foot)[0]
        prev = pts if self._pts is None else self._pts
        self._pts = pts
        both = np.stack([prev, pts])
        step_c, h_c, w = contact_steps(both, self.soft)
        step_c, h_c, w = step_c[1], h_c[1], w[1]
        if self.net is None:
            return step_c, float(h_c)
        win = self.net.cfg.window
        self._window = (self._window or [rel] * (win - 1))[-(win - 1):] + [rel]
        step_l, h_l = predict_root_motion(self.net, np.stack(self._window), self.fps)
        step_l, h_l = step_l[-1], h_l[-1]
        dp = np.nan_to_num(pts[:, :2] - prev[:, :2])
        u = np.linalg.norm(step_l + (w[:, None] * dp).sum(0)) * self.fps
        c = float(np.clip((self.slow[1] - u) / max(self.slow[1] - self.slow[0], 1e-9), 0.0, 1.0)) \
            if np.isfinite(u) else 1.0
        step = c * step_c + (1 - c) * step_l if np.isfinite(step_l).all() else step_c
        height = c * h_c + (1 - c) * h_l if np.isfinite(h_l) else h_c
        return step, float(height)

    def step(self, rel: np.ndarray, foot_rot=None, visual_root: np.ndarray | None = None) -> np.ndarray | None:
        """The root ``(3,)`` metres for this frame, or None before the first trusted visual frame.

        ``rel (21, 3)``: the IMU skeleton's joints relative to its root (NaN: no IMU pose: the
        root keeps its last height and does not move); ``foot_rot (2, 3, 3)``: the LeftFoot and
        RightFoot bone rotations; ``visual_root (3,)``: the visual root, given only on frames whose
        visual estimate is trusted."""
        step, h = self._motion(np.asarray(rel, float), foot_rot)
        step = np.where(np.isfinite(step), step, 0.0)
        anchor = None if visual_root is None else np.asarray(visual_root, float).reshape(3)
        step = self._fitted(step, anchor)
        h = h + self.floor_z if np.isfinite(h) else self._h_prev
        h_prev, self._h_prev = self._h_prev, h
        if anchor is not None:
            if self._out is not None and self._k > 0:            # the cameras see the subject again
                dz = h - h_prev if np.isfinite(h) and np.isfinite(h_prev) else 0.0
                pred = np.concatenate([self._out[:2] + step, [self._out[2] + dz]])
                self._off, self._since = pred - anchor, 0
            self._k = 0
            out = anchor
            if self._off is not None:
                self._since += 1
                if self._since <= self.blend:
                    out = anchor + self._off * (1.0 - self._since / (self.blend + 1))
                else:
                    self._off = None
        elif self._out is None:
            return None
        else:
            if self._k == 0:
                self._dz0 = self._out[2] - h_prev if np.isfinite(h_prev) else 0.0
                self._off = None
            self._k += 1
            fade = max(0.0, 1.0 - self._k / (self.blend + 1)) if self.blend > 0 else 0.0
            z = h + self._dz0 * fade if np.isfinite(h) else self._out[2]
            out = np.concatenate([self._out[:2] + step, [z]])
        self._out = np.array(out, float)
        return self._out.copy()


def _fitted_steps(anchor: np.ndarray, ok: np.ndarray, step: np.ndarray) -> np.ndarray:
    """``step`` with the frames of each stretch without trusted vision (and the first trusted frame
    after it, whose step ends the stretch) corrected by the :class:`StepFit` of the trusted frames
    before the stretch; the other trusted frames' steps unchanged (the root is the visual one there)."""
    fit, out = StepFit(), np.array(step, float, copy=True)
    c = 1.0 + 0j
    for t in range(1, len(ok)):
        if ok[t] and ok[t - 1]:
            fit.update(step[t], anchor[t, :2] - anchor[t - 1, :2])
            continue
        if not ok[t] and ok[t - 1]:
            c = fit.factor()                       # frozen over the stretch, and its return frame's step
        out[t] = StepFit.apply(c, step[t])
        fit.break_chunk()
    return out


def _fill_nan(x: np.ndarray) -> np.ndarray:
    """NaN entries of ``x (T,)`` held from the last finite one (the first finite one before it; 0 if none)."""
    ok = np.isfinite(x)
    if not ok.any():
        return np.zeros_like(x)
    idx = np.where(ok, np.arange(len(x)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.argmax(ok))
    return x[idx]


__all__ = ["views_seeing", "joints_in_view", "in_view", "visual_trust", "frame_ranges", "foot_points", "contact_steps",
           "RootVelocityConfig", "RootVelocityNet", "heading_yaw", "heading_windows", "root_velocity_data", "root_velocity_loss",
           "fit_root_velocity", "predict_root_motion", "root_steps", "root_trajectory", "LiveRoot", "StepFit"]
