"""Cleaning a source motion before it is retargeted, and what was found.

A mocap export may hold frames that are not the motion: a reference or T-pose frame at the
start (an Xsens MVN export's first frame is its reference pose at the origin; the motion starts
0.14 m and 90° of heading away), NaN frames, frames repeated where the capture dropped some,
outlier frames or teleports of the root in the middle, or a Frame Time that is not the rate of
the motion (a 30 Hz motion written at 120 Hz, each frame held four times). :func:`clean_source`
finds them on the parsed motion (source skeleton, metres, Z up, local quaternions w x y z) and
repairs them: leading reference frames and lost frames at either end trimmed, short gaps bridged
by interpolation (:mod:`totalcap.sim.core.interpolation`), the motion split at long gaps and
teleports (the longest part kept), a held-frame pattern decimated to the motion's own rate.
:class:`SourceReport` says what it did; a clean motion is returned unchanged.

The jump test: a step between consecutive frames is a jump where the root moves farther than
:data:`JUMP_FACTOR` times the motion's own 95th-percentile root step (and at least
:data:`JUMP_MIN_M`), or the root turns, or the joints turn on average, by more than
:data:`JUMP_FACTOR` times their own 95th percentile (and at least :data:`JUMP_MIN_ROOT_RAD`,
:data:`JUMP_MIN_POSE_RAD`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.interpolation import lerp_fill, slerp_fill
from totalcap.sim.core.motion import Motion

JUMP_FACTOR = 5.0
"""A step is a jump when it exceeds this multiple of the motion's 95th-percentile step ..."""
JUMP_MIN_M = 0.05
"""... and the root moves at least this far (m) ..."""
JUMP_MIN_ROOT_RAD = 0.35
"""... or the root turns at least this much (rad, 20°) ..."""
JUMP_MIN_POSE_RAD = 0.15
"""... or the joints turn on average at least this much (rad, 8.6°)."""
LEADING_MAX_S = 1.0
"""A jump within this many seconds of the start ends a leading reference run (trimmed)."""
MAX_BRIDGE_S = 0.25
"""Gaps (NaN, held or outlier frames) up to this long (s) are bridged; longer ones split the motion."""
HELD_MIN_FRACTION = 0.4
"""At least this fraction of held steps, at a regular period k >= 2: the motion's rate is fps / k."""
PLAUSIBLE_ROOT_SPEED_MS = 12.0
"""A 99th-percentile root speed above this (m/s) ..."""
PLAUSIBLE_JOINT_SPEED_RADS = 40.0
"""... or joint angular speed above this (rad/s) says the frame rate is too high for the motion."""


