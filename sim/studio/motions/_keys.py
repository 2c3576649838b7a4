"""Keyframed joint-angle tracks that stay inside the joint limits and out of the body.

A track is a list of keyframe times and, per keyframe, Euler angles (order y x z,
radians) for a list of joints. Keyframes are drawn inside each joint's limit box
(:mod:`totalcap.sim.studio.joint_limits`) and interpolated with PCHIP, which never overshoots its
keyframes, so every frame stays inside the box. Poses are checked for collisions
(:func:`totalcap.sim.studio.motions._common.collisions`: hands/forearms in the torso, legs too
close); a colliding keyframe is redrawn, and after interpolation frames that still
collide make the keyframes around them be redrawn (and as a last resort replaced by
the neutral pose, which is collision-free).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.motions._common import FPS, Body, collisions, keyframe_track, neutral_angles
from totalcap.sim.studio.joint_limits import LIMIT_EULER_ORDER, limits_array

Sampler = Callable[[np.random.Generator, int, int], np.ndarray]
"""``sampler(rng, k, n) -> (n, len(joints), 3)``: n candidate poses for keyframe number k."""


def neutral_pose(joints: list[str]) -> np.ndarray:
    """``(len(joints), 3)`` Euler angles of the relaxed standing pose (arms down), clipped to the limits."""
    neu = neutral_angles()
    out = np.zeros((len(joints), 3))
    for k, j in enumerate(joints):
        v = neu.get(j, np.zeros(3))
        b = limits_array(j)
        out[k] = np.clip(v, b[:, 0], b[:, 1])
    return out


def box_sampler(joints: list[str], amplitude: dict[str, float] | float, center: np.ndarray | None = None) -> Sampler:
    """Uniform samples in each joint's limit box shrunk towards ``center`` (default the neutral pose)
    by ``amplitude`` (a fraction, per joint or for all)."""
    c = neutral_pose(joints) if center is None else np.asarray(center, float)
    lo = np.empty((len(joints), 3))
    hi = np.empty((len(joints), 3))
    for k, j in enumerate(joints):
        a = amplitude.get(j, 0.0) if isinstance(amplitude, dict) else float(amplitude)
        b = limits_array(j)
        lo[k] = c[k] + a * (b[:, 0] - c[k])
        hi[k] = c[k] + a * (b[:, 1] - c[k])

    def sample(rng, k, n):
        return lo + rng.random((n,) + lo.shape) * (hi - lo)

    return sample


def _locals(body: Body, base: np.ndarray, joints: list[str], angles: np.ndarray) -> np.ndarray:
    """Full local rotations ``(N, J, 4)``: ``base (N, J, 4)`` with ``joints`` set from ``angles (N, nj, 3)``."""
    q = base.copy()
    idx = [body.skel.index(j) for j in joints]
    q[:, idx] = cv.euler_to_quat(angles, LIMIT_EULER_ORDER)
    return q


def _collide(body: Body, base: np.ndarray, joints, angles) -> np.ndarray:
    N = angles.shape[0]
    root = np.zeros((N, 3))
    return collisions(body, root, _locals(body, np.broadcast_to(base, (N,) + base.shape[-2:]), joints, angles))


def draw_valid(body: Body, rng: np.random.Generator, sampler: Sampler, k: int, joints: list[str],
               base: np.ndarray, tries: int = 4, batch: int = 24, accept=None) -> np.ndarray:
    """One collision-free pose ``(nj, 3)`` from ``sampler`` (the neutral pose if none is found).
    ``base (J, 4)``: the local rotations of the joints not in ``joints`` (root identity).
    ``accept(local (N, J, 4), k) -> (N,) bool``: an extra test of candidate keyframe ``k``."""
    for _ in range(tries):
        cand = sampler(rng, k, batch)
        bad = _collide(body, base[None], joints, cand)
        if accept is not None:
            bad |= ~accept(_locals(body, np.broadcast_to(base, (batch,) + base.shape), joints, cand), k)
        ok = np.flatnonzero(~bad)
        if ok.size:
            return cand[ok[0]]
    return neutral_pose(joints)


def keyframed_track(body: Body, rng: np.random.Generator, times: np.ndarray, joints: list[str], sampler: Sampler,
                    t: np.ndarray, base_local: np.ndarray, fixed: dict[int, np.ndarray] | None = None,
                    check: Callable[[np.ndarray], np.ndarray] | None = None, max_repairs: int = 40,
                    accept=None) -> np.ndarray:
    """Euler tracks ``(T, nj, 3)`` for ``joints`` through collision-free random keyframes.

    Args:
        times: ``(K,)`` keyframe times, s (increasing).
        sampler: draws candidate keyframes (:data:`Sampler`).
        t: ``(T,)`` frame times.
        base_local: ``(T, J, 4)`` local rotations of the other joints (used for the checks).
        fixed: ``{keyframe index: (nj, 3)}`` keyframes that are given (e.g. the neutral pose at the start).
        check: ``(T, J, 4) local -> (T,) bool`` collision test of whole frames (default
            :func:`totalcap.sim.studio.motions._common.collisions` with the root at the origin).
        accept: an extra test of candidate keyframes (see :func:`draw_valid`).
    """
    fixed = dict(fixed or {})
    K = len(times)
    frame_of = np.clip(np.round(np.asarray(times) * FPS).astype(int), 0, len(t) - 1)
    keys = np.empty((K, len(joints), 3))
    for k in range(K):
        keys[k] = fixed[k] if k in fixed else draw_valid(body, rng, sampler, k, joints, base_local[frame_of[k]],
                                                         accept=accept)
    if check is None:
        def check(local):
            return collisions(body, np.zeros((local.shape[0], 3)), local)
    tries = np.zeros(K, int)
    for _ in range(max_repairs):
        track = keyframe_track(times, keys, t)
        bad = check(_locals(body, base_local, joints, track))
        if not np.any(bad):
            return track
        # keyframes bracketing the colliding frames get redrawn (fixed ones are kept)
        redo = set()
        for f in np.flatnonzero(bad):
            k1 = int(np.searchsorted(times, t[f], side="right"))
            for k in (k1 - 1, k1):
                if 0 <= k < K and k not in fixed:
                    redo.add(k)
        if not redo:
            break
        for k in redo:
            tries[k] += 1
            keys[k] = neutral_pose(joints) if tries[k] > 3 else \
                draw_valid(body, rng, sampler, k, joints, base_local[frame_of[k]], accept=accept)
    track = keyframe_track(times, keys, t)
    bad = check(_locals(body, base_local, joints, track))
    if np.any(bad):  # last resort: every keyframe around a bad frame becomes neutral
        for f in np.flatnonzero(bad):
            k1 = int(np.searchsorted(times, t[f], side="right"))
            for k in (k1 - 1, k1):
                if 0 <= k < K and k not in fixed:
                    keys[k] = neutral_pose(joints)
        track = keyframe_track(times, keys, t)
    return track


def keyframe_times(rng: np.random.Generator, start: float, end: float, interval: tuple[float, float]) -> np.ndarray:
    """Random increasing times from ``start`` to ``end`` (both included), gaps drawn in ``interval`` s."""
    ts = [start]
    while ts[-1] < end:
        ts.append(ts[-1] + rng.uniform(*interval))
    ts[-1] = max(end, ts[-2] + interval[0] * 0.5)
    return np.array(ts)
