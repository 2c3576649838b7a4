"""Anatomical joint limits of the TotalCapture humanoid.

Angles in radians about the joint's local axes, which at rest are the world axes of
the T-pose (X forward, Y left, Z up; see :mod:`totalcap.sim.core.topology`). A local rotation is
described by Euler angles in :data:`LIMIT_EULER_ORDER` (intrinsic): first about Y
(flexion/extension for legs and spine), then X (ab/adduction, lateral bend), then Z
(axial twist, or arm/forearm flexion in the T-pose).

Sources: ranges of motion after the AAOS tables (Greene & Heckman, "The clinical
measurement of joint motion", 1994) and Winter (2009), simplified to independent
per-axis boxes and split evenly over the four spine segments; arm ranges are from
the T-pose, where the arm hanging at the side is 90° of adduction.
The MuJoCo ball joints get a single cone limit (:func:`ball_range`), the largest
rotation any corner of the box reaches.
"""
from __future__ import annotations

import itertools

import numpy as np

LIMIT_EULER_ORDER = "yxz"

_SPINE = {"y": (-0.15, 0.35), "x": (-0.20, 0.20), "z": (-0.25, 0.25)}


def _mirror(lim: dict) -> dict:
    """Left side from the right: the X and Z rotations change sign (reflection through the XZ plane)."""
    out = {}
    for ax, (lo, hi) in lim.items():
        out[ax] = (lo, hi) if ax == "y" else (-hi, -lo)
    return out


_RIGHT = {
    "Shoulder": {"y": (-0.25, 0.25), "x": (-0.35, 0.20), "z": (-0.30, 0.45)},
    "Arm": {"y": (-1.30, 1.30), "x": (-1.40, 1.75), "z": (-0.80, 2.00)},
    "ForeArm": {"y": (-1.30, 1.30), "x": (-0.10, 0.10), "z": (0.00, 2.50)},
    "Hand": {"y": (-0.30, 0.30), "x": (-0.45, 0.45), "z": (-1.20, 1.20)},
    "UpLeg": {"y": (-2.00, 0.50), "x": (-0.80, 0.35), "z": (-0.70, 0.70)},
    "Leg": {"y": (0.00, 2.40), "x": (-0.08, 0.08), "z": (-0.30, 0.30)},
    "Foot": {"y": (-0.40, 0.85), "x": (-0.35, 0.35), "z": (-0.40, 0.40)},
}

JOINT_LIMITS: dict[str, dict[str, tuple[float, float]]] = {
    "Spine": _SPINE, "Spine1": _SPINE, "Spine2": _SPINE, "Spine3": _SPINE,
    "Neck": {"y": (-0.50, 0.60), "x": (-0.45, 0.45), "z": (-0.60, 0.60)},
    "Head": {"y": (-0.40, 0.45), "x": (-0.35, 0.35), "z": (-0.50, 0.50)},
}
for _seg, _lim in _RIGHT.items():
    JOINT_LIMITS["Right" + _seg] = dict(_lim)
    JOINT_LIMITS["Left" + _seg] = _mirror(_lim)
"""joint -> {"y": (lo, hi), "x": (lo, hi), "z": (lo, hi)} radians, Euler order :data:`LIMIT_EULER_ORDER`.
The root (Hips) is free and has no limit."""


def limits_array(joint: str) -> np.ndarray:
    """``(3, 2)`` lower/upper bounds of ``joint`` in the order of :data:`LIMIT_EULER_ORDER`."""
    lim = JOINT_LIMITS[joint]
    return np.array([lim[a] for a in LIMIT_EULER_ORDER], float)


def ball_range(joint: str) -> float:
    """The cone limit (radians) for a MuJoCo ball joint: the largest rotation angle of any box corner."""
    from totalcap.sim.core.conventions import euler_to_quat, quat_angle

    b = limits_array(joint)
    corners = np.array(list(itertools.product(*b)))
    return float(min(np.pi, quat_angle(euler_to_quat(corners, LIMIT_EULER_ORDER)).max()))


def within_limits(joint: str, angles: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Whether Euler angles ``(..., 3)`` (order :data:`LIMIT_EULER_ORDER`) lie inside the box (± margin)."""
    b = limits_array(joint)
    a = np.asarray(angles)
    return np.all((a >= b[:, 0] - margin) & (a <= b[:, 1] + margin), axis=-1)