@dataclass
class SourceReport:
    """What :func:`clean_source` found and did (frame indices of the source as read, 0-based).

    Attributes:
        frames: frames read; fps: the file's frame rate (Hz).
        fps_used: the rate the motion is played at (``fps`` unless a held-frame pattern was found).
        held_period: frames each motion frame was held for (1: none found).
        leading_trimmed: reference frames trimmed at the start.
        nan_frames: frames with NaN or infinite values.
        held_frames: frames that repeat the previous one exactly (in the middle).
        outlier_frames: frames the root or pose jumps to and back from.
        teleports: steps ``i`` (frame i to i + 1) where the motion jumps and stays.
        bridged: gaps ``[first, last]`` filled by interpolation.
        kept: the part ``[first, last]`` of the source kept (after any split).
        parts: how many parts the splits left (the longest one is kept).
        warnings: what could not be repaired (an implausibly fast motion).
    """

    frames: int
    fps: float
    fps_used: float = 0.0
    held_period: int = 1
    leading_trimmed: int = 0
    nan_frames: list = field(default_factory=list)
    held_frames: list = field(default_factory=list)
    outlier_frames: list = field(default_factory=list)
    teleports: list = field(default_factory=list)
    bridged: list = field(default_factory=list)
    kept: list = field(default_factory=list)
    parts: int = 1
    warnings: list = field(default_factory=list)

    @property
    def clean(self) -> bool:
        """Nothing was found."""
        return not (self.held_period > 1 or self.leading_trimmed or self.nan_frames or self.held_frames
                    or self.outlier_frames or self.teleports or self.warnings)

    def to_dict(self) -> dict:
        return {"frames": self.frames, "fps": self.fps, "fps_used": self.fps_used, "clean": self.clean,
                "held_period": self.held_period, "leading_trimmed": self.leading_trimmed,
                "nan_frames": _ranges(self.nan_frames), "held_frames": _ranges(self.held_frames),
                "outlier_frames": _ranges(self.outlier_frames), "teleports": list(self.teleports),
                "bridged": [list(b) for b in self.bridged], "kept": list(self.kept), "parts": self.parts,
                "warnings": list(self.warnings)}

    def lines(self) -> list[str]:
        """One line per finding (``["clean"]`` when none)."""
        if self.clean:
            return [f"clean: frames 0-{self.frames - 1} kept"]
        out = []
        if self.held_period > 1:
            out.append(f"every frame held {self.held_period} times: the motion is {self.fps_used:g} Hz, "
                       f"not the file's {self.fps:g} Hz (one frame in {self.held_period} kept)")
        if self.leading_trimmed:
            out.append(f"{self.leading_trimmed} leading reference frame(s) trimmed (the motion jumps away from them)")
        for key, what in (("nan_frames", "NaN frames"), ("held_frames", "held (repeated) frames"),
                          ("outlier_frames", "outlier frames")):
            if getattr(self, key):
                out.append(f"{what}: {_fmt_ranges(getattr(self, key))}")
        if self.teleports:
            out.append(f"teleports after frames {', '.join(map(str, self.teleports))}")
        if self.bridged:
            out.append(f"bridged by interpolation: {', '.join(f'{a}-{b}' for a, b in self.bridged)}")
        if self.parts > 1:
            out.append(f"split into {self.parts} parts; kept the longest, frames {self.kept[0]}-{self.kept[1]}")
        return out + list(self.warnings)


def _ranges(idx) -> list[list[int]]:
    """Sorted frame indices as ``[[first, last], ...]`` runs."""
    idx = sorted(int(i) for i in idx)
    out: list[list[int]] = []
    for i in idx:
        if out and i == out[-1][1] + 1:
            out[-1][1] = i
        else:
            out.append([i, i])
    return out


def _fmt_ranges(idx) -> str:
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in _ranges(idx))


