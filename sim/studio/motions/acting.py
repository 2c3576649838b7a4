"""Acting-like motion: upper-body gestures over a few steps and turns.

The lower body is the walking generator (:mod:`totalcap.sim.studio.motions.walking`) at a slow pace:
short bouts of a few steps with sharp turns, long pauses. The upper body (spine,
neck, head, both arms) follows gesture keyframes drawn inside the joint limits
(:mod:`totalcap.sim.studio.motions._keys`): mostly one active arm at a time (pointing, waving,
reaching: shoulder and elbow over most of their range) with the other arm relaxed
or joining in, the trunk leaning and turning a little, the head looking around.
While the body walks the gestures are damped towards the walking arm swing.
Keyframes whose pose (or the frames between) puts a hand or forearm into the torso
are redrawn.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.joint_limits import LIMIT_EULER_ORDER
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics
from totalcap.sim.studio.motions._common import (
    FPS,
    UPPER,
    body_of,
    joint_angles,
    torso_penetration,
    with_tpose_intro,
)
from totalcap.sim.studio.motions._keys import box_sampler, keyframe_times, keyframed_track, neutral_pose
from totalcap.sim.studio.motions.walking import walk_arrays


def acting(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
           gesture_amplitude: float = 0.75, interval: tuple[float, float] = (0.6, 1.6), hold: float = 1.0,
           blend: float = 0.8, name: str = "acting", **walk_params) -> Motion:
    """Acting-like motion at 60 fps on ``skeleton`` (default ``totalcap.sim.core.topology.default_skeleton(1.75)``).

    Args:
        rng: the only source of randomness.
        seconds: duration.
        gesture_amplitude: fraction of the active arm's joint ranges the gestures use.
        interval: gesture keyframe spacing range, s.
        hold, blend: the initial T-pose hold and blend durations, s.
        walk_params: override the slow walking (see :func:`totalcap.sim.studio.motions.walking.walk_arrays`).
    """
    if skeleton is None:
        from totalcap.sim.core.topology import default_skeleton

        skeleton = default_skeleton(1.75)
    if rng is None:
        raise ValueError("acting needs an explicit rng (np.random.Generator)")
    body = body_of(skeleton)
    params = dict(speed=rng.uniform(0.5, 0.8), step_length=rng.uniform(0.42, 0.55) * body.leg, max_turn=0.45,
                  area_radius=1.5, bout_seconds=(1.2, 3.5), pause_seconds=(1.5, 4.5),
                  arm_swing=rng.uniform(0.15, 0.25))
    params.update(walk_params)
    start = hold + blend + 0.5
    root, walk_local, meta, info = walk_arrays(body, rng, seconds, t_start=start, **params)
    n = root.shape[0]
    t = np.arange(n) / FPS
    joints = list(UPPER)
    times = np.concatenate([[0.0], keyframe_times(rng, hold + blend + 0.2, max(seconds - 0.4, start), interval)])
    K = len(times)
    roles = _roles(rng, K)
    samplers = _gesture_samplers(joints, gesture_amplitude)

    def sampler(r, k, m):
        return samplers[roles[k]](r, k, m)

    def check(local):
        pos, gq = forward_kinematics(skeleton, np.zeros((local.shape[0], 3)), local)
        return torso_penetration(body, pos, gq) > 0

    neutral = neutral_pose(joints)
    track = keyframed_track(body, rng, times, joints, sampler, t, walk_local, fixed={0: neutral, 1: neutral},
                            check=check)
    local = _damped_gestures(body, root, walk_local, track, joints, info["moving"])
    meta = dict(meta)
    meta.update({"generator": "acting", "keyframes_s": times.tolist()})
    return with_tpose_intro(body, root, local, hold, blend, name, meta)


def _roles(rng: np.random.Generator, K: int) -> list[tuple[str, bool]]:
    """Per keyframe, which arm leads ('Left', 'Right') and whether both arms gesture (now and then)."""
    roles = []
    lead = "Right" if rng.random() < 0.6 else "Left"
    for _ in range(K):
        if rng.random() < 0.3:
            lead = "Left" if lead == "Right" else "Right"
        roles.append((lead, rng.random() < 0.3))
    return roles


def _gesture_samplers(joints: list[str], gesture_amplitude: float) -> dict:
    """``{(lead, both): box sampler}`` of the upper-body poses: the leading arm at
    ``gesture_amplitude`` of its ranges, the other at 60 % of it (both) or 15 %."""
    samplers = {}
    for lead in ("Left", "Right"):
        for both in (False, True):
            other = "Left" if lead == "Right" else "Right"
            amp = {j: 0.25 for j in joints}
            amp.update({"Spine": 0.3, "Spine1": 0.3, "Spine2": 0.3, "Spine3": 0.3, "Neck": 0.6, "Head": 0.6})
            for seg, a in (("Shoulder", 0.6), ("Arm", gesture_amplitude), ("ForeArm", gesture_amplitude),
                           ("Hand", 0.5)):
                amp[lead + seg] = a
                amp[other + seg] = 0.6 * a if both else 0.15
            samplers[(lead, both)] = box_sampler(joints, amp)
    return samplers


def _damped_gestures(body, root: np.ndarray, walk_local: np.ndarray, track: np.ndarray, joints: list[str],
                     moving: np.ndarray) -> np.ndarray:
    """``local (T, J, 4)``: the walk with the upper ``joints`` blended towards the gesture ``track``
    (Euler angles), damped while walking (``moving`` 0..1); where the blend grazes the torso, the
    gesture itself."""
    skeleton = body.skel
    idx = [skeleton.index(j) for j in joints]
    gest = cv.euler_to_quat(track, LIMIT_EULER_ORDER)
    # gestures damped while walking: a blend of Euler angles, which stays inside the limit boxes
    walk_e = np.stack([joint_angles(walk_local[:, k], j) for k, j in zip(idx, joints)], 1)
    w = (1.0 - 0.6 * moving)[:, None, None]
    local = walk_local.copy()
    local[:, idx] = cv.euler_to_quat(walk_e + w * (track - walk_e), LIMIT_EULER_ORDER)
    # the blend may graze the torso where neither track does: fall back to the gesture there
    pos, gq = forward_kinematics(skeleton, root, local)
    bad = torso_penetration(body, pos, gq) > 0
    if np.any(bad):
        sel = np.flatnonzero(bad)
        local[np.ix_(sel, idx)] = gest[sel]
    return local
