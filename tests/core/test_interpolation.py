"""The quaternion gap filler and resampler against an analytic oracle.

The oracle: a constant-rate rotation about a fixed axis, ``q(t) = (cos(ωt/2), sin(ωt/2) n)``,
whose slerp between any two of its samples lies on the same rotation at the intermediate
time (slerp is exactly constant-rate along the arc). Float64 arithmetic gives about 1e-15;
the tolerance 1e-9 is the one asked for such a fill.
"""
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.interpolation import lerp_fill, slerp_at, slerp_fill

TOL = 1e-9


def _rotation(t, omega=0.1, axis=(1.0, -2.0, 0.5)):
    """Constant-rate rotation about ``axis`` (normalised) at ``omega`` rad per unit of ``t``."""
    t = np.asarray(t, float)
    return cv.axis_angle_to_quat(np.broadcast_to(np.asarray(axis), t.shape + (3,)), omega * t)


def _same_rotation(a, b):
    """Largest difference between a and b up to the q/-q sign, per sample."""
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))


@pytest.fixture
def stream():
    rng = np.random.default_rng(19)
    T = 50
    q = _rotation(np.arange(T))
    lost = rng.random(T) < 0.4
    lost[:3] = True          # a leading gap
    lost[-4:] = True         # a trailing gap
    lost[20:28] = True       # a long gap: 8 samples, under 180° of rotation (the shorter arc is the true one)
    return q, lost


def test_slerp_fill_matches_the_analytic_rotation(stream):
    q, lost = stream
    out = slerp_fill(q, lost)
    kept = np.nonzero(~lost)[0]
    inner = lost & (np.arange(len(q)) > kept[0]) & (np.arange(len(q)) < kept[-1])
    assert np.abs(out[inner] - q[inner]).max() < TOL
    np.testing.assert_array_equal(out[~lost], q[~lost])
    # ends hold the nearest kept sample
    assert np.abs(out[: kept[0]] - q[kept[0]]).max() < TOL
    assert np.abs(out[kept[-1] + 1:] - q[kept[-1]]).max() < TOL


def test_slerp_fill_takes_the_shorter_arc_whatever_the_signs(stream):
    q, lost = stream
    rng = np.random.default_rng(3)
    sign = rng.choice([-1.0, 1.0], size=(len(q), 1))
    flipped = q * sign
    out = slerp_fill(flipped, lost)
    np.testing.assert_array_equal(out[~lost], flipped[~lost])
    kept = np.nonzero(~lost)[0]
    inner = lost & (np.arange(len(q)) > kept[0]) & (np.arange(len(q)) < kept[-1])
    assert _same_rotation(out[inner], q[inner]).max() < TOL
    # a filled sample carries the sign of the kept sample before it (or of the first kept one)
    for i in np.nonzero(lost)[0]:
        before = kept[kept < i]
        ref = flipped[before[-1]] if len(before) else flipped[kept[0]]
        assert np.dot(out[i], ref) > 0


def test_slerp_fill_edge_cases():
    q = _rotation(np.arange(6))
    np.testing.assert_array_equal(slerp_fill(q, np.zeros(6, bool)), q)
    nothing = slerp_fill(np.full((4, 4), np.nan), np.ones(4, bool))
    assert np.isnan(nothing).all()
    one = np.ones(6, bool)
    one[2] = False
    out = slerp_fill(q, one)
    assert np.abs(out - q[2]).max() < TOL


def test_slerp_at_resamples_between_samples():
    t = np.cumsum(np.random.default_rng(1).uniform(0.2, 1.0, 30))
    q = _rotation(t)
    t_out = np.linspace(t[0] - 1.0, t[-1] + 1.0, 200)
    out = slerp_at(t, q, t_out)
    inside = (t_out >= t[0]) & (t_out <= t[-1])
    assert np.abs(out[inside] - _rotation(t_out[inside])).max() < TOL
    assert np.abs(out[t_out < t[0]] - q[0]).max() < TOL
    assert np.abs(out[t_out > t[-1]] - q[-1]).max() < TOL
    with pytest.raises(ValueError):
        slerp_at(t[:0], q[:0], t_out)


def test_lerp_fill_is_exact_on_lines():
    T = 40
    x = np.stack([np.arange(T) * 0.5 - 3.0, np.full(T, 2.0), -0.25 * np.arange(T)], axis=1)
    lost = np.random.default_rng(5).random(T) < 0.5
    lost[:2] = lost[-2:] = True
    out = lerp_fill(x, lost)
    kept = np.nonzero(~lost)[0]
    inner = lost & (np.arange(T) > kept[0]) & (np.arange(T) < kept[-1])
    assert np.abs(out[inner] - x[inner]).max() < 1e-12
    np.testing.assert_array_equal(out[: kept[0]], np.broadcast_to(x[kept[0]], (kept[0], 3)))
    np.testing.assert_array_equal(out[kept[-1] + 1:], np.broadcast_to(x[kept[-1]], (T - 1 - kept[-1], 3)))
