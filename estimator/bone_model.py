"""Bones without sensors, learned: a small network from the 13 sensored bones to the others.

The inertial branch knows the global rotation (internal frame: Z up, facing +X at rest,
rest = identity; quaternions **w x y z**, matrices on column vectors) of the 13 bones that
carry a sensor (:data:`SENSOR_BONES`, in :data:`totalcap.sim.core.topology.TC_SENSORS` order).
The others, :data:`FREE_BONES` (Spine, Spine1, Spine2, Neck, the shoulders and the hands),
follow fixed rules (:func:`totalcap.estimator.inertial.global_rotations`: slerp along the
spine and the neck, the parent's rotation otherwise). :class:`BoneModel` corrects those rules::

    G_free = G_rule · Δ(x),   x = 6D(Hᵀ G_s) for the 13 sensored bones s

``H = R_z(ψ)`` is the pelvis heading (ψ the yaw of the pelvis's forward axis, :func:`heading`),
so the input, and with it the correction ``Δ`` in each rule bone's own frame, does not depend
on where the subject faces. ``6D`` is the first two columns of a rotation matrix (Zhou et al.,
"On the continuity of rotation representations", CVPR 2019); ``Δ`` comes from six numbers per
free bone by Gram–Schmidt (:func:`rotation_from_6d`), offset so that a zero output is the
identity. The last layer starts at zero: an untrained model gives the rules exactly.

Training (:func:`fit`) takes arrays only: ground-truth global rotations ``(N, 21, 4)`` in
:data:`totalcap.sim.core.topology.TC_JOINTS` order (``scripts/train_bone_model.py`` makes them
from motion capture retargeted onto several bodies). Augmentations: the left/right mirror image
of every frame (:func:`mirror_rotations`), a random heading per frame (:func:`random_heading`,
a check of the invariance more than new data), and sensor noise: each input bone is turned by a
random small rotation (``noise_deg`` RMS angle) before the rules and the features are computed,
as calibrated IMUs are a few degrees off; the targets stay exact.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS, tc_skeleton

SENSOR_BONES: tuple[str, ...] = tuple(SENSOR_BONE[s] for s in TC_SENSORS)
"""The 13 bones with a sensor, in :data:`~totalcap.sim.core.topology.TC_SENSORS` order."""

FREE_BONES: tuple[str, ...] = tuple(j for j in TC_JOINTS if j not in SENSOR_BONES)
"""The Vicon bones without a sensor, in TC_JOINTS order (Spine, Spine1, Spine2, Neck, shoulders, hands)."""

FORMAT = "totalcap-bones-1"
_EYE6 = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])      # 6D of the identity (columns 1 and 2)
_MIRROR_Q = np.array([1.0, -1.0, 1.0, -1.0])            # q of M R M, M = diag(1, -1, 1): (w, -x, y, -z)


def mirror_name(name: str) -> str:
    """'LeftArm' <-> 'RightArm'; names without a side are kept."""
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if name.startswith(a):
            return b + name[len(a):]
    return name


def mirror_rotations(q: np.ndarray, names: tuple[str, ...] = TC_JOINTS) -> np.ndarray:
    """The left/right mirror image (across the X–Z plane, left = +Y) of global rotations
    ``q (..., J, 4)`` w x y z of the joints ``names``: ``M R M`` with ``M = diag(1, -1, 1)``, each
    joint taking its mirror joint's rotation. For a skeleton whose rest offsets are mirror-symmetric
    (the default T-pose) its forward kinematics gives the mirrored joint positions."""
    q = np.asarray(q, float)
    idx = [names.index(mirror_name(n)) for n in names]
    return q[..., idx, :] * _MIRROR_Q


def heading(pelvis_q: np.ndarray) -> np.ndarray:
    """Yaw ψ (radians about Z) of the pelvis's forward axis (its X axis, facing +X at rest)
    ``(...,)`` from ``pelvis_q (..., 4)`` w x y z; the X axis pointing straight up or down
    falls back to the horizontal part of the pelvis's −Z axis (lying on the back: head first)."""
    R = cv.quat_to_mat(np.asarray(pelvis_q, float))
    fx, fy = R[..., 0, 0], R[..., 1, 0]
    small = np.hypot(fx, fy) < 1e-6
    fx = np.where(small, -R[..., 0, 2], fx)
    fy = np.where(small, -R[..., 1, 2], fy)
    return np.arctan2(fy, fx)


def _qz(psi: np.ndarray) -> np.ndarray:
    psi = np.asarray(psi, float)
    z = np.zeros_like(psi)
    return np.stack([np.cos(psi / 2), z, z, np.sin(psi / 2)], -1)


