"""Ground contact of the kinematic playback (:mod:`totalcap.sim.studio.ground_contact`): a foot
path through the floor is lifted onto it, a sliding stance foot is pinned, a walk stays within
the penetration and skate bounds, a kneeling motion is reported and left alone."""
from dataclasses import replace

import numpy as np
import pytest

from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.ground_contact import _foot_tracks, plant_motion
from totalcap.sim.studio.humanoid import compile_humanoid
from totalcap.sim.studio.motions import GENERATORS
from totalcap.sim.studio.physics import reference_floor_shift
from totalcap.sim.studio.playback import (contact_foot_skate, foot_contact, foot_points, foot_skate,
                                          ground_penetration, iter_playback, motion_to_qpos)


@pytest.fixture(scope="module")
def hum():
    return compile_humanoid(floor=True)


def _standing(h, seconds: float) -> Motion:
    """The rest pose standing on the floor (lowest point at z = 0) for ``seconds`` at 60 Hz."""
    sk = h.skeleton
    T = int(seconds * 60)
    m = Motion(sk, np.tile(sk.offsets[0], (T, 1)), np.tile([1.0, 0, 0, 0], (T, sk.num_joints, 1)), 60.0, "stand")
    shift = reference_floor_shift(h, motion_to_qpos(h, m))
    return replace(m, root_pos=m.root_pos + [0.0, 0.0, shift])


def _play(h, m):
    """``(penetration (T,) mm, foot points (T, 4, 3) m)`` of the kinematic playback."""
    pen, feet = np.empty(m.num_frames), np.empty((m.num_frames, 4, 3))
    for i, d in iter_playback(h, m):
        pen[i] = ground_penetration(h, d)
        feet[i] = foot_points(h, d)
    return pen, feet


def test_a_foot_path_through_the_floor_is_lifted_onto_it(hum):
    """The body sinks 15 mm into the floor and comes back (a half sine over 1 s): planted, the
    feet stay on the floor (the root carries them: both feet stand)."""
    m = _standing(hum, 2.0)
    sink = np.zeros(m.num_frames)
    sink[30:90] = 0.015 * np.sin(np.linspace(0, np.pi, 60))
    m = replace(m, root_pos=m.root_pos - np.c_[np.zeros((m.num_frames, 2)), sink])
    pen0, _ = _play(hum, m)
    assert pen0.max() == pytest.approx(15.0, abs=0.1)
    out = plant_motion(hum, m)
    pen, feet = _play(hum, out)
    assert pen.max() < 1.0                                  # mm (measured 0.0)
    np.testing.assert_allclose(feet[:, :, 2].min(axis=1), 0.0, atol=2e-3)     # on the floor (m; measured 1.04 mm
    # at the onset of the sink, where the smoothed root shift lags)
    assert out.meta["ground_contact"]["root_shift_max_mm"] == pytest.approx(15.0, abs=0.5)


def test_one_foot_through_the_floor_is_lifted_by_its_leg(hum):
    """The standing body rolled 3 deg (the left foot in the floor, the right above it): the root
    puts the right foot on the floor and the left leg is shortened by IK to lift its foot onto it."""
    from totalcap.sim.core import conventions as cv

    m = _standing(hum, 1.0)
    lq = m.local_quat.copy()
    roll = cv.axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), np.deg2rad(3.0))
    lq[:, 0] = cv.quat_mul(roll, lq[:, 0])
    m = replace(m, local_quat=lq)
    pen0, feet0 = _play(hum, m)
    assert pen0.max() > 3.0
    out = plant_motion(hum, m)
    pen, feet = _play(hum, out)
    assert pen.max() < 1.0                                   # mm (measured 0.0)
    z, _, _ = _foot_tracks(hum, motion_to_qpos(hum, out), 60.0, 0.03, 0.3)     # each foot's lowest point
    np.testing.assert_allclose(z[10:-10], 0.0, atol=1e-3)    # both feet on the floor (m)
    assert out.meta["ground_contact"]["foot_shift_max_mm"] > 3.0


