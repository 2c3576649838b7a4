"""Real recordings are messy: detect, repair and report what is wrong with the streams.

What real TotalCapture-like streams do, and what this module does about it:

* **Start-up glitches**: before a sensor syncs it reports NaN, zero or identity
  quaternions, zero acceleration or garbage (random orientations). :func:`clean_imu` finds,
  per sensor, the first run of ``settle`` plausible, continuous samples (no step above
  ``jump_deg``); everything before it is a start-up glitch (also a frozen prefix that ends
  in a jump). Those samples hold the first good one.
* **Isolated outliers**: a knock reading 90 m/s² on one sample, a quaternion that jumps
  and comes back on the next frame. An excursion of at most ``max_run`` samples that leaves
  and returns to the stream (quaternion: more than ``jump_deg`` from both neighbours, which
  are within ``jump_deg`` of each other; acc / gyro / mag: further than the channel's floor
  and ``spike_k`` robust standard deviations from the 5-sample running median) is repaired
  by slerp (quaternions) or linear interpolation (vectors) between its neighbours.
  Human motion cannot leave and come back within one frame at 60 Hz
  (20°/frame = 1200°/s), so these rules leave clean recordings untouched.
* **Impacts** (heel strikes) are short too, but physically consistent: the angular rate
  steps at the same time, or a neighbouring sample ramps toward the peak. Such acc / gyro
  excursions are left alone and listed under ``impacts`` (``CleanParams.keep_impacts``); a
  glitch is inconsistent with both neighbours and with the other channel.
* **Invalid samples** anywhere (NaN, zero / non-unit / identity quaternion, exact zero or
  out-of-range acceleration): repaired the same way and flagged.
* **Jumps that do not return** (an orientation reset: a step above ``jump_deg`` and
  ``jump_ratio`` times the steps around it) are reported, not changed.
* **Lag between modalities**: :func:`estimate_lag` cross-correlates the angular speed of the
  IMU orientations with that of the Vicon bones (``gt_ori``) or of segment directions from
  the joint positions (``gt_pos``). Angular speed ``|ω|`` is unchanged by the constant
  calibration rotations (``R_ref`` on the left, ``R_ib`` on the right), so no calibration
  is needed.
* **Unequal lengths**: :func:`align_streams` states the rule (``'start'``, ``'end'``,
  ``'auto'`` = the measured lag) and returns the slices.

Everything found goes in a :class:`StreamReport` (``.to_dict()`` for JSON, ``.summary()``
for printing). A clean stream comes back bit-identical with an empty report.

Conventions: quaternions **w x y z** (sensor -> Xsens global), acceleration m/s² in the
sensor frame with gravity, gyro rad/s, frames 0-based indices into the arrays given, lags in
frames (positive = the IMU stream is late: IMU frame ``j + lag`` is reference frame ``j``).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.ndimage import median_filter

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.interpolation import lerp_fill, slerp_fill
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_PARENTS, TC_SENSORS
from totalcap.sim.formats.alignment import RULES, Alignment, align_streams  # noqa: F401 (re-exported)



# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------
@dataclass
class StreamReport:
    """What was found in one sequence's streams (frames index the stream they refer to).

    Attributes:
        lengths: stream name -> frames in its file (``'gt'``, ``'imu'``, ``'video'``...).
        alignment: ``{'rule', 'num_frames', 'offsets', 'dropped'}`` from :func:`align_streams`.
        lag: ``{'frames', 'corr', 'runner_up', 'method', 'searched'}`` from :func:`estimate_lag`.
        startup: sensor -> number of leading frames that were start-up glitches.
        invalid: sensor -> frames with invalid values (NaN, zero/identity/non-unit quaternion,
            impossible acceleration or gyro), after the start-up.
        outliers: sensor -> ``[(frame, channel)]`` isolated excursions repaired
            (channel ``'quat'``, ``'acc'``, ``'gyro'``, ``'mag'``).
        jumps: sensor -> frames where the orientation steps by more than ``jump_deg`` and
            stays (reported, not repaired).
        dead: sensors without a single valid sample (left NaN).
        absent: sensor -> channels with no value at all (an export without gyro / mag; left
            as they are, not an issue).
        impacts: sensor -> ``[(frame, channel)]`` excursions that look like outliers but are
            physically consistent impacts (heel strikes): left as they are, not an issue.
        notes: decisions taken that the user should know of (e.g. a fallback rule).
        repaired: number of (frame, sensor) samples changed.
    """

    lengths: dict = field(default_factory=dict)
    alignment: dict | None = None
    lag: dict | None = None
    startup: dict = field(default_factory=dict)
    invalid: dict = field(default_factory=dict)
    outliers: dict = field(default_factory=dict)
    jumps: dict = field(default_factory=dict)
    dead: list = field(default_factory=list)
    absent: dict = field(default_factory=dict)
    impacts: dict = field(default_factory=dict)
    repaired: int = 0
    notes: list = field(default_factory=list)

    def issues(self) -> list[str]:
        """One line per problem found (empty: nothing wrong)."""
        out = []
        if self.lengths and len(set(self.lengths.values())) > 1:
            out.append("unequal lengths: " + ", ".join(f"{k} {v}" for k, v in self.lengths.items()))
        if self.alignment and any(a or b for a, b in self.alignment["dropped"].values()):
            d = ", ".join(f"{k} -{a}/-{b}" for k, (a, b) in self.alignment["dropped"].items() if a or b)
            out.append(f"aligned by rule '{self.alignment['rule']}' to {self.alignment['num_frames']} frames "
                       f"(frames cut at start/end: {d})")
        if self.lag and self.lag["frames"] != 0:
            out.append(f"IMU lag {self.lag['frames']:+d} frames vs the ground truth "
                       f"(correlation {self.lag['corr']:.3f}, next best {self.lag['runner_up']:.3f})")
        for s, n in self.startup.items():
            out.append(f"{s}: {n} start-up frame(s) before the sensor synced")
        for s, fr in self.invalid.items():
            out.append(f"{s}: {len(fr)} invalid sample(s) at frames {_short(fr)}")
        for s, lst in self.outliers.items():
            out.append(f"{s}: {len(lst)} isolated outlier(s): " + _short([f"{c}@{f}" for f, c in lst]))
        for s, fr in self.jumps.items():
            out.append(f"{s}: orientation jumps that do not return at frames {_short(fr)}")
        for s in self.dead:
            out.append(f"{s}: no valid sample at all")
        return out + list(self.notes)

    def __bool__(self) -> bool:
        """True when something was found."""
        return bool(self.issues())

    def summary(self) -> str:
        """Printable summary ('streams: clean' when nothing was found)."""
        iss = self.issues()
        return "streams: clean" if not iss else "streams:\n" + "\n".join("  " + i for i in iss)

    def to_dict(self) -> dict:
        """JSON-safe dict (for ``evaluate --json``)."""
        return {"lengths": dict(self.lengths), "alignment": self.alignment, "lag": self.lag,
                "startup": dict(self.startup), "invalid": {k: list(map(int, v)) for k, v in self.invalid.items()},
                "outliers": {k: [[int(f), c] for f, c in v] for k, v in self.outliers.items()},
                "jumps": {k: list(map(int, v)) for k, v in self.jumps.items()}, "dead": list(self.dead),
                "absent": dict(self.absent), "impacts": {k: [[int(f), c] for f, c in v] for k, v in self.impacts.items()},
                "notes": list(self.notes), "repaired": int(self.repaired), "issues": self.issues()}


def _short(items, n: int = 8) -> str:
    items = list(items)
    s = ", ".join(str(i) for i in items[:n])
    return s + (f", ... (+{len(items) - n})" if len(items) > n else "")


# ---------------------------------------------------------------------------
# Cleaning
# ---------------------------------------------------------------------------
@dataclass
class CleanParams:
    """Thresholds of :func:`clean_imu` (defaults for 60 Hz Xsens MTw-like streams).

    Attributes:
        jump_deg: an orientation step (one frame) larger than this is not motion
            (20° at 60 Hz = 1200°/s).
        jump_ratio: a step that stays is reported as a jump when it is above ``jump_deg`` and
            this many times the median of the steps around it.
        max_run: excursions of at most this many samples are isolated outliers.
        settle: a sensor is synced from the first run of this many valid, continuous samples,
        startup_max: ... searched for in the first ``startup_max`` frames only.
        acc_spike, gyro_spike, mag_spike: least departure from the running median of an
            outlier, m/s², rad/s, normalised field units.
        spike_k: and at least this many robust standard deviations of that departure.
        acc_max, gyro_max: an absolute component above this is impossible (MTw: ±160 m/s²,
            ±2000°/s = 34.9 rad/s).
        norm_tol: a quaternion whose norm is further than this from 1 is invalid.
        identity_invalid: an exact identity quaternion ``(1, 0, 0, 0)`` is a placeholder.
        keep_impacts: leave acc / gyro excursions that are physically consistent impacts alone
            (:func:`_impacts`): the other channel is disturbed at the same time (an angular-rate
            step above ``impact_rate_step`` rad/s and ``impact_k`` robust standard deviations of
            the sensor's steps; the rate is the gyro, or the orientation's finite difference
            without one; for a gyro excursion, an acc departure above half ``acc_spike``), or a
            neighbouring sample ramps toward the peak (its departure along the peak's direction
            is at least ``impact_ramp`` times the peak's). A glitch is one sample inconsistent
            with both neighbours and with the other channels.
    """

    jump_deg: float = 20.0
    jump_ratio: float = 3.0
    max_run: int = 2
    settle: int = 5
    startup_max: int = 120
    acc_spike: float = 40.0
    gyro_spike: float = 15.0
    mag_spike: float = 1.0
    spike_k: float = 8.0
    acc_max: float = 200.0
    gyro_max: float = 40.0
    norm_tol: float = 0.05
    identity_invalid: bool = True
    keep_impacts: bool = True
    impact_rate_step: float = 2.0
    impact_k: float = 8.0
    impact_ramp: float = 0.3


class CleanedImu(NamedTuple):
    """Result of :func:`clean_imu`; unpacks as ``quat, acc, gyro, mag, valid, report``."""

    quat: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray | None
    mag: np.ndarray | None
    valid: np.ndarray
    report: StreamReport


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between unit quaternions ``(..., 4)``, sign-blind."""
    d = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def _quat_spikes(q: np.ndarray, ok: np.ndarray, thr: float, max_run: int) -> np.ndarray:
    """Samples of ``q (T, 4)`` (among ``ok``) that leave the stream and come back within ``max_run``."""
    idx = np.nonzero(ok)[0]
    spike = np.zeros(len(q), bool)
    n = len(idx)
    if n < 3:
        return spike
    qs = q[idx]
    taken = np.zeros(n, bool)
    for L in range(1, max_run + 1):
        if n < L + 2:
            break
        i = np.arange(1, n - L)
        prev, nxt = qs[i - 1], qs[i + L]
        cond = _angle(prev, nxt) < thr
        for k in range(L):
            run = qs[i + k]
            cond &= (_angle(prev, run) > thr) & (_angle(nxt, run) > thr)
        for k in range(L):
            cond &= ~taken[i + k]
        for k in range(L):
            taken[i[cond] + k] = True
    spike[idx[taken]] = True
    return spike


def _vector_spikes(x: np.ndarray, ok: np.ndarray, floor: float, k: float, max_run: int) -> np.ndarray:
    """Samples of ``x (T, 3)`` (among ``ok``) departing from the running median (runs <= max_run)."""
    idx = np.nonzero(ok)[0]
    spike = np.zeros(len(x), bool)
    if len(idx) < 2 * max_run + 3:
        return spike
    xs = x[idx]
    w = 2 * max_run + 1
    med = median_filter(xs, size=(w, 1), mode="nearest")
    r = np.linalg.norm(xs - med, axis=-1)
    scale = 1.4826 * float(np.median(r))
    cand = r > max(floor, k * scale)
    if not cand.any():
        return spike
    # keep candidate runs no longer than max_run (longer ones are events, not outliers)
    edges = np.diff(np.concatenate([[0], cand.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    for a, b in zip(starts, ends):
        if b - a <= max_run:
            spike[idx[a:b]] = True
    return spike


def _startup(q: np.ndarray, ok: np.ndarray, thr: float, p: CleanParams) -> int:
    """Number of leading start-up frames of one sensor (0 when it is fine from frame 0)."""
    T = len(q)
    lim = min(T, p.startup_max + p.settle)
    if lim == 0:
        return 0
    step = np.full(lim, np.inf)
    step[1:] = _angle(q[:lim - 1], q[1:lim])
    good = ok[:lim].copy()
    cont = np.zeros(lim, bool)                   # sample t continues from t-1
    cont[1:] = good[1:] & good[:-1] & (step[1:] <= thr)

    def settled_from(t0):
        for t in range(t0, min(p.startup_max, lim - p.settle) + 1):
            if good[t] and cont[t + 1:t + p.settle].all():
                return t
        return None

    t0 = settled_from(0)
    if t0 is None:
        return 0
    # a frozen prefix (exact repeats) that ends in a jump is a placeholder, not a pose
    while True:
        t1 = t0 + 1
        while t1 < min(lim, p.startup_max + 1) and good[t1] and np.array_equal(q[t1], q[t0]):
            t1 += 1
        if t1 - t0 < 2 or t1 >= min(lim, p.startup_max + 1) or not good[t1] or step[t1] <= thr:
            return t0
        nxt = settled_from(t1)
        if nxt is None:
            return t0
        t0 = nxt


def _invalid_samples(chans: dict, s: int, absent: list, valid: np.ndarray | None, p: CleanParams):
    """``(bad, norm)`` for sensor ``s`` of :func:`clean_imu`'s channels: ``bad`` maps each
    present channel to its ``(T,)`` invalid samples (an absent channel has none), ``norm (T,)`` the
    quaternion norms; ``valid (T,)`` or None are the reader's packet flags."""
    q = np.asarray(chans["quat"][:, s], float)
    T = len(q)
    with np.errstate(invalid="ignore"):
        nq = np.linalg.norm(q, axis=-1)
        bad_q = ~np.isfinite(nq) | (np.abs(nq - 1.0) > p.norm_tol)
        if p.identity_invalid:
            bad_q |= np.all(q == np.array([1.0, 0.0, 0.0, 0.0]), axis=-1)
        if valid is not None:
            lost = ~np.asarray(valid, bool)
            if absent:   # the reader's flag also fires on the absent channel's NaN
                lost &= ~np.all([np.isfinite(np.asarray(chans[c][:, s], float)).all(-1)
                                 for c in chans if chans[c] is not None and c not in absent], axis=0)
            bad_q |= lost
        bad = {"quat": bad_q}
        for c, x in chans.items():
            if c == "quat" or x is None:
                continue
            v = np.asarray(x[:, s], float)
            if c in absent:
                bad[c] = np.zeros(T, bool)
            elif c == "acc":
                bad[c] = ~np.isfinite(v).all(-1) | np.all(v == 0, -1) | (np.abs(v) > p.acc_max).any(-1)
            elif c == "gyro":
                bad[c] = ~np.isfinite(v).all(-1) | (np.abs(v) > p.gyro_max).any(-1)
            else:
                bad[c] = ~np.isfinite(v).all(-1)
    return bad, nq


def _spike_samples(chans: dict, s: int, qn: np.ndarray, bad: dict, absent: list, thr: float,
                   p: CleanParams) -> dict:
    """Isolated outliers ``(T,)`` of each present channel of sensor ``s`` (``qn (T, 4)``: its unit
    quaternions, NaN where invalid; ``thr`` the jump threshold in radians)."""
    T = len(qn)
    spikes = {"quat": _quat_spikes(qn, ~bad["quat"], thr, p.max_run)}
    floors = {"acc": p.acc_spike, "gyro": p.gyro_spike, "mag": p.mag_spike}
    for c in ("acc", "gyro", "mag"):
        if chans[c] is not None:
            spikes[c] = np.zeros(T, bool) if c in absent else \
                _vector_spikes(np.asarray(chans[c][:, s], float), ~bad[c], floors[c], p.spike_k, p.max_run)
    return spikes


def _rate(chans: dict, s: int, qn: np.ndarray, absent: list) -> np.ndarray:
    """Angular rate ``(T, 3)`` of sensor ``s``: its gyro, else the orientation's finite difference
    (rad/frame, sensor frame; NaN where a quaternion is invalid)."""
    g = chans["gyro"]
    if g is not None and "gyro" not in absent:
        return np.asarray(g[:, s], float)
    w = np.full(qn.shape[:1] + (3,), np.nan)
    if len(qn) > 1:
        w[1:] = cv.quat_to_rotvec(cv.quat_canonical(cv.quat_mul(cv.quat_conj(qn[:-1]), qn[1:])))
    return w


def _departure(x: np.ndarray, max_run: int) -> np.ndarray:
    """``x (T, 3)`` minus its running median over ``2 max_run + 1`` samples (NaN kept)."""
    return x - median_filter(np.nan_to_num(x), size=(2 * max_run + 1, 1), mode="nearest")


def _impacts(chans: dict, s: int, qn: np.ndarray, spikes: dict, absent: list, p: CleanParams) -> dict:
    """The acc / gyro spike samples of sensor ``s`` that are physically consistent impacts (see
    :class:`CleanParams` ``keep_impacts``), ``{channel: (T,) bool}``."""
    T = len(qn)
    out = {c: np.zeros(T, bool) for c in ("acc", "gyro")}
    if not p.keep_impacts or chans["acc"] is None or "acc" in absent:
        return out
    acc = np.asarray(chans["acc"][:, s], float)
    rate = _rate(chans, s, qn, absent)
    step = np.full(T, np.nan)
    step[1:] = np.linalg.norm(np.diff(rate, axis=0), axis=-1)
    ok = np.isfinite(step)
    step_thr = max(p.impact_rate_step, p.impact_k * 1.4826 * float(np.median(step[ok]))) if ok.any() else np.inf
    d_acc = _departure(acc, p.max_run)
    for c in ("acc", "gyro"):
        m = spikes.get(c)
        if m is None or not m.any():
            continue
        x = acc if c == "acc" else rate
        d = d_acc if c == "acc" else _departure(x, p.max_run)
        edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
        for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            lo, hi = max(a - 1, 0), min(b + 1, T)
            if c == "acc":
                other = np.nanmax(step[lo:hi + 1 if hi < T else hi], initial=0.0) > step_thr
            else:
                other = np.nanmax(np.linalg.norm(d_acc[lo:hi], axis=-1), initial=0.0) > 0.5 * p.acc_spike
            k = a + int(np.argmax(np.linalg.norm(d[a:b], axis=-1)))
            peak = d[k]
            u = peak / max(float(np.linalg.norm(peak)), 1e-12)
            nb = [t for t in (a - 1, b) if 0 <= t < T]
            ramp = any(float(d[t] @ u) >= p.impact_ramp * float(np.linalg.norm(peak)) for t in nb)
            if other or ramp:
                out[c][a:b] = True
    return out


def _report_sensor(rep: StreamReport, name: str, qn: np.ndarray, start: np.ndarray, bad: dict,
                   any_bad: np.ndarray, spikes: dict, thr: float, p: CleanParams) -> None:
    """Fill in one sensor's start-up, invalid samples, outliers and jumps that stay."""
    n0 = int(start.sum())
    if n0:
        rep.startup[name] = n0
    inval = np.nonzero(any_bad & ~start)[0]
    if len(inval):
        rep.invalid[name] = [int(t) for t in inval]
    outl = sorted((int(t), c) for c, m in spikes.items() for t in np.nonzero(m & ~start & ~bad[c])[0])
    if outl:
        rep.outliers[name] = outl
    # jumps that stay: steps above the threshold between kept samples, after the start-up
    kept = ~start & ~bad["quat"] & ~spikes["quat"]
    ki = np.nonzero(kept)[0]
    if len(ki) > 1:
        st = _angle(qn[ki[:-1]], qn[ki[1:]])
        # a discontinuity: large, and `jump_ratio` times the steps around it (fast but
        # smooth motion has neighbouring steps of the same size)
        nb = median_filter(st, size=5, mode="nearest")
        j = ki[1:][(st > thr) & (st > p.jump_ratio * nb)]
        if len(j):
            rep.jumps[name] = [int(t) for t in j]


def _repair(out: dict, chans: dict, s: int, qn: np.ndarray, start: np.ndarray, bad: dict, spikes: dict,
            absent: list) -> np.ndarray:
    """Repair, in the copies ``out``, sensor ``s``'s start-up, invalid and spike samples of every
    present channel (slerp for the quaternion, linear for vectors); returns the repaired ``(T,)``."""
    fix_any = np.zeros(len(qn), bool)
    for c, x in out.items():
        if x is None or c in absent:
            continue
        fix = start | bad[c] | spikes[c]
        if not fix.any():
            continue
        src = qn if c == "quat" else np.asarray(chans[c][:, s], float)
        keep = ~fix
        if not keep.any():
            continue
        filled = slerp_fill(np.nan_to_num(src), fix) if c == "quat" else lerp_fill(np.nan_to_num(src), fix)
        x[fix, s] = filled[fix].astype(x.dtype, copy=False)
        fix_any |= fix
    return fix_any


def _check_shapes(quat: np.ndarray, acc: np.ndarray, gyro, mag) -> None:
    """``ValueError`` unless ``quat`` is ``(T, S, 4)`` and ``acc``, ``gyro``, ``mag`` (or None) ``(T, S, 3)``."""
    if quat.ndim != 3 or quat.shape[-1] != 4 or acc.shape != quat.shape[:2] + (3,):
        raise ValueError(f"quat must be (T, S, 4) and acc (T, S, 3), got {quat.shape} and {acc.shape}")
    T, S = quat.shape[:2]
    for nm, x in (("gyro", gyro), ("mag", mag)):
        if x is not None and np.shape(x) != (T, S, 3):
            raise ValueError(f"{nm} must be ({T}, {S}, 3), got {np.shape(x)}")


def _clean_sensor(chans: dict, out: dict, valid_out: np.ndarray, s: int, name: str, valid_s, thr: float,
                  p: CleanParams, rep: StreamReport) -> None:
    """:func:`clean_imu` for sensor ``s``: flags, impacts kept, repairs into ``out`` and ``valid_out``."""
    q = np.asarray(chans["quat"][:, s], float)
    # a vector channel with no finite value at all is absent (an export without gyro/mag), not lost
    absent = [c for c in ("acc", "gyro", "mag") if chans[c] is not None and not np.isfinite(chans[c][:, s]).any()]
    if absent:
        rep.absent[name] = absent
    bad, nq = _invalid_samples(chans, s, absent, valid_s, p)
    bad_q = bad["quat"]
    any_bad = np.any(list(bad.values()), axis=0)
    qn = np.where(bad_q[:, None], np.nan, q / np.where(nq > 0, nq, 1.0)[:, None])
    if bad_q.all():
        rep.dead.append(name)
        valid_out[:, s] = False
        return
    spikes = _spike_samples(chans, s, qn, bad, absent, thr, p)
    impacts = _impacts(chans, s, qn, spikes, absent, p)
    for c, m in impacts.items():
        if m.any():
            spikes[c] = spikes[c] & ~m
            rep.impacts.setdefault(name, []).extend((int(t), c) for t in np.nonzero(m)[0])
    if name in rep.impacts:
        rep.impacts[name].sort()
    n0 = _startup(qn, ~any_bad & ~np.any(list(spikes.values()), axis=0), thr, p)
    start = np.zeros(len(q), bool)
    start[:n0] = True
    _report_sensor(rep, name, qn, start, bad, any_bad, spikes, thr, p)
    fix_any = _repair(out, chans, s, qn, start, bad, spikes, absent)
    valid_out[:, s] = ~(fix_any | any_bad)
    rep.repaired += int(fix_any.sum())


def clean_imu(quat: np.ndarray, acc: np.ndarray, gyro: np.ndarray | None = None, mag: np.ndarray | None = None,
              *, valid: np.ndarray | None = None, names: tuple[str, ...] | None = None,
              params: CleanParams | None = None, report: StreamReport | None = None) -> CleanedImu:
    """Detect and repair start-up glitches, invalid samples and isolated outliers of an IMU stream.

    Args:
        quat: ``(T, S, 4)`` w x y z, sensor -> Xsens global.
        acc: ``(T, S, 3)`` m/s², sensor frame, gravity included.
        gyro, mag: ``(T, S, 3)`` rad/s / normalised, or None.
        valid: optional ``(T, S)`` bool of samples already known good (False = lost).
        names: sensor names for the report (default :data:`totalcap.sim.core.topology.TC_SENSORS` or ``sensor<i>``).
        params: thresholds, :class:`CleanParams`.
        report: a :class:`StreamReport` to fill in (default: a new one).

    Returns:
        :class:`CleanedImu` ``(quat, acc, gyro, mag, valid (T, S) bool, report)``: copies of the
        inputs with flagged samples repaired (quaternions by slerp, vectors linearly, between the
        nearest good samples of the same sensor; leading ones hold the first good sample);
        ``valid`` is False on every repaired sample and every sample that was invalid on input.
        Unflagged samples are bit-identical to the input.
    """
    p = params or CleanParams()
    quat = np.asarray(quat)
    acc = np.asarray(acc)
    _check_shapes(quat, acc, gyro, mag)
    T, S = quat.shape[:2]
    if names is None:
        names = TC_SENSORS if S == len(TC_SENSORS) else tuple(f"sensor{i + 1}" for i in range(S))
    rep = report if report is not None else StreamReport()
    thr = np.radians(p.jump_deg)
    chans = {"quat": quat, "acc": acc, "gyro": gyro, "mag": mag}
    out = {k: (None if v is None else np.array(v, copy=True)) for k, v in chans.items()}
    if valid is not None and np.shape(valid) != (T, S):
        raise ValueError(f"valid must be ({T}, {S}), got {np.shape(valid)}")
    valid_out = np.ones((T, S), bool)

    for s in range(S):
        _clean_sensor(chans, out, valid_out, s, names[s], None if valid is None else valid[:, s], thr, p, rep)
    return CleanedImu(out["quat"], out["acc"], out["gyro"], out["mag"], valid_out, rep)


def clean_imu_data(imu, params: CleanParams | None = None, report: StreamReport | None = None):
    """:func:`clean_imu` on an :class:`totalcap.sim.formats.totalcapture.ImuData` (or anything with
    ``names, quat, acc, gyro, mag, valid``) -> ``(cleaned ImuData, StreamReport)``."""
    from dataclasses import replace

    r = clean_imu(imu.quat, imu.acc, imu.gyro, imu.mag, valid=imu.valid, names=tuple(imu.names),
                  params=params, report=report)
    return replace(imu, quat=r.quat, acc=r.acc, gyro=r.gyro, mag=r.mag, valid=r.valid), r.report


# ---------------------------------------------------------------------------
# Lag between the IMU and the ground truth
# ---------------------------------------------------------------------------
@dataclass
class LagEstimate:
    """Result of :func:`estimate_lag`.

    Attributes:
        frames: the lag, frames: IMU frame ``j + frames`` is ground-truth frame ``j`` (both
            streams indexed from their first frame, i.e. the ``'start'`` rule's offset).
        subframe: the lag refined by a parabola through the correlation peak, frames (a lag
            a whole frame cannot express; also any mechanical lag of the sensor, e.g. soft tissue).
        corr: correlation of the angular speeds at that lag (1 = identical shape).
        runner_up: the best correlation at any other lag (ambiguity when close to ``corr``).
        curve: lag -> correlation over the lags searched.
        method: ``'orientation'`` (``gt_ori``) or ``'positions'`` (segment directions of ``gt_pos``).
        sensors: sensors used.
    """

    frames: int
    subframe: float
    corr: float
    runner_up: float
    curve: dict
    method: str
    sensors: tuple

    def to_dict(self) -> dict:
        return {"frames": int(self.frames), "subframe": round(float(self.subframe), 3), "corr": round(float(self.corr), 4),
                "runner_up": round(float(self.runner_up), 4), "method": self.method,
                "searched": [int(min(self.curve)), int(max(self.curve))], "sensors": list(self.sensors)}


def angular_speed(quat: np.ndarray, fps: float = 60.0) -> np.ndarray:
    """``quat (T, N, 4)`` w x y z -> angular speed ``(T-1, N)`` rad/s between consecutive frames
    (NaN where either sample is non-finite)."""
    q = np.asarray(quat, float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / n
        return _angle(q[:-1], q[1:]) * fps


def direction_speed(vec: np.ndarray, fps: float = 60.0) -> np.ndarray:
    """Directions ``(T, N, 3)`` (any length) -> their angular speed ``(T-1, N)`` rad/s. Rotation
    about the direction itself is invisible."""
    v = np.asarray(vec, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        d = np.clip(np.sum(v[:-1] * v[1:], -1), -1.0, 1.0)
        return np.arccos(d) * fps


def segment_vectors(gt_pos: np.ndarray, bones: tuple[str, ...], joints: tuple[str, ...] = TC_JOINTS):
    """Vectors that turn with each bone, from joint positions ``(T, J, 3)``: for a bone with
    several children the vector between its last two (Hips: RightUpLeg -> LeftUpLeg, Spine3:
    RightShoulder -> LeftShoulder), with one child the bone itself (joint -> child). Bones
    without a child (Head, feet) have none. Returns ``(vectors (T, N, 3), bones used)``."""
    pos = np.asarray(gt_pos, float)
    vecs, used = [], []
    for b in bones:
        kids = [j for j in joints if TC_PARENTS.get(j) == b]
        if len(kids) >= 2:
            v = pos[:, joints.index(kids[-1])] - pos[:, joints.index(kids[-2])]
        elif len(kids) == 1:
            v = pos[:, joints.index(kids[0])] - pos[:, joints.index(b)]
        else:
            continue
        vecs.append(v)
        used.append(b)
    return (np.stack(vecs, 1) if vecs else np.zeros((len(pos), 0, 3))), tuple(used)


def _xcorr(a: np.ndarray, b: np.ndarray, lags, min_pairs: int) -> dict:
    """Pooled correlation of per-series standardised ``a[j + L]`` and ``b[j]`` ((T, N) each) per lag."""
    def z(x):
        m = np.nanmean(x, 0)
        s = np.nanstd(x, 0)
        return (x - m) / np.where(s > 0, s, np.nan)

    a, b = z(a), z(b)
    out = {}
    for L in lags:
        lo, hi = max(0, -L), min(len(b), len(a) - L)
        if hi - lo < 2:
            continue
        x, y = a[lo + L:hi + L], b[lo:hi]
        m = np.isfinite(x) & np.isfinite(y)
        if m.sum() < min_pairs:
            continue
        x, y = x[m], y[m]
        x, y = x - x.mean(), y - y.mean()
        den = np.sqrt((x * x).sum() * (y * y).sum())
        out[int(L)] = float((x * y).sum() / den) if den > 0 else 0.0
    return out


def _smooth3(x: np.ndarray) -> np.ndarray:
    """Centred 3-tap mean along time (NaN-propagating; edges keep their value)."""
    y = x.copy()
    y[1:-1] = (x[:-2] + x[1:-1] + x[2:]) / 3.0
    return y


def estimate_lag(imu_quat: np.ndarray, *, gt_ori: np.ndarray | None = None, gt_pos: np.ndarray | None = None,
                 names: tuple[str, ...] = TC_SENSORS, valid: np.ndarray | None = None, max_lag: int = 10,
                 search: str = "start", fps: float = 60.0) -> LagEstimate:
    """Lag of the IMU stream behind the ground truth, by cross-correlating angular speeds.

    Args:
        imu_quat: ``(Ti, S, 4)`` w x y z (raw or cleaned; invalid samples are skipped).
        gt_ori: ``(Tg, 21, 4)`` w x y z global bone rotations (any frame: only their change
            counts), joints in ``TC_JOINTS`` order; preferred when given.
        gt_pos: ``(Tg, 21, 3)`` joint positions (used without ``gt_ori``: segment directions,
            see :func:`segment_vectors`; twist about a segment is invisible there).
        names: the IMU's sensor names (mapped to bones by :data:`totalcap.sim.core.topology.SENSOR_BONE`).
        valid: optional ``(Ti, S)`` bool.
        max_lag: lags searched, frames, either side of each hypothesis.
        search: ``'start'`` (lags around 0: the streams start together), ``'end'`` (around
            ``Ti - Tg``: they end together) or ``'both'``.

    Returns:
        :class:`LagEstimate`; ``frames`` is always the start-referenced offset (IMU frame
        ``j + frames`` = ground-truth frame ``j``), ready for ``align_streams(rule='auto')``
        and ``load_sequence(lag_frames=...)`` with ``align='start'``.
    """
    q = np.array(imu_quat, float, copy=True)
    if valid is not None:
        q[~np.asarray(valid, bool)] = np.nan
    sensors = [s for s in names if s in SENSOR_BONE]
    if gt_ori is not None:
        bones = tuple(SENSOR_BONE[s] for s in sensors)
        g = angular_speed(np.asarray(gt_ori)[:, [TC_JOINTS.index(b) for b in bones]], fps)
        method, used = "orientation", tuple(sensors)
    elif gt_pos is not None:
        vec, bones = segment_vectors(gt_pos, tuple(SENSOR_BONE[s] for s in sensors))
        used = tuple(s for s in sensors if SENSOR_BONE[s] in bones)
        g = direction_speed(vec, fps)
        method = "positions"
    else:
        raise ValueError("estimate_lag needs gt_ori or gt_pos")
    if not used:
        raise ValueError("no sensor maps to a bone usable for the lag")
    w = angular_speed(q[:, [list(names).index(s) for s in used]], fps)
    d0 = {"start": [0], "end": [len(q) - (len(g) + 1)], "both": [0, len(q) - (len(g) + 1)]}.get(search)
    if d0 is None:
        raise ValueError(f"search must be 'start', 'end' or 'both', got {search!r}")
    lags = sorted({c + k for c in d0 for k in range(-max_lag, max_lag + 1)})
    # the same 3-tap smoothing of both (no shift): per-sample orientation noise dominates |ω|
    w, g = _smooth3(w), _smooth3(g)
    curve = _xcorr(w, g, lags, min_pairs=max(30, len(used) * 10))
    if not curve:
        raise ValueError("the streams overlap too little to estimate a lag")
    best = max(curve, key=curve.get)
    others = [v for k, v in curve.items() if abs(k - best) > 1]
    sub = float(best)
    if best - 1 in curve and best + 1 in curve:
        ym, y0, yp = curve[best - 1], curve[best], curve[best + 1]
        den = ym - 2 * y0 + yp
        if den < 0:
            sub = best + 0.5 * (ym - yp) / den
    return LagEstimate(best, sub, curve[best], max(others) if others else float("nan"), curve, method, used)


# Alignment of streams of unequal length: :mod:`totalcap.sim.formats.alignment`
# (``Alignment``, ``align_streams`` and ``RULES`` are imported above).


# ---------------------------------------------------------------------------
# One call for a dataset reader
# ---------------------------------------------------------------------------
def prepare_streams(lengths: Mapping[str, int], *, imu=None, gt_ori: np.ndarray | None = None,
                    gt_pos: np.ndarray | None = None, rule: str = "start", lag: int = 0, clean: bool = True,
                    params: CleanParams | None = None, max_lag: int = 10, fps: float = 60.0):
    """Clean the IMU stream, measure its lag (``rule='auto'``) and align every stream.

    Args:
        lengths: stream -> frames in its file (``'gt'``, ``'gt_ori'``, ``'imu'``, ``'video'``).
        imu: the whole IMU stream (an ``ImuData``: ``names, quat, acc, gyro, mag, valid``) or None.
        gt_ori, gt_pos: the whole ground truth (for the lag), ``(Tg, 21, 4)`` / ``(Tg, 21, 3)``.
        rule: ``'start'``, ``'end'`` (with ``lag`` frames of IMU lag on top) or ``'auto'`` (the
            IMU lag measured against ``gt_ori``, else ``gt_pos``, among the ``'start'`` and ``'end'``
            hypotheses ± ``max_lag``; other streams follow ``'start'``; without ground truth or
            IMU, ``'start'`` with ``lag``, and a note says so).
        clean: run :func:`clean_imu` (start-up glitches, outliers, invalid samples).

    Returns:
        ``(Alignment, imu (cleaned, still whole: slice it with alignment.slices['imu']), StreamReport)``.
    """
    report = StreamReport()
    if imu is not None and clean:
        imu, report = clean_imu_data(imu, params, report)
    lags = {"imu": int(lag)} if "imu" in lengths else {}
    if rule == "auto":
        if imu is None or "imu" not in lengths or (gt_ori is None and gt_pos is None):
            report.notes.append("alignment 'auto' needs the IMU and the ground truth: aligned by 'start'"
                                f"{f' with lag {lag}' if lag else ''} instead")
            rule = "start"
        else:
            try:
                est = estimate_lag(imu.quat, gt_ori=gt_ori, gt_pos=None if gt_ori is not None else gt_pos,
                                   names=tuple(imu.names), valid=imu.valid, max_lag=max_lag, search="both", fps=fps)
            except ValueError as e:
                report.notes.append(f"alignment 'auto': no lag measured ({e}): aligned by 'start'")
                rule = "start"
            else:
                report.lag = est.to_dict()
                lags = {"imu": est.frames}
    al = align_streams(lengths, rule, lags, report=report)
    return al, imu, report


def load_clean_sequence(root, subject: str, seq: str, *, quat_order: str | None = None, align: str = "auto",
                        lag_frames: int = 0, clean: bool = True, max_lag: int = 10, load_mattes: bool = False,
                        gt_ori_convention: str = "auto"):
    """:func:`totalcap.sim.formats.totalcapture.load_sequence` with the streams prepared.

    The IMU stream is cleaned (``clean``: :func:`clean_imu`; a dataset without a manifest
    counts identity quaternions as invalid) and, for ``align='auto'``, its lag measured
    against the ground truth (± ``max_lag`` frames); see :func:`prepare_streams`. What was
    found is in :attr:`Sequence.streams` (a :class:`StreamReport`). ``gt_ori_convention``: the bone
    frames of the orientation file (see :func:`~totalcap.sim.formats.totalcapture.load_sequence`).
    """
    from totalcap.sim.formats import totalcapture as tc

    files = tc.read_sequence_files(root, subject, seq, quat_order=quat_order, gt_ori_convention=gt_ori_convention)
    if not files.lengths:
        return tc.aligned_sequence(files, None, load_mattes=load_mattes)
    al, imu, report = prepare_streams(files.lengths, imu=files.imu, gt_ori=files.gt_ori, gt_pos=files.gt_pos,
                                      rule=align, lag=int(lag_frames), clean=clean, max_lag=max_lag, fps=files.fps,
                                      params=CleanParams(identity_invalid=files.manifest is None))
    return tc.aligned_sequence(files, al, imu=imu, streams=report, load_mattes=load_mattes)
