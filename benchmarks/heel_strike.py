"""Heel-strike diagnostics: both playbacks of a motion (kinematic and physics) read by the foot
and shank accelerometers, per frame and at output rates up to the physics substeps', and the
peak ratios physics / kinematic over the reference's landings. Used by ``bench_physics.py``,
``scripts/plot_heel_strike.py`` and ``tests/studio/test_heel_strike_diagnostics.py``; not part of
the library (the generator never imports it). Import it with the benchmarks folder on
``sys.path``::

    sys.path.insert(0, "benchmarks")
    from heel_strike import accelerometer_traces_at

Units: m/s² (specific force, gravity included), s, Hz; sensor names of
:data:`totalcap.sim.core.topology.TC_SENSORS`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import totalcap.sim  # noqa: F401  (MUJOCO_GL before mujoco)
from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.physics import PhysicsConfig, PhysicsLog, PhysicsPlayback


def heel_strike_ratio(kinematic: np.ndarray, physics: np.ndarray, windows: list[tuple[int, int]]) -> float:
    """Mean over the landings of the peak of ``physics (T,)`` within each of ``windows``
    (:func:`totalcap.sim.studio.physics.landing_windows`), over the same mean for ``kinematic (T,)`` (e.g. accelerometer
    magnitudes, m/s², of the two playbacks of one motion); nan without a landing."""
    if not windows:
        return float("nan")
    k = np.mean([np.max(kinematic[a:b]) for a, b in windows])
    p = np.mean([np.max(physics[a:b]) for a, b in windows])
    return float(p / k)


def heel_strike_ratios(kinematic: np.ndarray, physics: np.ndarray, log: "PhysicsLog", feet,
                       windows: list | None = None) -> np.ndarray:
    """:func:`heel_strike_ratio` per column of ``kinematic, physics (T, S)`` (e.g. the
    accelerometer magnitudes of S sensors), over the landings of foot ``feet[s]`` (0 left,
    1 right) in ``log`` (:meth:`~totalcap.sim.studio.physics.PhysicsLog.landing_windows`, or ``windows``: per foot, spans of
    these samples): ``(S,)``."""
    wins = log.landing_windows() if windows is None else windows
    return np.array([heel_strike_ratio(kinematic[:, s], physics[:, s], wins[f]) for s, f in enumerate(feet)])


def accelerometer_traces(motion: Motion, sensors, shape=None, cfg: PhysicsConfig | None = None
                         ) -> tuple[np.ndarray, np.ndarray, "PhysicsPlayback"]:
    """Play ``motion`` kinematically (:func:`totalcap.sim.studio.playback.iter_playback`) and through physics,
    each on its own default humanoid of ``shape`` (:class:`~totalcap.sim.studio.humanoid.BodyShape`, default
    the default shape): ``(kinematic (T, S), physics (T, S), playback)`` — the clean
    accelerometer magnitudes (m/s², specific force) of ``sensors`` (S names of
    :data:`totalcap.sim.core.topology.TC_SENSORS`) per frame, and the finished :class:`PhysicsPlayback` (its
    ``log`` has the contacts and the summary; ``cfg`` its :class:`PhysicsConfig`). A motion
    that cannot be tracked raises :class:`PhysicsTrackingError`."""
    _, kin, phys, pb = accelerometer_traces_at(motion, sensors, (), shape, cfg)
    return kin, phys, pb


@dataclass
class RateTrace:
    """Accelerometer magnitudes of both playbacks of a motion at one output rate
    (:func:`accelerometer_traces_at`).

    Attributes:
        rate_hz: the output rate.
        t: ``(N,)`` the centre of each output interval, s from the motion's first frame.
        kinematic, physics: ``(N, S)`` |specific force| (m/s²), the velocity change over the
            interval divided by its length (what a strap-down integrator outputs at that rate).
    """

    rate_hz: float
    t: np.ndarray
    kinematic: np.ndarray
    physics: np.ndarray

    def windows(self, frame_windows: list[tuple[int, int]], fps: float) -> list[tuple[int, int]]:
        """Frame spans ``[a, b)`` (e.g. :meth:`~totalcap.sim.studio.physics.PhysicsLog.landing_windows`) as spans of this
        trace's samples: those whose centre lies in ``[(a − ½) / fps, (b − ½) / fps)``, the time
        the frames' own readings cover (at ``rate_hz = fps`` the same frames)."""
        tol = 1e-9 / fps
        out = []
        for a, b in frame_windows:
            i, j = np.searchsorted(self.t, [(a - 0.5) / fps - tol, (b - 0.5) / fps - tol])
            if j > i:
                out.append((int(i), int(j)))
        return out

    def heel_strike_ratios(self, log: "PhysicsLog", feet, fps: float) -> np.ndarray:
        """:func:`heel_strike_ratios` at this rate: ``(S,)``, column ``s`` over the landings of
        foot ``feet[s]`` (0 left, 1 right)."""
        return heel_strike_ratios(self.kinematic, self.physics, log, feet,
                                  [self.windows(w, fps) for w in log.landing_windows()])


