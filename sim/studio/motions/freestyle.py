"""Random smooth motions inside the joint limits ("freestyle").

Keyframes every 0.5–1.3 s draw every joint uniformly inside its limit box shrunk
towards the relaxed standing pose by ``amplitude`` (:mod:`totalcap.sim.studio.motions._keys`); one
leg at a time carries the body (its hip, knee and ankle stay near straight) while
the other moves freely, its foot at least 3 cm above the supporting one in every
keyframe. Colliding poses are redrawn. The body's heading turns
slowly at random. The root is then placed so that the lowest foot contact point is
on the floor in every frame and stays where it is while it remains the lowest
(:func:`totalcap.sim.studio.motions._common.plant_feet`): the body moves about its supporting foot,
so steps come from the legs' own motion rather than from a sliding root.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.joint_limits import LIMIT_EULER_ORDER
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics
from totalcap.sim.studio.motions._common import (
    FPS,
    LOWER,
    UPPER,
    body_of,
    foot_points,
    keyframe_track,
    plant_feet,
    with_tpose_intro,
)
from totalcap.sim.studio.motions._keys import box_sampler, keyframe_times, keyframed_track, neutral_pose


def _default_skeleton(skeleton):
    if skeleton is None:
        from totalcap.sim.core.topology import default_skeleton

        return default_skeleton(1.75)
    return skeleton


def random_smooth(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0,
                  *, amplitude: float = 0.6, interval: tuple[float, float] = (0.5, 1.3), turn_rate: float = 0.6,
                  hold: float = 1.0, blend: float = 0.8, name: str = "freestyle") -> Motion:
    """Random smooth motion at 60 fps on ``skeleton`` (default ``totalcap.sim.core.topology.default_skeleton(1.75)``).

    Args:
        rng: the only source of randomness.
        seconds: duration.
        amplitude: fraction (0–1) of each joint's range, from the standing pose, that keyframes may use.
        interval: keyframe spacing range, s.
        turn_rate: largest heading change between keyframes, rad.
        hold, blend: the initial T-pose hold and blend durations, s.
    """
    skeleton = _default_skeleton(skeleton)
    if rng is None:
        raise ValueError("random_smooth needs an explicit rng (np.random.Generator)")
    body = body_of(skeleton)
    n = int(round(seconds * FPS)) + 1
    t = np.arange(n) / FPS
    start = hold + blend + 0.2
    times = np.concatenate([[0.0], keyframe_times(rng, start, max(seconds - 0.5, start + 0.5), interval)])
    K = len(times)
    joints = list(UPPER) + list(LOWER)
    stance = _stance_sides(rng, K)
    samplers = _stance_samplers(joints, amplitude)

    def sampler(r, k, m):
        return samplers[stance[k]](r, k, m)

    base = np.zeros((n, skeleton.num_joints, 4))
    base[..., 0] = 1.0
    neutral = neutral_pose(joints)
    def stands_on_stance_leg(local, k):
        """The keyframe's supporting leg really is the lowest: the free foot 3 cm above it."""
        pos, _ = forward_kinematics(skeleton, np.zeros((local.shape[0], 3)), local)
        fp = foot_points(body, pos)[..., 2]                  # left toe, left heel, right toe, right heel
        left, right = fp[:, :2].min(1), fp[:, 2:].min(1)
        return (right - left > 0.03) if stance[k] == "Left" else (left - right > 0.03)

    track = keyframed_track(body, rng, times, joints, sampler, t, base, fixed={0: neutral, 1: neutral},
                            accept=stands_on_stance_leg)
    local = base.copy()
    idx = [skeleton.index(j) for j in joints]
    local[:, idx] = cv.euler_to_quat(track, LIMIT_EULER_ORDER)
    # heading: a smooth random walk
    yaw_keys = np.cumsum(np.concatenate([[rng.uniform(-np.pi, np.pi)], [0.0],
                                         rng.uniform(-turn_rate, turn_rate, K - 2)]))
    yaw = keyframe_track(times, yaw_keys, t)
    local[:, 0] = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), yaw)
    root = np.zeros((n, 3))
    root[:, :2] = rng.uniform(-0.5, 0.5, 2)
    root = plant_feet(body, root, local)
    meta = {"generator": "random_smooth", "amplitude": amplitude, "keyframes_s": times.tolist()}
    return with_tpose_intro(body, root, local, hold, blend, name, meta)


def _stance_sides(rng: np.random.Generator, K: int) -> list[str]:
    """The supporting leg ('Left', 'Right') per keyframe (changes now and then)."""
    stance = []
    side = "Left" if rng.random() < 0.5 else "Right"
    for _ in range(K):
        if rng.random() < 0.4:
            side = "Right" if side == "Left" else "Left"
        stance.append(side)
    return stance


def _stance_samplers(joints: list[str], amplitude: float) -> dict:
    """``{side: box sampler}``: every joint at ``amplitude`` of its range (the spine at half), the
    supporting leg (``side``) nearly straight."""
    amp_free = {j: amplitude for j in joints}
    amp_free.update({j: amplitude * 0.5 for j in ("Spine", "Spine1", "Spine2", "Spine3")})
    samplers = {}
    for s in ("Left", "Right"):
        amp = dict(amp_free)
        amp.update({f"{s}UpLeg": 0.12, f"{s}Leg": 0.08, f"{s}Foot": 0.1})
        samplers[s] = box_sampler(joints, amp)
    return samplers
