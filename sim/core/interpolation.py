"""Interpolation of sampled streams: the one quaternion slerp and gap filler.

Every resampler and gap filler of the project builds on these functions:

* :func:`slerp_at` — quaternion samples at increasing times, evaluated at other times;
* :func:`slerp_fill` — lost samples of a quaternion stream, refilled from its kept ones;
* :func:`lerp_fill` — the same for vectors, linearly.

Quaternions are **w x y z** (:mod:`totalcap.sim.core.conventions`), ``(N, 4)``. ``q`` and
``-q`` are the same rotation: between two samples the interpolation takes the shorter arc
and the result has the sign of the earlier sample. A caller that wants one continuous sign
along the whole stream passes ``quat_fix_sign(q)``. Outside the sampled span the nearest
end sample is held (normalised).
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core.conventions import quat_normalize, quat_slerp

__all__ = ["slerp_at", "slerp_fill", "lerp_fill"]


def slerp_at(t: np.ndarray, q: np.ndarray, t_out: np.ndarray) -> np.ndarray:
    """Slerp of quaternion samples ``q (N, 4)`` (w x y z) at times ``t (N,)`` to times ``t_out (M,)``.

    ``t`` is increasing (any unit: seconds, sample indices). Each output lies on the shorter
    arc from the sample at or before it (``t[i0] <= t_out``) to the next one, with weight
    ``(t_out - t[i0]) / (t[i1] - t[i0])`` and the sign of ``q[i0]``. Before ``t[0]`` and after
    ``t[-1]`` the end sample is held; a single sample is held everywhere. Outputs are unit.

    Returns:
        ``(M, 4)`` float unit quaternions, w x y z. Raises ``ValueError`` when ``q`` is empty.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q)
    t_out = np.asarray(t_out, dtype=float)
    if q.ndim != 2 or q.shape[-1] != 4 or len(q) != len(t):
        raise ValueError(f"q must be (N, 4) with N = len(t) = {len(t)}, got {q.shape}")
    if len(q) == 0:
        raise ValueError("slerp_at needs at least one sample")
    out = np.empty((len(t_out), 4))
    before, after = t_out < t[0], t_out > t[-1]
    out[before] = quat_normalize(q[0])
    out[after] = quat_normalize(q[-1])
    inside = ~(before | after)
    if len(q) == 1:
        out[inside] = quat_normalize(q[0])
        return out
    ti = t_out[inside]
    i1 = np.clip(np.searchsorted(t, ti, side="right"), 1, len(t) - 1)
    i0 = i1 - 1
    w = np.clip((ti - t[i0]) / np.maximum(t[i1] - t[i0], 1e-12), 0.0, 1.0)
    out[inside] = quat_slerp(q[i0], q[i1], w)
    return out


def slerp_fill(q: np.ndarray, lost: np.ndarray) -> np.ndarray:
    """Replace the ``lost (T,)`` samples of ``q (T, 4)`` (w x y z) by slerp between kept ones.

    A lost sample between kept samples ``a`` (before) and ``b`` (after) becomes the point of
    the shorter arc from ``a`` to ``b`` at its fraction of the way, with ``a``'s sign; lost
    samples before the first kept one hold it, after the last kept one hold that (both
    normalised). Kept samples are returned unchanged, and so is everything when no sample is
    kept. This is :func:`slerp_at` on the index grid.

    Returns:
        a new ``(T, 4)`` array.
    """
    q = np.asarray(q)
    lost = np.asarray(lost, bool)
    out = q.copy()
    idx = np.nonzero(~lost)[0]
    miss = np.nonzero(lost)[0]
    if len(idx) == 0 or len(miss) == 0:
        return out
    out[miss] = slerp_at(idx, q[idx], miss)
    return out


def lerp_fill(x: np.ndarray, lost: np.ndarray) -> np.ndarray:
    """Replace the ``lost (T,)`` samples of vectors ``x (T, C)`` by linear interpolation, per channel.

    Lost samples before the first kept one or after the last hold it (``np.interp``); kept
    samples are unchanged, and so is everything when no sample is kept. Returns a new array.
    """
    x = np.asarray(x)
    lost = np.asarray(lost, bool)
    out = x.copy()
    idx = np.nonzero(~lost)[0]
    miss = np.nonzero(lost)[0]
    if len(idx) == 0 or len(miss) == 0:
        return out
    for c in range(x.shape[1]):
        out[miss, c] = np.interp(miss, idx, x[idx, c])
    return out
