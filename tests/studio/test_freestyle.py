"""The procedural freestyle motion (totalcap.sim.studio.motions.freestyle) on the floor: the root's
velocity is continuous where the support passes from one foot to the other, a foot on the floor
stands still, no foot goes through it, and the physics playback follows it without falling.

Default run: the kinematic checks (~20 s). ``@pytest.mark.slow``: freestyle1 in physics playback on
the heavy subject shape (~1-3 min): ``python -m pytest -q -m slow tests/studio/test_freestyle.py``."""
import numpy as np
import pytest

from totalcap.sim.core.skeleton import forward_kinematics
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES
from totalcap.sim.studio.motions import library
from totalcap.sim.studio.motions._common import body_of
from totalcap.sim.studio.motions.freestyle import sole_points

NAMES = ["freestyle1", "freestyle2", "freestyle3"]


@pytest.fixture(scope="module", params=["default", "tall_slim"])
def drawn(request):
    """``(body, {name: Motion})``: the three freestyle motions, seed 3, 12 s, on a subject's skeleton."""
    sk = SUBJECT_SHAPES[request.param].skeleton()
    return body_of(sk), library(3, 12.0, sk, names=NAMES)


def test_root_velocity_is_continuous_through_support_changes(drawn):
    """The body moves about its supporting foot; where the support passes to the other foot the
    root's velocity changes over about half a second, not within a frame or two (a root placed
    about the lowest foot point alone: 1.09 -> 0.08 -> 1.30 m/s at a handover of freestyle1, seed 0,
    and horizontal root accelerations of 104-153 m/s²)."""
    _, lib = drawn
    for name, m in lib.items():
        v = np.diff(m.root_pos, axis=0) * m.fps                       # m/s
        a = np.diff(v, axis=0) * m.fps                                # m/s²
        assert np.linalg.norm(a[:, :2], axis=1).max() < 6.0, name    # measured at most 3.0
        # no speed step within two frames (measured at most 0.099 m/s)
        assert np.linalg.norm(v[2:, :2] - v[:-2, :2], axis=1).max() < 0.2, name
        assert np.abs(a[:, 2]).max() < 42.0, name                    # measured at most 20.6


def test_feet_on_the_floor_stand_still_and_stay_above_it(drawn):
    """A foot is on the floor in (nearly) every frame (no flight phase: the generator draws none),
    a sole corner on the floor does not slide, and no corner goes more than a few mm below it."""
    body, lib = drawn
    for name, m in lib.items():
        pos, gq = forward_kinematics(m.skeleton, m.root_pos, m.local_quat)
        sole = sole_points(body, pos, gq)                              # (T, 2, 8, 3)
        supported = sole[..., 2].min(axis=(1, 2)) < 0.005
        assert supported.mean() > 0.98, (name, np.flatnonzero(~supported)[:10])    # measured >= 0.990
        assert sole[..., 2].min() > -0.005, name                      # measured -2.4 mm
        on = sole[..., 2] < 1e-3
        step = np.linalg.norm(np.diff(sole[..., :2], axis=0), axis=-1)[on[1:] & on[:-1]]
        assert np.percentile(step, 95) < 5e-5, name                   # m per frame; measured 2.6e-5
        assert np.mean(step > 5e-4) < 0.008, name                     # measured at most 0.0041


@pytest.mark.slow
def test_freestyle1_is_followed_in_physics_without_falling():
    """freestyle1 (seed 0, 20 s) on the heavy subject shape (S4, 105 kg), frames 300-1000: the
    stretch where a root placed about the lowest foot point alone fell (frame 419, a handover's
    velocity jump) and where a root smoothed over 0.1 s instead of 0.2 s fell (frame 969, a
    sideways sway reversing at 7 m/s²)."""
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.physics import physics_report

    h = compile_humanoid(SUBJECT_SHAPES["heavy_male"])
    m = library(0, 20.0, h.skeleton, names=["freestyle1"])["freestyle1"].slice(300, 1000)
    rep = physics_report(h, m)
    assert "error" not in rep, rep.get("error")
    assert not rep["fell"]
    assert rep["tracking_error_mm"] < 1.0                             # mm, mean joint position error; measured 0.46
    assert rep["foot_skate_mm"] < 20.0 and rep["ground_penetration_max_mm"] < 10.0