def test_a_sliding_stance_foot_is_pinned(hum):
    """The standing body slides 30 mm forward over 1 s (0.03 m/s: a stance foot skating): planted,
    the feet stay where they were (the hips move, the legs lean)."""
    m = _standing(hum, 2.0)
    slide = np.clip((np.arange(m.num_frames) - 30) / 60.0, 0.0, 1.0) * 0.03
    m = replace(m, root_pos=m.root_pos + np.c_[slide, np.zeros((m.num_frames, 2))])
    _, feet0 = _play(hum, m)
    assert foot_skate(feet0, 60.0) == pytest.approx(30.0, abs=0.5)
    out = plant_motion(hum, m)
    pen, feet = _play(hum, out)
    assert foot_skate(feet, 60.0) < 1.0                      # mm (measured 0.0)
    assert np.abs(feet[:, :, :2] - feet[:1, :, :2]).max() < 1e-3
    np.testing.assert_allclose(out.root_pos, m.root_pos, atol=1e-12)           # the root is not moved
    assert pen.max() < 1.0


def test_foot_contact_counts_standing_and_brushing_points_only():
    """Three heel tracks at 60 Hz: one standing and sliding 0.5 m/s at 2 cm, one passing 1 cm above
    the floor at 3 m/s (a swing heel before heel strike), one passing 3 mm above it at 3 m/s."""
    t = np.arange(30) / 60.0
    p = np.zeros((30, 3, 3))
    p[:, 0, 0], p[:, 0, 2] = 0.5 * t, 0.02
    p[:, 1, 0], p[:, 1, 2] = 3.0 * t, 0.01
    p[:, 2, 0], p[:, 2, 2] = 3.0 * t, 0.003
    c = foot_contact(p, 60.0)
    assert c[:, 0].all() and not c[:, 1].any() and c[:, 2].all()
    # mean of the two touching runs: 0.5 m/s and 3 m/s over 29 steps
    assert contact_foot_skate(p, 60.0) == pytest.approx((0.5 + 3.0) / 2 * 29 / 60 * 1000)
    assert foot_skate(p, 60.0) == pytest.approx((0.5 + 3.0 + 3.0) / 3 * 29 / 60 * 1000)   # below 3 cm


def test_a_walk_stays_within_the_bounds(hum):
    """A procedural walk sunk 12 mm and drifting 4 cm/s (each stance foot sliding): planted,
    penetration <= 10 mm and foot skate <= 20 mm (the issue's bounds), and no fast (swing) sole
    point brushes the floor."""
    w = GENERATORS["walking"](hum.skeleton, np.random.default_rng(1), seconds=5.0, stops=False)
    t = np.arange(w.num_frames) / w.fps
    w = replace(w, root_pos=w.root_pos + np.c_[0.04 * t, np.zeros_like(t), np.full_like(t, -0.012)])
    pen0, feet0 = _play(hum, w)
    out = plant_motion(hum, w)
    pen, feet = _play(hum, out)
    assert pen0.max() > 10.0
    # the issue asks <= 10 mm and <= 20 mm; measured 0.0 mm and 6.4 mm (from 15.5 mm and 86.5 mm)
    assert pen.max() < 1.0 and contact_foot_skate(feet, 60.0) < 13.0
    fast = [np.linalg.norm(np.gradient(f[..., :2], 1 / 60.0, axis=0), axis=-1) > 1.0 for f in (feet0, feet)]
    # the lowest sole point moving faster than 1 m/s: measured 1.2 mm -> 4.7 mm (the swing clearance
    # is 10 mm; the hold's ease-in moves some points after it is set)
    assert feet0[..., 2][fast[0]].min() < 0.002 and feet[..., 2][fast[1]].min() > 0.0025
    assert out.meta["ground_contact"]["floor_contact"] == []


def test_kneeling_is_reported_and_left_alone(hum):
    """The body lowered 0.45 m (the knees at the floor) for the whole clip: reported as kneeling,
    the legs not moved."""
    m = _standing(hum, 1.0)
    m = replace(m, root_pos=m.root_pos - [0.0, 0.0, 0.45])
    out = plant_motion(hum, m)
    g = out.meta["ground_contact"]
    assert g["kneeling_frames"] == m.num_frames and g["floor_contact"][0]["part"] == "knee"
    np.testing.assert_array_equal(out.local_quat, m.local_quat)
    np.testing.assert_array_equal(out.root_pos, m.root_pos)
