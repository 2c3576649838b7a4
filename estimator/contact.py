"""Floor contact: the height of the fused skeleton from where its feet meet the floor.

The IMUs give the body's shape and orientation but no position, so the fused skeleton's
position comes from the visual branch, whose error is a slowly varying, pose-dependent
bias (1–2 cm). Vertically there is a better source: people stand on a flat floor. With
the inertial foot orientations and a two-point foot (heel and toe tip below the ankle),
the lowest point of the fused skeleton's feet is found every frame and the whole skeleton
is moved vertically towards the floor: all the way when that point lies within ``band[0]``
of it, not at all above ``band[1]`` (a jump, a foot-free pose: the visual height stands),
linearly in between; a foot below the floor is always lifted onto it. Per frame and
causal: the same in the batch and the live estimator.

The foot (:class:`FootModel`) in the rest pose (T-pose, feet flat, the bone rotations'
identity): the ankle ``ankle_height`` above the floor, the toe tip ``toe`` ahead of it,
the heel ``heel`` behind it, along the skeleton's forward direction (``left × up``, left
being the LeftUpLeg − RightUpLeg offset). :func:`foot_model` takes all three as
anthropometric fractions of the stature (ankle 0.039 H, toe tip 0.120 H, Winter's foot
length 0.152 H: :data:`totalcap.sim.core.topology.DEFAULT_PROPORTIONS`), the stature from the subject's
skeleton. (Measuring the ankle height on the calibration frames instead was tried: the
first second of a recording is not always a flat stance, and it did worse.) The floor is
flat and horizontal; one that is not (stairs, a ramp) needs ``EstimatorConfig.floor_contact =
False``. Where the data's feet do not touch their floor (kinematic playback of retargeted
mocap hovers up to a few centimetres) the prior is wrong by that much; the soft band keeps that harmless
(the README's figures).

Units and frames: metres, Z-up internal world, rotation matrices on column vectors;
joints in :data:`totalcap.sim.core.topology.TC_JOINTS` order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from totalcap.sim.core.topology import DEFAULT_PROPORTIONS, TC_JOINTS

FEET = (TC_JOINTS.index("LeftFoot"), TC_JOINTS.index("RightFoot"))
FOOT_LENGTH = 0.152
"""Foot length as a fraction of stature (Winter 2009, Fig. 4.1); the heel is the part behind the ankle."""
HEAD_ABOVE_ANKLE = 1.0 - DEFAULT_PROPORTIONS["head_top"] - DEFAULT_PROPORTIONS["ankle_height"]
"""Head joint above the ankle joint in the rest pose, fraction of stature (totalcap.sim.core.topology.default_skeleton)."""


@dataclass(frozen=True)
class FootModel:
    """A two-point foot and the floor (metres; see the module docstring).

    Attributes:
        ankle_height: ankle joint above the floor when standing flat.
        toe, heel: toe tip ahead of / heel behind the ankle, along ``forward``.
        forward: ``(3,)`` unit vector, the subject's forward direction in the rest pose.
        floor_z: the floor's height in the world.
        band: ``(full, none)``: a lowest foot point within ``full`` of the floor is put on it,
            one above ``none`` is left where vision put it, linear in between (the default
            ``(0, 0.04)``: the nearer vision puts a foot to the floor, the more it is believed
            to stand on it; a point 2 cm up is moved half-way down).
        source: where ``ankle_height`` came from.
    """

    ankle_height: float
    toe: float
    heel: float
    forward: tuple = (1.0, 0.0, 0.0)
    floor_z: float = 0.0
    band: tuple = (0.0, 0.04)
    source: str = ""

    def points(self) -> np.ndarray:
        """``(2, 3)`` toe tip and heel relative to the ankle in the rest pose."""
        f = np.asarray(self.forward, float)
        down = np.array([0.0, 0.0, -self.ankle_height])
        return np.stack([self.toe * f + down, -self.heel * f + down])


def rest_forward(skeleton) -> np.ndarray:
    """The skeleton's forward direction in its rest pose: ``left × up`` (horizontal, unit)."""
    rest = skeleton.rest_positions()
    left = rest[skeleton.index("LeftUpLeg")] - rest[skeleton.index("RightUpLeg")]
    f = np.cross(left, [0.0, 0.0, 1.0])
    f[2] = 0.0
    n = np.linalg.norm(f)
    if not np.isfinite(n) or n < 1e-6:
        raise ValueError("the skeleton's hips are not side by side in the rest pose: no forward direction")
    return f / n


def stature(skeleton) -> float:
    """Standing height estimated from the rest pose's Head-above-ankle distance (metres)."""
    rest = skeleton.rest_positions()
    ankle = 0.5 * (rest[skeleton.index("LeftFoot")] + rest[skeleton.index("RightFoot")])
    return float((rest[skeleton.index("Head")][2] - ankle[2]) / HEAD_ABOVE_ANKLE)


