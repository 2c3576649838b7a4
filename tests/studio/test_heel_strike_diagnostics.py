"""Heel-strike diagnostics (``benchmarks/heel_strike.py``): both playbacks' accelerometers at the
reference's landings, per frame and above the frame rate, the strap-down outputs, the peak ratios.

Default run (~20 s with ``walk_run``, shared with ``test_physics.py``):
``python -m pytest -q tests/studio/test_heel_strike_diagnostics.py``."""
import numpy as np
import pytest

from heel_strike import accelerometer_traces_at, heel_strike_ratio, heel_strike_ratios, kinematic_strapdown
from totalcap.sim.studio.humanoid import compile_humanoid
from totalcap.sim.studio.physics import PhysicsConfig

SENSORS = ("L_Foot", "L_LowLeg", "R_Foot", "R_LowLeg")


def _ratios(kin, phys, pb):
    """Heel-strike peak ratios physics / kinematic ``(foot, shank)``, mean of the two sides."""
    r = heel_strike_ratios(kin, phys, pb.log, (0, 0, 1, 1))          # SENSORS: L foot, L shank, R ...
    return float(np.nanmean(r[[0, 2]])), float(np.nanmean(r[[1, 3]]))


def test_procedural_landings_read_the_references_own_stop(walk_run):
    """The procedural reference stops its heel at the floor itself (within a frame or two,
    ``scripts/landing_kinematics.py``), so kinematic playback already sees its heel strikes and at
    60 Hz (Delta v / Delta t over a frame in both modes) physics must read the same peaks: neither
    miss the impact nor invent one (measured 1.00 foot, 0.92 shank)."""
    kin, phys, _, pb = walk_run
    foot, shank = _ratios(kin, phys, pb)
    assert 0.9 < foot < 1.15 and 0.9 < shank < 1.15


def test_heel_strikes_above_the_frame_rate(walk_run):
    """At output rates above the frame rate (the strap-down output of the physics substeps'
    readings, and of the spline through the kinematic frames) the floor's stop, a few ms long,
    reads above the reference's, which the frames spread over 1/60 s; at 60 and 120 Hz both
    playbacks read the same velocity change (measured 0.99 / 0.89 at 60 Hz, 1.00 / 0.88 at
    120 Hz, 3.43 / 1.68 at 960 Hz; there 5.01 / 2.28 with 16 substeps a frame and 3.48 / 1.73
    with 64: that figure depends on the timestep and the contact's stiffness, the 60 Hz one
    does not)."""
    kin, phys, _, pb = walk_run
    tr = pb.traces
    # at the frame rate the strap-down output of the substeps is the frames' own reading
    i = np.round(tr[60.0].t * 60.0).astype(int)
    np.testing.assert_allclose(tr[60.0].physics, phys[i], atol=1e-9)
    assert len(i) == len(phys) - 2 and i[0] == 1                     # the first and last frame left out
    r = {rate: _rate_ratios(tr[rate], pb) for rate in (60.0, 120.0, 960.0)}     # (foot, shank)
    assert 0.9 < r[60.0][0] < 1.15 and 0.8 < r[60.0][1] < 1.15
    assert 0.9 < r[120.0][0] < 1.2 and 0.8 < r[120.0][1] < 1.15
    assert r[960.0][0] > 2.0 and r[960.0][1] > 1.3


def test_procedural_heel_strike_ratio_does_not_depend_on_the_timestep(walk_run):
    """The 60 Hz heel-strike ratio of the procedural walk is the velocity change over the frame,
    the same in both playbacks whatever the timestep: with 16 substeps a frame (three times the
    default timestep; the controller at the same 960 Hz) it moves by less than 0.05 (measured
    1.00-1.01 / 0.92 at 16, 32, 48 and 64). (The mocap walks' ratios do depend on it at 16:
    ``benchmarks/bench_physics.py --table --substeps 16``.)"""
    from totalcap.sim.studio.motions.walking import walking

    kin, phys, _, pb = walk_run
    h = compile_humanoid()
    mo = walking(h.skeleton, np.random.default_rng(0), seconds=7.0, stops=False).slice(150, 390)
    assert (pb.substeps, pb.control_every) == (48, 3)
    kin16, phys16, pb16 = accelerometer_traces_at(mo, SENSORS, (), cfg=PhysicsConfig(substeps=16))[1:]
    assert (pb16.substeps, pb16.control_every) == (16, 1)
    np.testing.assert_allclose(_ratios(kin16, phys16, pb16), _ratios(kin, phys, pb), atol=0.05)


def _rate_ratios(trace, pb):
    r = trace.heel_strike_ratios(pb.log, (0, 0, 1, 1), 60.0)
    return float(np.nanmean(r[[0, 2]])), float(np.nanmean(r[[1, 3]]))


def test_kinematic_strapdown_analytic():
    """A point bobbing z = A sin(ωt) sampled at 60 Hz: over [t0, t1] the strap-down output is the
    velocity change over the interval, Aω (cos ωt1 − cos ωt0) / (t1 − t0), plus gravity (the spline
    is within 0.1 % of the peak, 1 Hz motion); a point at rest reads gravity."""
    A, w, fps = 0.05, 2 * np.pi * 1.0, 60.0
    t = np.arange(121) / fps
    pos = np.zeros((121, 2, 3))
    pos[:, 0, 2] = A * np.sin(w * t)
    pos[:, 1] = [0.3, 0.2, 0.1]
    t0 = np.linspace(0.5, 1.4, 37)
    t1 = t0 + 1 / 480.0
    got = kinematic_strapdown(pos, fps, t0, t1)
    want = 9.81 + A * w * (np.cos(w * t1) - np.cos(w * t0)) / (t1 - t0)
    np.testing.assert_allclose(got[:, 0], np.abs(want), atol=1e-3 * A * w * w)
    np.testing.assert_allclose(got[:, 1], 9.81, atol=1e-12)


def test_heel_strike_ratio_analytic():
    """The peak of each signal within the landing windows (the windows of
    ``test_physics.py::test_landings_touchdowns_and_stance_skate_analytic``); none: nan."""
    kin = np.full(40, 10.0)
    phys = np.full(40, 10.0)
    phys[17] = 40.0                                            # the floor's stop, after the contact
    kin[10] = 20.0                                             # the reference's own deceleration
    phys[30] = 99.0                                            # outside every window: not a heel strike
    assert heel_strike_ratio(kin, phys, [(9, 19)]) == pytest.approx(40 / 20)
    assert np.isnan(heel_strike_ratio(kin, phys, []))