def features(sensor_q: np.ndarray) -> np.ndarray:
    """Network input ``(N, 13·6)`` float32: the 6D (first two matrix columns) of each sensored
    bone's rotation ``sensor_q (N, 13, 4)`` (w x y z, :data:`SENSOR_BONES` order) in the pelvis
    heading frame ``R_z(-ψ) · G``."""
    q = np.asarray(sensor_q, float)
    h = cv.quat_conj(_qz(heading(q[:, SENSOR_BONES.index("Hips")])))
    R = cv.quat_to_mat(cv.quat_mul(h[:, None], q))                       # (N, 13, 3, 3)
    six = np.concatenate([R[..., :, 0], R[..., :, 1]], -1)               # (N, 13, 6)
    return six.reshape(len(q), -1).astype(np.float32)


def rotation_from_6d(d: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` (two columns) -> rotation matrices ``(..., 3, 3)`` by Gram–Schmidt."""
    a1, a2 = d[..., :3], d[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.stack([b1, b2, torch.cross(b1, b2, dim=-1)], -1)


def rule_rotations(sensor_q: np.ndarray, free: tuple[str, ...] = FREE_BONES) -> np.ndarray:
    """The rules' global rotations ``(N, F, 4)`` of the bones ``free`` from the sensored ones
    ``(N, 13, 4)`` (:func:`totalcap.estimator.inertial.global_rotations` on the 21 Vicon joints:
    the rules depend on the joint tree only, not on the bone lengths)."""
    from totalcap.estimator.inertial import global_rotations

    skel = tc_skeleton()
    q = np.asarray(sensor_q, float)
    G = global_rotations({b: q[:, i] for i, b in enumerate(SENSOR_BONES)}, skel)
    return G[:, [skel.index(b) for b in free]]


@dataclass
class BoneModelConfig:
    """The network's shape. ``sensor_bones`` / ``free_bones``: the input and output bones (names);
    ``hidden``: widths of the hidden layers (SiLU)."""

    sensor_bones: tuple = SENSOR_BONES
    free_bones: tuple = FREE_BONES
    hidden: tuple = (256, 256)


class BoneModel(nn.Module):
    """``forward(x (B, 13·6)) -> Δ (B, F, 3, 3)``: the correction of each free bone's rule rotation
    (see the module docstring); :meth:`refine` applies it to quaternions. ``meta``: provenance
    (training sources and their licences, held-out errors), saved with the weights."""

    def __init__(self, cfg: BoneModelConfig = BoneModelConfig(), meta: dict | None = None):
        super().__init__()
        self.cfg = cfg
        self.meta = dict(meta or {})
        widths = [6 * len(cfg.sensor_bones), *cfg.hidden]
        layers: list = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b), nn.SiLU()]
        self.net = nn.Sequential(*layers)
        self.out = nn.Linear(widths[-1], 6 * len(cfg.free_bones))
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)                  # starts as the rules
        self.register_buffer("eye6", torch.tensor(_EYE6, dtype=torch.float32), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = self.out(self.net(x)).reshape(len(x), len(self.cfg.free_bones), 6) + self.eye6
        return rotation_from_6d(d)

    @torch.no_grad()
    def refine(self, sensor_q: np.ndarray, rule_q: np.ndarray) -> np.ndarray:
        """Free bones' global rotations ``(T, F, 4)`` w x y z from the sensored bones ``sensor_q
        (T, 13, 4)`` (``cfg.sensor_bones`` order) and the rules' answer ``rule_q (T, F, 4)``
        (``cfg.free_bones`` order). Frames with a non-finite input keep the rules; the sign of each
        quaternion follows the rule's."""
        sq = np.asarray(sensor_q, float)
        rq = np.asarray(rule_q, float)
        out = rq.copy()
        ok = np.isfinite(sq).all(axis=(1, 2)) & np.isfinite(rq).all(axis=(1, 2))
        if not ok.any():
            return out
        delta = self.eval()(torch.from_numpy(features(sq[ok]))).double().numpy()
        q = cv.mat_to_quat(cv.quat_to_mat(rq[ok]) @ delta)
        q = np.where(np.sum(q * rq[ok], -1, keepdims=True) < 0, -q, q)
        out[ok] = q
        return out

    # -- persistence -----------------------------------------------------------
    def state(self) -> dict:
        """Plain data (loadable with ``weights_only``): format, config, weights, meta."""
        from totalcap.estimator.tensor_files import to_plain

        return {"format": FORMAT, "config": to_plain(asdict(self.cfg)), "state": self.state_dict(),
                "meta": to_plain(self.meta)}

    @classmethod
    def from_state(cls, entry: dict) -> "BoneModel":
        if entry.get("format") != FORMAT:
            raise ValueError(f"not a bones model (format {entry.get('format')!r}, expected {FORMAT!r})")
        c = {k: tuple(v) for k, v in entry["config"].items()}
        m = cls(BoneModelConfig(**c), meta=entry.get("meta") or {})
        m.load_state_dict(entry["state"])
        return m.eval()

    def save(self, path) -> None:
        """Write the component alone (``torch.save`` of :meth:`state`, atomically)."""
        from totalcap.sim.core.errors import atomic_path

        with atomic_path(path, suffix=".pt") as tmp:
            torch.save(self.state(), tmp)

    @classmethod
    def load(cls, path) -> "BoneModel":
        """From a file :meth:`save` wrote (``weights_only``: nothing in it is run)."""
        from totalcap.sim.core.errors import UserError

        from totalcap.estimator.tensor_files import load_tensor_file

        entry = load_tensor_file(path, what="a totalcap bones model")
        try:
            return cls.from_state(entry)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise UserError(f"{path}: not a usable bones model ({type(e).__name__}: {e})") from None


# ---------------------------------------------------------------------------
# Augmentation and training on arrays
# ---------------------------------------------------------------------------
def random_heading(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``q (N, J, 4)`` global rotations, each frame turned about Z by a uniform random angle."""
    return cv.quat_mul(_qz(rng.uniform(-np.pi, np.pi, len(q)))[:, None], np.asarray(q, float))


def sensor_noise(q: np.ndarray, noise_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``q (..., 4)`` each turned (on the right, in the bone frame) by a random rotation whose
    rotation vector is Gaussian with ``noise_deg / √3`` per axis (RMS angle ``noise_deg``)."""
    q = np.asarray(q, float)
    if noise_deg <= 0:
        return q
    rv = rng.normal(0.0, np.radians(noise_deg) / np.sqrt(3.0), q.shape[:-1] + (3,))
    return cv.quat_mul(q, cv.rotvec_to_quat(rv))


@dataclass
class BoneTraining:
    """Training settings of :func:`fit` (saved in the model's meta)."""

    epochs: int = 40
    batch: int = 1024
    lr: float = 2e-3
    weight_decay: float = 1e-5
    noise_deg: float = 2.0
    mirror: bool = True
    seed: int = 0


@dataclass
class _Split:
    sensors: np.ndarray      # (N, 13, 4)
    targets: np.ndarray      # (N, F, 4)


def _split(rot: np.ndarray, cfg: BoneModelConfig) -> _Split:
    rot = np.asarray(rot, float)
    if rot.ndim != 3 or rot.shape[1:] != (len(TC_JOINTS), 4):
        raise ValueError(f"rotations must be (N, {len(TC_JOINTS)}, 4) in TC_JOINTS order, got {rot.shape}")
    return _Split(rot[:, [TC_JOINTS.index(b) for b in cfg.sensor_bones]],
                  rot[:, [TC_JOINTS.index(b) for b in cfg.free_bones]])


def _epoch_arrays(data: _Split, cfg: BoneModelConfig, noise_deg: float, rng: np.random.Generator):
    """One epoch's ``(x (N, 78) float32, Δ targets (N, F, 3, 3) float32)`` with fresh noise."""
    s = sensor_noise(data.sensors, noise_deg, rng)
    rule = rule_rotations(s, cfg.free_bones)
    delta = np.swapaxes(cv.quat_to_mat(rule), -1, -2) @ cv.quat_to_mat(data.targets)
    return features(s), delta.astype(np.float32)


def bone_errors(model: "BoneModel | None", rot: np.ndarray, noise_deg: float = 0.0, seed: int = 0,
                free: tuple[str, ...] = FREE_BONES) -> dict:
    """Mean angular error (degrees) per free bone of the rules (``model`` None) or of ``model``
    against the ground truth ``rot (N, 21, 4)`` (TC_JOINTS order), the inputs turned by
    ``noise_deg`` of sensor noise (seeded); ``'mean'``: over the bones."""
    cfg = model.cfg if model is not None else BoneModelConfig(free_bones=free)
    data = _split(rot, cfg)
    s = sensor_noise(data.sensors, noise_deg, np.random.default_rng(seed))
    pred = rule_rotations(s, cfg.free_bones)
    if model is not None:
        pred = model.refine(s, pred)
    ang = np.degrees(cv.quat_angle(pred, data.targets)).mean(axis=0)
    out = {b: float(a) for b, a in zip(cfg.free_bones, ang)}
    out["mean"] = float(ang.mean())
    return out


def joint_error_mm(model: "BoneModel | None", rot: np.ndarray, noise_deg: float = 0.0, seed: int = 0,
                   height: float = 1.75) -> float:
    """Root-relative MPJPE (mm, the 21 Vicon joints of the ``height`` default body) of the joints solved
    from the 13 sensored bones of ``rot (N, 21, 4)`` (TC_JOINTS order; turned by ``noise_deg`` of
    seeded sensor noise) with the rules (``model`` None) or ``model``, against the joints of all 21
    ground-truth rotations: what the free bones cost in joint positions (the hands move none of them)."""
    from totalcap.sim.core.skeleton import forward_kinematics, local_from_global

    from totalcap.estimator.inertial import solve_pose

    rot = np.asarray(rot, float)
    skel = tc_skeleton(height)
    zero = np.zeros((len(rot), 3))
    gt, _ = forward_kinematics(skel, zero, local_from_global(skel, rot))
    s = sensor_noise(rot[:, [TC_JOINTS.index(b) for b in SENSOR_BONES]], noise_deg, np.random.default_rng(seed))
    pos, _ = solve_pose(s, skel, zero, bones=model)
    return float(np.linalg.norm(pos - gt, axis=-1).mean() * 1000.0)


def fit(model: BoneModel, train_rot: np.ndarray, val_rot: np.ndarray | None = None,
        cfg: BoneTraining = BoneTraining(), *, resume: dict | None = None, on_epoch=None, log=print) -> dict:
    """Train ``model`` (in place) on ground-truth global rotations ``train_rot (N, 21, 4)``
    (TC_JOINTS order, w x y z), keeping the weights of the epoch with the lowest root-relative joint
    error (:func:`joint_error_mm`, noise-free inputs) on ``val_rot`` (the last epoch without it).

    ``resume``: a dict ``on_epoch`` was given (``epoch``, ``model``, ``opt``, ``best``,
    ``history``): training goes on after that epoch. ``on_epoch(state)`` is called after every
    epoch with such a dict (to write a checkpoint). Randomness: ``np.random.default_rng(cfg.seed +
    epoch)`` and ``torch.manual_seed(cfg.seed + epoch)`` per epoch, so a resumed run repeats the
    uninterrupted one. Returns ``{'history': [...], 'best': {...}}``.
    """
    base = np.asarray(train_rot, float)
    if cfg.mirror:
        base = np.concatenate([base, mirror_rotations(base)])
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, cfg.epochs))
    st = dict(epoch=0, best=None, history=[], model=None)
    if resume is not None:
        st.update(epoch=int(resume["epoch"]), best=resume.get("best"), history=list(resume.get("history", [])),
                  model=resume.get("best_model"))
        model.load_state_dict(resume["model"])
        opt.load_state_dict(resume["opt"])
        sched.load_state_dict(resume["sched"])
    for epoch in range(st["epoch"], cfg.epochs):
        rng = np.random.default_rng(cfg.seed + epoch)
        torch.manual_seed(cfg.seed + epoch)
        x, y = _epoch_arrays(_split(random_heading(base, rng), model.cfg), model.cfg, cfg.noise_deg, rng)
        loss = _train_epoch(model, opt, torch.from_numpy(x), torch.from_numpy(y), cfg.batch)
        sched.step()
        row = {"epoch": epoch + 1, "loss": loss}
        if val_rot is not None:
            row["val_deg"] = bone_errors(model, val_rot)["mean"]
            row["val_mm"] = joint_error_mm(model, val_rot)
        st["history"].append(row)
        score = row.get("val_mm", -epoch)
        if st["best"] is None or score < st["best"]["score"]:
            st["best"] = {"epoch": epoch + 1, "score": score}
            st["model"] = {k: v.clone() for k, v in model.state_dict().items()}
        if log:
            log(f"bones: epoch {epoch + 1}/{cfg.epochs} loss {loss:.5f}"
                + (f" val {row['val_deg']:.2f}° {row['val_mm']:.2f} mm" if "val_deg" in row else ""))
        if on_epoch is not None:
            on_epoch({"epoch": epoch + 1, "model": model.state_dict(), "opt": opt.state_dict(),
                      "sched": sched.state_dict(), "best": st["best"], "best_model": st["model"],
                      "history": st["history"]})
    if st["model"] is not None:
        model.load_state_dict(st["model"])
    model.eval()
    return {"history": st["history"], "best": st["best"]}


def _train_epoch(model: BoneModel, opt, x: torch.Tensor, y: torch.Tensor, batch: int) -> float:
    """One pass in a random order; the mean squared matrix error of Δ (per entry)."""
    model.train()
    perm = torch.randperm(len(x))
    total, n = 0.0, 0
    for i in range(0, len(x), batch):
        idx = perm[i:i + batch]
        loss = ((model(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        total += float(loss.detach()) * len(idx)
        n += len(idx)
    return total / max(n, 1)


__all__ = ["BoneModel", "BoneModelConfig", "BoneTraining", "FREE_BONES", "SENSOR_BONES", "bone_errors", "features",
           "fit", "heading", "joint_error_mm", "mirror_rotations", "random_heading", "rule_rotations", "sensor_noise"]