def standing(joints: np.ndarray, height: float, upright: float = 0.85, level: float = 0.1,
             still: float = 0.05) -> bool:
    """Whether ``joints (N, 21, 3)`` (the calibration frames; metres, Z up, :data:`TC_JOINTS` order;
    ``height`` the stature in metres) are a standing pose: by the median over
    frames the head at least ``upright`` × the standing head-above-ankle height (``height`` ×
    :data:`HEAD_ABOVE_ANKLE`) above the lower ankle and the two ankles within ``level`` metres of
    each other's height, and the lower ankle's height still (10th to 90th percentile within
    ``still`` metres: not hopping)."""
    j = np.asarray(joints, float)
    ank = j[:, list(FEET), 2]
    low = ank.min(1)
    head_up = j[:, TC_JOINTS.index("Head"), 2] - low
    apart = np.abs(ank[:, 0] - ank[:, 1])
    ok = np.isfinite(head_up) & np.isfinite(apart)
    if not ok.any():
        return False
    spread = np.percentile(low[ok], 90) - np.percentile(low[ok], 10)
    return bool(np.median(head_up[ok]) >= upright * height * HEAD_ABOVE_ANKLE and np.median(apart[ok]) <= level
                and spread <= still)


def foot_model(skeleton, gt_calib: np.ndarray | None = None, floor_z: float = 0.0,
               band: tuple = (0.0, 0.04)) -> FootModel:
    """The :class:`FootModel` of a subject.

    Args:
        skeleton: the subject's skeleton (containing the 21 Vicon joints).
        gt_calib: ``(N, 21, 3)`` ground-truth joints of the calibration frames (a standing pose),
            or None: a check of the floor's height only (below).
        floor_z: the floor's height in the world (the generator's floor, and TotalCapture's Vicon
            origin: 0). With ``gt_calib`` the lower ankle of the standing pose must lie 0.5–2 × the
            ankle height above it; otherwise the floor is taken to lie one ankle height below it
            (said in ``source``), but only where those frames are a standing pose (:func:`standing`:
            a clip that starts lying, crouching or hopping keeps the floor given).
        band: see :class:`FootModel`.
    """
    H = stature(skeleton)
    h, src = DEFAULT_PROPORTIONS["ankle_height"] * H, "floor given"
    if gt_calib is not None:
        z = np.asarray(gt_calib, float)[:, list(FEET), 2].min(1)        # the lower ankle per frame
        z = z[np.isfinite(z)]
        if len(z):
            standing_z = float(np.median(z))
            elsewhere = not 0.5 * h <= standing_z - floor_z <= 2.0 * h
            if elsewhere and not standing(gt_calib, H):
                src = (f"floor given (the calibration frames' ankles are {(standing_z - floor_z) * 100:.1f} cm "
                       f"above z = {floor_z:g}, but they are not a standing pose)")
            elif elsewhere:
                # the world's floor is not where it was said to be: take it from the standing ankles
                floor_z, src = standing_z - h, (f"floor from the calibration frames' ankles (they are "
                                                f"{(standing_z - floor_z) * 100:.1f} cm above z = {floor_z:g})")
    toe = DEFAULT_PROPORTIONS["foot_forward"] * H
    heel = max(FOOT_LENGTH - DEFAULT_PROPORTIONS["foot_forward"], 0.0) * H
    return FootModel(ankle_height=h, toe=toe, heel=heel, forward=tuple(rest_forward(skeleton)), floor_z=floor_z,
                     band=tuple(band), source=src)


def lowest_foot_point(joints: np.ndarray, foot_rot: np.ndarray, fm: FootModel) -> np.ndarray:
    """Height above the floor of the lowest toe tip or heel, ``(T,)`` metres.

    ``joints (T, 21, 3)``; ``foot_rot (T, 2, 3, 3)`` the global rotations (rest = identity) of the
    LeftFoot and RightFoot bones."""
    ankles = np.asarray(joints, float)[:, list(FEET)]                         # (T, 2, 3)
    pts = ankles[:, :, None, :] + np.einsum("tfij,pj->tfpi", np.asarray(foot_rot, float), fm.points())
    return pts[..., 2].reshape(len(ankles), -1).min(1) - fm.floor_z


def floor_shift(joints: np.ndarray, foot_rot: np.ndarray, fm: FootModel) -> np.ndarray:
    """The vertical shift ``(T,)`` metres that puts the skeleton on the floor (module docstring);
    0 where a frame's joints or foot rotations are not finite."""
    low = lowest_foot_point(joints, foot_rot, fm)
    full, none = fm.band
    w = np.clip((none - low) / max(none - full, 1e-9), 0.0, 1.0)
    w = np.where(low < 0.0, 1.0, w)
    dz = -w * low
    return np.where(np.isfinite(dz), dz, 0.0)


def apply_floor_contact(joints: np.ndarray, foot_rot: np.ndarray, fm: FootModel) -> np.ndarray:
    """``joints (T, 21, 3)`` moved vertically onto the floor where a foot is down (a copy; NaN stays NaN)."""
    out = np.array(joints, float, copy=True)
    out[..., 2] += floor_shift(out, foot_rot, fm)[:, None]
    return out


__all__ = ["FootModel", "foot_model", "rest_forward", "stature", "lowest_foot_point", "floor_shift",
           "apply_floor_contact", "FEET"]