def strapdown(acc: np.ndarray, n: int) -> np.ndarray:
    """Means of ``acc (N, ...)`` over consecutive blocks of ``n`` samples: ``(N // n, ...)`` (a
    strap-down integrator's output, Δv / Δt, from accelerometer samples at ``n`` × its rate;
    a trailing partial block is dropped)."""
    N = (len(acc) // n) * n
    return np.asarray(acc)[:N].reshape(N // n, n, *np.shape(acc)[1:]).mean(axis=1)


def kinematic_strapdown(site_pos: np.ndarray, fps: float, t0: np.ndarray, t1: np.ndarray,
                        gravity: float = cv.GRAVITY) -> np.ndarray:
    """|specific force| ``(N, S)`` that an accelerometer at world positions ``site_pos (T, S, 3)``
    (m, one row per frame at ``fps``) outputs over the intervals ``[t0, t1]`` (s from the first
    frame, within the clip): the velocity change of the C² cubic spline through the frames over
    the interval divided by its length, less gravity (specific force: a body at rest reads
    ``gravity``). The frames fix the motion only at 1 / fps; the spline is its smoothest
    continuation between them (kinematic playback at a rate above the frame rate)."""
    from scipy.interpolate import CubicSpline

    t = np.arange(len(site_pos)) / fps
    v = CubicSpline(t, np.asarray(site_pos, float), axis=0).derivative()
    t0, t1 = np.asarray(t0, float), np.asarray(t1, float)
    a = (v(t1) - v(t0)) / (t1 - t0)[:, None, None]
    a[..., 2] += gravity
    return np.linalg.norm(a, axis=-1)


def accelerometer_traces_at(motion: Motion, sensors, rates, shape=None, cfg: PhysicsConfig | None = None
                            ) -> tuple[dict, np.ndarray, np.ndarray, "PhysicsPlayback"]:
    """:func:`accelerometer_traces` and the same at other output ``rates`` (Hz): ``(traces,
    kinematic (T, S), physics (T, S), playback)``, ``traces[rate]`` a :class:`RateTrace`.

    Physics at a rate is the strap-down output of its substeps' accelerometer readings
    (:func:`strapdown`; the substep rate, 2880 Hz at 60 fps, is the highest: the accelerometer
    as the simulation samples it); kinematic playback at a rate is :func:`kinematic_strapdown`
    of the sensor sites' positions per frame. A rate must divide the substep rate (``fps ·
    substeps``); an interval is kept where both are defined (within the clip), so at ``rate =
    fps`` the physics samples are the frames' own readings, the first and last frame left out.
    """
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.playback import iter_playback

    rates = tuple(float(r) for r in rates)
    hp = compile_humanoid(shape)
    pb = PhysicsPlayback(hp, motion, cfg, record_substeps=bool(rates))
    fps, k = pb.fps, pb.substeps
    blocks = {}                                          # rate -> substeps per output interval
    for r in rates:
        n = fps * k / r if r > 0 else 0.5
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            ok = [fps * k / m for m in range(1, k + 1) if k % m == 0]
            raise ValueError(f"output rate {r:g} Hz: the physics substeps come at {fps * k:g} Hz and a "
                             f"rate must divide it (e.g. {', '.join(f'{x:g}' for x in ok)})")
        blocks[r] = int(round(n))
    h = compile_humanoid(shape)
    sid = [h.model.site(f"imu_{s}").id for s in sensors]
    kin, pos = [], []
    for _, d in iter_playback(h, motion):
        kin.append([np.linalg.norm(h.sensor(d, s, "acc")) for s in sensors])
        if rates:
            pos.append(d.site_xpos[sid].copy())
    phys = np.array([[np.linalg.norm(hp.sensor(d, s, "acc")) for s in sensors] for _, d in pb])
    kin = np.array(kin).reshape(-1, len(sensors))
    phys = phys.reshape(-1, len(sensors))
    traces = {}
    if rates:
        sub_t0, sub = pb.substep_accelerometers(sensors)
        dt = 1.0 / (fps * k)
        T = len(pos)
        for r, n in blocks.items():
            t0 = sub_t0 + np.arange(len(sub) // n) * n * dt
            t1 = t0 + n * dt
            keep = (t0 >= -1e-9 / fps) & (t1 <= (T - 1) / fps + 1e-9 / fps)
            p = np.linalg.norm(strapdown(sub, n), axis=-1)[keep]
            kk = kinematic_strapdown(np.array(pos), fps, t0[keep], t1[keep], float(-hp.model.opt.gravity[2])) \
                if keep.any() else np.zeros((0, len(sensors)))
            traces[r] = RateTrace(r, (t0[keep] + t1[keep]) / 2, kk, p)
    return traces, kin, phys, pb