def step_sizes(motion: Motion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(root (T-1,), root_turn (T-1,), pose (T-1,))`` per step between consecutive frames: how far
    the root moves (m), how far it turns (rad) and the mean turn of the other joints (rad); NaN
    where a frame is not finite."""
    p = motion.root_pos
    q = cv.quat_normalize(np.nan_to_num(motion.local_quat, nan=0.0) + np.isnan(motion.local_quat).any(-1, keepdims=True)
                          * np.array([1.0, 0.0, 0.0, 0.0]))
    ang = 2.0 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=-1)), 0.0, 1.0))          # (T-1, J)
    bad = ~_finite_frames(motion)
    badstep = bad[1:] | bad[:-1]
    root = np.linalg.norm(np.diff(p, axis=0), axis=-1)
    turn = ang[:, 0]
    pose = ang[:, 1:].mean(axis=1) if ang.shape[1] > 1 else np.zeros(len(ang))
    for a in (root, turn, pose):
        a[badstep] = np.nan
    return root, turn, pose


def _finite_frames(motion: Motion) -> np.ndarray:
    """``(T,)`` frames whose root position and rotations are all finite (and rotations non-zero)."""
    ok = np.isfinite(motion.root_pos).all(axis=1) & np.isfinite(motion.local_quat).all(axis=(1, 2))
    return ok & (np.linalg.norm(np.nan_to_num(motion.local_quat), axis=-1) > 1e-9).all(axis=1)


def jump_steps(motion: Motion) -> tuple[np.ndarray, list[float]]:
    """``(jumps (T-1,) bool, thresholds)``: the steps that are jumps (module docstring; False where a
    frame is not finite) and the thresholds used for the root's move (m), its turn and the joints'
    mean turn (rad)."""
    out = np.zeros(max(motion.num_frames - 1, 0), bool)
    lims = []
    for s, lo in zip(step_sizes(motion), (JUMP_MIN_M, JUMP_MIN_ROOT_RAD, JUMP_MIN_POSE_RAD)):
        ok = np.isfinite(s)
        lim = max(JUMP_FACTOR * float(np.percentile(s[ok], 95)), lo) if ok.sum() >= 4 else np.inf
        out |= ok & (np.nan_to_num(s) > lim)
        lims.append(lim)
    return out, lims


def held_period(motion: Motion) -> tuple[int, int]:
    """``(k, phase)``: the motion's frames are each held ``k`` times, a new one at frames
    ``phase + n k`` (``(1, 0)`` when not: fewer than :data:`HELD_MIN_FRACTION` of the steps hold,
    or the new frames do not come at one period)."""
    T = motion.num_frames
    if T < 8:
        return 1, 0
    same = _same_as_previous(motion)[1:]
    if same.mean() < HELD_MIN_FRACTION:
        return 1, 0
    new = np.flatnonzero(~same) + 1                     # frames that differ from the one before
    if len(new) < 3:
        return 1, 0
    gaps = np.diff(new)
    k = int(np.bincount(gaps).argmax())
    if k < 2 or np.mean(gaps == k) < 0.9:
        return 1, 0
    return k, int(new[0] % k)


def _same_as_previous(m: Motion) -> np.ndarray:
    """``(T,)`` bool: frame i repeats frame i - 1 exactly (False for frame 0)."""
    same = (np.all(m.local_quat[1:] == m.local_quat[:-1], axis=(1, 2))
            & np.all(m.root_pos[1:] == m.root_pos[:-1], axis=1))
    return np.r_[False, same]


def clean_source(motion: Motion, max_bridge_s: float = MAX_BRIDGE_S) -> tuple[Motion, SourceReport]:
    """``(cleaned motion, report)`` of a source motion (see the module docstring); ``motion`` itself
    when it is clean. The cleaned motion's ``meta['source_frames']`` is ``[first, last]`` of the
    source frames it keeps (at the source's rate)."""
    T = motion.num_frames
    rep = SourceReport(frames=T, fps=float(motion.fps), fps_used=float(motion.fps), kept=[0, T - 1])
    if T < 4:
        return motion, rep
    k, phase = held_period(motion)
    m = motion
    base = np.arange(T)                                 # source frame index of each frame of m
    if k > 1:
        rep.held_period = k
        base = base[phase::k]
        m = replace(m, root_pos=m.root_pos[base], local_quat=m.local_quat[base], fps=m.fps / k)
        rep.fps_used = float(m.fps)
    lost, tele = _lost_frames(m, rep, base, max_bridge_s)
    m, base = _repair(m, rep, base, lost, tele, max_bridge_s)
    _plausibility(m, rep)
    if rep.clean:
        return motion, rep
    return replace(m, meta={**m.meta, "source_frames": [int(base[0]), int(base[-1])]}), rep


def _lost_frames(m: Motion, rep: SourceReport, base: np.ndarray, max_bridge_s: float
                 ) -> tuple[np.ndarray, list[int]]:
    """``(lost (T,) bool, teleports)``: the frames of ``m`` that are not the motion (NaN, held in the
    middle, outliers, leading reference frames) and the steps where it jumps and stays; fills
    ``rep``'s findings in source frame indices (``base``: the source frame of each frame of ``m``)."""
    lost = ~_finite_frames(m)
    rep.nan_frames = base[lost].tolist()
    held = _same_as_previous(m) & ~lost
    nb = max(1, int(round(max_bridge_s * m.fps)))
    for a, b in _runs(held):                             # a still start or end, or a long hold, is no dropout
        if a <= 1 or b == len(held) or b - a > nb:
            held[a:b] = False
    rep.held_frames = base[held].tolist()
    lost |= held
    jumps, lims = jump_steps(m)
    jumps = np.flatnonzero(jumps)
    lead = int(np.ceil(LEADING_MAX_S * m.fps))
    outliers, tele, i = [], [], 0
    while i < len(jumps):
        a = int(jumps[i])
        back = [int(b) for b in jumps[i + 1:] if b - a <= nb and _close(m, a, int(b) + 1, lims)]
        if back:                                          # out and back: frames a+1 .. b are outliers
            outliers += range(a + 1, back[0] + 1)
            i = int(np.searchsorted(jumps, back[0])) + 1
            continue
        if a < lead and not tele and not outliers:
            rep.leading_trimmed = a + 1                   # frames 0 .. a: a reference run
        else:
            tele.append(a)
        i += 1
    lost[outliers] = True
    rep.outlier_frames = base[outliers].tolist()
    rep.teleports = base[tele].tolist()
    if rep.leading_trimmed:
        lost[:rep.leading_trimmed] = True
        rep.leading_trimmed = int(base[rep.leading_trimmed])
    return lost, tele


def _close(m: Motion, a: int, b: int, lims: list[float]) -> bool:
    """Frames ``a`` and ``b`` of ``m`` are within the jump thresholds ``lims`` times the steps between."""
    if b >= m.num_frames:
        return False
    two = m.slice(a, b + 1)
    two = replace(two, root_pos=two.root_pos[[0, -1]], local_quat=two.local_quat[[0, -1]])
    return all(float(s[0]) <= lim * (b - a) for s, lim in zip(step_sizes(two), lims))


def _repair(m: Motion, rep: SourceReport, base: np.ndarray, lost: np.ndarray, tele: list[int],
            max_bridge_s: float) -> tuple[Motion, np.ndarray]:
    """``(motion, base)``: the longest part of ``m`` between teleports and lost runs longer than
    ``max_bridge_s``, its lost ends trimmed and its short lost runs bridged (slerp of every joint,
    linear root); fills ``rep.bridged``, ``rep.parts`` and ``rep.kept``."""
    T = m.num_frames
    nb = max(1, int(round(max_bridge_s * m.fps)))
    cut = np.zeros(T, bool)                               # frames no part may hold
    for a, b in _runs(lost):
        if a == 0 or b == T or b - a > nb:
            cut[a:b] = True
    parts = []
    edges = sorted(set([t + 1 for t in tele]))
    for a, b in _runs(~cut):
        lo = a
        for e in edges:
            if a < e < b:
                parts.append((lo, e))
                lo = e
        parts.append((lo, b))
    parts = [(a, b) for a, b in parts if b - a >= 2]
    if not parts:
        raise ValueError(f"motion {m.name!r}: no part of at least 2 frames is left after cleaning")
    rep.parts = len(parts)
    a, b = max(parts, key=lambda p: p[1] - p[0])
    keep = lost[a:b]
    while keep[0]:
        a, keep = a + 1, keep[1:]
    while keep[-1]:
        b, keep = b - 1, keep[:-1]
    seg = m.slice(a, b)
    lq, root = seg.local_quat.copy(), seg.root_pos.copy()
    if keep.any():
        lq = np.stack([slerp_fill(lq[:, j], keep) for j in range(lq.shape[1])], axis=1)
        root = lerp_fill(root, keep)
        rep.bridged = [[int(base[a + s]), int(base[a + e - 1])] for s, e in _runs(keep)]
    rep.kept = [int(base[a]), int(base[b - 1])]
    return replace(seg, root_pos=root, local_quat=cv.quat_normalize(lq)), base[a:b]


def _runs(x: np.ndarray) -> list[tuple[int, int]]:
    """The runs ``[a, b)`` of True in ``x (T,)`` bool."""
    e = np.flatnonzero(np.diff(np.r_[0, np.asarray(x, np.int8), 0]))
    return list(zip(e[::2].tolist(), e[1::2].tolist()))


def _plausibility(m: Motion, rep: SourceReport) -> None:
    """Warn in ``rep`` when ``m`` moves implausibly fast at its frame rate (99th percentiles of the
    root speed and the joints' angular speed above :data:`PLAUSIBLE_ROOT_SPEED_MS`,
    :data:`PLAUSIBLE_JOINT_SPEED_RADS`): its Frame Time is likely too short."""
    if m.num_frames < 4:
        return
    root, turn, pose = step_sizes(m)
    q = m.local_quat
    ang = 2.0 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=-1)), 0.0, 1.0))
    v = float(np.nanpercentile(root, 99)) * m.fps
    w = float(np.nanpercentile(ang, 99)) * m.fps
    if v > PLAUSIBLE_ROOT_SPEED_MS or w > PLAUSIBLE_JOINT_SPEED_RADS:
        rep.warnings.append(f"the motion moves implausibly fast at {m.fps:g} Hz (99th percentiles: root "
                            f"{v:.1f} m/s, joints {w:.1f} rad/s): is the file's frame time right?")
