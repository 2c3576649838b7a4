"""Motion augmentation: more training motion from a few clips.

Functions on :class:`~totalcap.sim.core.motion.Motion` objects on the TotalCapture skeleton (a
retargeted clip, :func:`totalcap.sim.studio.sources.load_motion`, or a procedural one), each using
only the ``np.random.Generator`` it is given and appending what it did to
``motion.meta['augmentation']`` (a list of ``{'op': ..., parameters}``):

* :func:`mirror` — left and right swapped across the world's XZ plane (y -> -y): joint names
  swapped, rotations reflected (``(w, x, y, z) -> (w, -x, y, -z)``), the root path reflected.
  Exact on a left/right symmetric skeleton (:func:`totalcap.sim.core.topology.default_skeleton`);
  the joint-limit boxes (:mod:`totalcap.sim.studio.joint_limits`) are mirror images, so a motion
  inside them stays inside.
* :func:`time_warp` — played faster and slower: a smooth monotone time map whose rate (source
  seconds per output second) wanders inside ``range``; rotations slerped
  (:func:`totalcap.sim.core.interpolation.slerp_at`), the root by a cubic spline, the frame rate kept.
* :func:`splice` — a segment of one motion joined to a segment of another: the second's root
  aligned with the first in position and heading at the join, rotations slerped and the root
  blended over ``blend_s`` with minimum-jerk weights.
* :func:`perturb_joints` — a smooth random rotation offset per joint (a few degrees), scaled back
  smoothly wherever it would leave the joint's limit box.
* :func:`augment_clip` — ``n`` variants combining them.

Ground contact: warping, splicing and perturbing move the feet (a perturbed leg can skate or dip
into the floor). The feet are fixed by the kinematic ground contact
(:func:`totalcap.sim.studio.ground_contact.plant_motion`): :func:`augment_clip` applies it when given
a humanoid, and a variant written as a BVH file (``scripts/make_training_corpus.py``) gets it when
``totalcap generate`` loads the file (``--ground-contact on``, the default: every mocap source is
planted on the subject's humanoid, :func:`totalcap.sim.studio.sources.load_motion`).

Conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, radians, Z up, quaternions w x y z.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.interpolation import slerp_at
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton

_Z = np.array([0.0, 0.0, 1.0])


def _with_op(motion: Motion, op: dict, **changes) -> Motion:
    """``motion`` with ``changes`` and ``op`` appended to ``meta['augmentation']``."""
    meta = dict(motion.meta)
    meta["augmentation"] = list(meta.get("augmentation", [])) + [op]
    return replace(motion, meta=meta, **changes)


# ---------------------------------------------------------------------------
# Mirror
# ---------------------------------------------------------------------------
def mirror_name(name: str) -> str:
    """``'LeftArm'`` -> ``'RightArm'`` and back; other names unchanged."""
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if name.startswith(a):
            return b + name[len(a):]
    return name


def mirror_permutation(skeleton: Skeleton) -> np.ndarray:
    """``(J,)`` index of each joint's mirror image (itself for the middle joints).
    Raises ValueError when a Left/Right joint has no partner."""
    missing = [n for n in skeleton.names if mirror_name(n) not in skeleton.names]
    if missing:
        raise ValueError(f"mirror: joints without a left/right partner: {missing}")
    return np.array([skeleton.index(mirror_name(n)) for n in skeleton.names])


def mirror_asymmetry(skeleton: Skeleton) -> float:
    """Largest distance (m) between a joint's rest offset and its partner's reflected offset:
    0 for a symmetric skeleton, where :func:`mirror` is exact."""
    perm = mirror_permutation(skeleton)
    refl = skeleton.offsets[perm] * np.array([1.0, -1.0, 1.0])
    return float(np.max(np.linalg.norm(refl - skeleton.offsets, axis=-1)))


def mirror(motion: Motion) -> Motion:
    """``motion`` reflected across the world's XZ plane (the sagittal plane of a body facing +X):
    joint ``j`` gets the reflected rotation of its partner (``LeftArm`` <- ``RightArm``), the root
    position ``(x, y, z) -> (x, -y, z)``. Mirroring twice gives the motion back (exactly: only
    signs change). On an asymmetric skeleton the bone lengths stay the joint's own, so the
    mirrored positions are approximate; ``meta`` records the asymmetry (m)."""
    perm = mirror_permutation(motion.skeleton)
    q = motion.local_quat[:, perm] * np.array([1.0, -1.0, 1.0, -1.0])
    root = motion.root_pos * np.array([1.0, -1.0, 1.0])
    op = {"op": "mirror", "skeleton_asymmetry_m": mirror_asymmetry(motion.skeleton)}
    return _with_op(motion, op, root_pos=root, local_quat=q)


# ---------------------------------------------------------------------------
# Time warp
# ---------------------------------------------------------------------------
def _smooth_rate(rng: np.random.Generator, n: int, fps: float, lo: float, hi: float,
                 interval: tuple[float, float] = (0.8, 2.0)) -> np.ndarray:
    """``(n,)`` a smooth rate inside ``[lo, hi]``: log-uniform keyframes every ``interval`` s,
    joined by a monotone cubic (PCHIP, no overshoot)."""
    from scipy.interpolate import PchipInterpolator

    dur = max(n - 1, 1) / fps
    ts = [0.0]
    while ts[-1] < dur:
        ts.append(ts[-1] + rng.uniform(*interval))
    keys = np.exp(rng.uniform(np.log(lo), np.log(hi), len(ts)))
    return PchipInterpolator(np.array(ts), keys)(np.arange(n) / fps)


def time_warp(motion: Motion, rng: np.random.Generator, range: tuple[float, float] = (0.8, 1.25)) -> Motion:
    """``motion`` replayed through a smooth monotone time map, at its own frame rate.

    The map's rate (source seconds per output second: > 1 plays faster) is a smooth random curve
    inside ``range`` (keyframes every 0.8–2 s, PCHIP); output frame ``k`` shows the source at
    time ``s_k = Σ rate / fps`` (trapezoids), up to the source's last frame. Rotations are slerped
    between the two source frames around ``s_k`` (:func:`totalcap.sim.core.interpolation.slerp_at`),
    the root is a cubic spline through the source frames. ``meta['augmentation']`` gets the rate
    range used and both durations.
    """
    lo, hi = float(range[0]), float(range[1])
    if not 0 < lo <= hi:
        raise ValueError(f"time_warp: range must be 0 < low <= high, got {range}")
    T, fps = motion.num_frames, motion.fps
    if T < 2:
        return _with_op(motion, {"op": "time_warp", "rate_min": 1.0, "rate_max": 1.0})
    n_max = int(np.ceil(T / lo)) + 2
    rate = _smooth_rate(rng, n_max, fps, lo, hi)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]))]) / fps    # source seconds
    s = s[s <= motion.duration + 1e-9]
    ts = np.arange(T) / fps
    q = cv.quat_fix_sign(motion.local_quat, axis=0)
    lq = np.stack([slerp_at(ts, q[:, j], s) for j in np.arange(q.shape[1])], 1)
    if T >= 4:
        from scipy.interpolate import CubicSpline

        root = CubicSpline(ts, motion.root_pos, axis=0)(s)
    else:
        root = np.stack([np.interp(s, ts, motion.root_pos[:, k]) for k in np.arange(3)], -1)
    used = rate[:len(s)]
    op = {"op": "time_warp", "range": [lo, hi], "rate_min": float(used.min()), "rate_max": float(used.max()),
          "duration_in_s": motion.duration, "duration_out_s": (len(s) - 1) / fps}
    return _with_op(motion, op, root_pos=root, local_quat=cv.quat_fix_sign(lq, axis=0))


# ---------------------------------------------------------------------------
# Splice
# ---------------------------------------------------------------------------
def heading(q_root: np.ndarray) -> np.ndarray:
    """``(T,)`` yaw (rad) of the root's forward axis (+X at rest) in the floor plane."""
    f = cv.quat_rotate(q_root, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(f[..., 1], f[..., 0])


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


def splice(a: Motion, b: Motion, rng: np.random.Generator, blend_s: float = 0.3,
           cut: tuple[float, float] = (0.3, 0.7), start: tuple[float, float] = (0.0, 0.4)) -> Motion:
    """``a`` up to a random frame, then ``b`` from a random frame, joined over ``blend_s`` seconds.

    The cut in ``a`` is at a fraction ``cut`` of its frames, ``b``'s start at a fraction ``start``
    of its own (both drawn from ``rng``). ``b`` is turned about the vertical and shifted on the
    floor so that at the join its root has ``a``'s horizontal position and heading (its height
    is its own); over the blend both run on and the result goes from ``a`` to ``b`` with
    minimum-jerk weights: rotations slerped, the root interpolated linearly. ``a`` and ``b`` must
    share the skeleton and the frame rate (ValueError otherwise).
    """
    same = a.skeleton.names == b.skeleton.names and np.allclose(a.skeleton.offsets, b.skeleton.offsets)
    if not same or abs(a.fps - b.fps) > 1e-9:
        raise ValueError(f"splice: {a.name!r} and {b.name!r} need the same skeleton and frame rate")
    nb = max(int(round(blend_s * a.fps)), 1)
    if a.num_frames < nb + 2 or b.num_frames < nb + 2:
        raise ValueError(f"splice: motions of {a.num_frames} and {b.num_frames} frames are shorter than "
                         f"the {nb}-frame blend")
    i0 = int(round(rng.uniform(*cut) * (a.num_frames - nb - 1)))
    j0 = int(round(rng.uniform(*start) * (b.num_frames - nb - 1)))
    dyaw = float(heading(a.local_quat[i0, 0]) - heading(b.local_quat[j0, 0]))
    qz = cv.axis_angle_to_quat(_Z, np.array(dyaw))
    Rz = cv.quat_to_mat(qz)
    bq = b.local_quat.copy()
    bq[:, 0] = cv.quat_mul(np.broadcast_to(qz, bq[:, 0].shape), bq[:, 0])
    rel = b.root_pos - b.root_pos[j0] * np.array([1.0, 1.0, 0.0])
    broot = rel @ Rz.T + a.root_pos[i0] * np.array([1.0, 1.0, 0.0])
    w = _smoothstep((np.arange(nb) + 1.0) / (nb + 1.0))
    qa = a.local_quat[i0:i0 + nb]
    qb = cv.quat_fix_sign(bq[j0:j0 + nb], axis=0)
    qb = np.where(np.sum(qa * qb, -1, keepdims=True) < 0, -qb, qb)
    qm = cv.quat_slerp(qa, qb, np.broadcast_to(w[:, None], qa.shape[:2]))
    rm = a.root_pos[i0:i0 + nb] + w[:, None] * (broot[j0:j0 + nb] - a.root_pos[i0:i0 + nb])
    lq = np.concatenate([a.local_quat[:i0], qm, bq[j0 + nb:]])
    root = np.concatenate([a.root_pos[:i0], rm, broot[j0 + nb:]])
    op = {"op": "splice", "first": a.name, "second": b.name, "cut_frame": i0, "second_start_frame": j0,
          "blend_frames": nb, "heading_turn_rad": dyaw}
    return _with_op(a, op, root_pos=root, local_quat=cv.quat_fix_sign(lq, axis=0))


# ---------------------------------------------------------------------------
# Per-joint perturbation inside the limits
# ---------------------------------------------------------------------------
def _excess(q: np.ndarray, joint: str) -> np.ndarray:
    """``(T,)`` how far (rad, summed over the axes) the rotations ``q (T, 4)`` are outside ``joint``'s box."""
    from totalcap.sim.studio.joint_limits import limits_array
    from totalcap.sim.studio.motions._common import joint_angles

    e = joint_angles(q, joint)
    b = limits_array(joint)
    return np.sum(np.maximum(b[:, 0] - e, 0) + np.maximum(e - b[:, 1], 0), axis=-1)


def _cover(x: np.ndarray, sigma: float) -> np.ndarray:
    """A smooth curve over ``x (T,)``: its running maximum over ±3σ frames, Gaussian-smoothed (σ)."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    return gaussian_filter1d(maximum_filter1d(x, size=int(6 * sigma) + 1), sigma, mode="nearest")


def _limited_offset(q: np.ndarray, joint: str, rv: np.ndarray, sigma: float, slack: float
                    ) -> tuple[np.ndarray, float]:
    """``q (T, 4)`` turned by ``λ(t)·rv (T, 3)`` (a rotation vector in the joint's frame), with the
    smooth scale ``λ ∈ [0, 1]`` (``sigma``: its smoothing, frames) as large as keeps every frame
    inside the limit box where ``q`` is inside it, and no more than ``slack`` rad further outside
    where ``q`` already is; returns the rotations and the mean ``λ``."""
    T = q.shape[0]
    e0 = _excess(q, joint)
    base = e0 + 1e-9 + np.where(e0 > 1e-9, slack, 0.0)
    lam = np.ones(T)
    grid = np.linspace(1.0, 0.0, 6)
    for _ in range(4):
        out = cv.quat_mul(q, cv.rotvec_to_quat(lam[:, None] * rv))
        bad = _excess(out, joint) > base
        if not bad.any():
            return out, float(lam.mean())
        ok = np.zeros(T)               # the largest grid scale that stays inside, per frame
        for g in grid[::-1]:
            fine = _excess(cv.quat_mul(q, cv.rotvec_to_quat(g * lam[:, None] * rv)), joint) <= base
            ok = np.where(fine, g, ok)
        lam = lam * np.clip(1.0 - _cover(1.0 - ok, sigma), 0.0, 1.0)
    lam = np.where(_excess(cv.quat_mul(q, cv.rotvec_to_quat(lam[:, None] * rv)), joint) > base, 0.0, lam)
    return cv.quat_mul(q, cv.rotvec_to_quat(lam[:, None] * rv)), float(lam.mean())


def perturb_joints(motion: Motion, rng: np.random.Generator, sigma_deg: float = 4.0, smooth_s: float = 0.4,
                   joints=None) -> Motion:
    """``motion`` with a smooth random rotation offset on every limited joint (or on ``joints``).

    Per joint, the offset is a rotation vector in the joint's local frame: white noise smoothed
    by a Gaussian of ``smooth_s`` seconds, scaled to a standard deviation of ``sigma_deg``
    degrees per axis. Where the offset would take the joint outside its limit box
    (:mod:`totalcap.sim.studio.joint_limits`), it is scaled down smoothly (the scale's running
    minimum, smoothed), so a joint inside its box stays inside. Retargeted mocap is often a
    little outside the boxes, which are conservative (HDM05: the clavicles in every frame, the
    feet and hands in a third to two thirds of them); there the offset may add at most half
    ``sigma_deg`` (summed over the axes) to the excursion, so such joints are perturbed too. The
    root and the unlimited joints are unchanged; ``meta`` records the mean scale per joint.
    """
    from scipy.ndimage import gaussian_filter1d

    from totalcap.sim.studio.joint_limits import JOINT_LIMITS

    sk = motion.skeleton
    names = [j for j in (JOINT_LIMITS if joints is None else joints) if j in sk.names]
    sig = max(smooth_s * motion.fps, 1.0)
    T = motion.num_frames
    lq = motion.local_quat.copy()
    scales = {}
    for j in names:
        noise = gaussian_filter1d(rng.standard_normal((T + int(8 * sig), 3)), sig, axis=0, mode="wrap")
        noise = noise[int(4 * sig):int(4 * sig) + T]
        noise = noise / max(float(np.std(noise)), 1e-12) * np.deg2rad(sigma_deg)
        lq[:, sk.index(j)], scales[j] = _limited_offset(lq[:, sk.index(j)], j, noise, sig,
                                                        0.5 * np.deg2rad(sigma_deg))
    op = {"op": "perturb_joints", "sigma_deg": float(sigma_deg), "smooth_s": float(smooth_s),
          "mean_scale": {j: round(s, 3) for j, s in scales.items()}}
    return _with_op(motion, op, local_quat=cv.quat_fix_sign(lq, axis=0))


# ---------------------------------------------------------------------------
# Variants of a clip
# ---------------------------------------------------------------------------
def augment_clip(motion: Motion, rng: np.random.Generator, n: int, others=(), humanoid=None,
                 p_mirror: float = 0.5, p_perturb: float = 0.7, p_splice: float = 0.3,
                 warp_range: tuple[float, float] = (0.8, 1.25), sigma_deg: tuple[float, float] = (2.0, 6.0)):
    """Yield ``n`` variants of ``motion``, each named ``<name>_aug<k>`` (k = 1..n).

    Each variant draws from its own child of ``rng`` (so variant k does not depend on how many
    come after it): with probability ``p_splice`` a splice with one of ``others`` (Motions on the
    same skeleton and frame rate; without them, ``motion`` itself mirrored), then always a time
    warp in ``warp_range``, a mirror with probability ``p_mirror`` and a perturbation of
    ``sigma_deg`` (uniform in that range) with probability ``p_perturb``. With ``humanoid`` (a
    :class:`~totalcap.sim.studio.humanoid.Humanoid` of the motion's skeleton) each variant's feet
    are planted on its floor (:func:`totalcap.sim.studio.ground_contact.plant_motion`). The
    operations and their parameters are in ``meta['augmentation']``.
    """
    others = list(others)
    for k, child in enumerate(rng.spawn(int(n)), start=1):
        m = motion
        if child.random() < p_splice:
            b = others[int(child.integers(len(others)))] if others else mirror(motion)
            try:
                m = splice(m, b, child)
            except ValueError:      # too short to splice: the other operations only
                pass
        m = time_warp(m, child, warp_range)
        if child.random() < p_mirror:
            m = mirror(m)
        if child.random() < p_perturb:
            m = perturb_joints(m, child, float(child.uniform(*sigma_deg)))
        if humanoid is not None:
            from totalcap.sim.studio.ground_contact import plant_motion

            m = plant_motion(humanoid, m)
        yield replace(m, name=f"{motion.name}_aug{k}")


__all__ = ["mirror", "mirror_name", "mirror_permutation", "mirror_asymmetry", "time_warp", "splice",
           "perturb_joints", "augment_clip", "heading"]
