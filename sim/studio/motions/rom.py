"""Range-of-motion sweeps: one joint axis at a time, out to near its limits and back.

The sweep items (in a random order, repeated with new amplitudes until the time is
used): the trunk (all four spine segments together) about each axis, neck and head
together, and per side the clavicle, shoulder, elbow (flexion, pronation), wrist,
hip, knee and ankle. Each item goes from the standing pose to ``amplitude`` × the
lower limit, to ``amplitude`` × the upper limit and back, with minimum-jerk timing.
An extreme that would put an arm into the torso or one leg into the other is pulled
back (bisection) to the largest collision-free value. Knee, ankle and hip-twist
sweeps are done with that leg lifted (hip and knee flexed) and hip flexion/extension
with the knee bent, so the foot never goes through the floor; the other leg stands,
and the root does not move.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.joint_limits import LIMIT_EULER_ORDER, limits_array
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.studio.motions._common import (
    FPS,
    LOWER,
    UPPER,
    body_of,
    collisions,
    smoothstep,
    with_tpose_intro,
)
from totalcap.sim.studio.motions._keys import neutral_pose

_AX = {"y": 0, "x": 1, "z": 2}


def _items() -> list[tuple[tuple[str, ...], str, dict]]:
    """(joints moved together, axis, base-pose overrides {joint: (3,)})."""
    spine = ("Spine", "Spine1", "Spine2", "Spine3")
    items = [(spine, a, {}) for a in "yxz"] + [(("Neck", "Head"), a, {}) for a in "yxz"]
    for s in ("Left", "Right"):
        # leg lifted with the foot kept level (its pitch = hip + knee + ankle = 0), so the toe never
        # dips on the way
        lift = {f"{s}UpLeg": np.array([-0.7, 0.0, 0.0]), f"{s}Leg": np.array([1.0, 0.0, 0.0]),
                f"{s}Foot": np.array([-0.3, 0.0, 0.0])}
        half = {f"{s}UpLeg": np.array([-0.4, 0.0, 0.0]), f"{s}Leg": np.array([0.6, 0.0, 0.0]),
                f"{s}Foot": np.array([-0.2, 0.0, 0.0])}
        items += [((f"{s}Shoulder",), a, {}) for a in "yxz"]
        items += [((f"{s}Arm",), a, {}) for a in "yxz"]
        items += [((f"{s}ForeArm",), a, {}) for a in "zy"]
        items += [((f"{s}Hand",), a, {}) for a in "yxz"]
        items += [((f"{s}UpLeg",), "y", half), ((f"{s}UpLeg",), "x", {}), ((f"{s}UpLeg",), "z", lift)]
        items += [((f"{s}Leg",), "y", half)]
        items += [((f"{s}Foot",), a, lift) for a in "yxz"]
    return items


def range_of_motion(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None,
                    seconds: float = 40.0, *, amplitude: tuple[float, float] = (0.75, 0.95),
                    segment_seconds: tuple[float, float] = (0.7, 1.2), hold: float = 1.0, blend: float = 0.8,
                    name: str = "rom") -> Motion:
    """Range-of-motion sweeps at 60 fps on ``skeleton`` (default ``totalcap.sim.core.topology.default_skeleton(1.75)``).

    Args:
        rng: the only source of randomness (item order, amplitudes, timing).
        seconds: duration.
        amplitude: range of the fraction of each limit an item reaches.
        segment_seconds: duration range of each move (standing -> low -> high -> standing).
        hold, blend: the initial T-pose hold and blend durations, s.
    """
    if skeleton is None:
        from totalcap.sim.core.topology import default_skeleton

        skeleton = default_skeleton(1.75)
    if rng is None:
        raise ValueError("range_of_motion needs an explicit rng (np.random.Generator)")
    body = body_of(skeleton)
    joints = list(UPPER) + list(LOWER)
    jix = {j: k for k, j in enumerate(joints)}
    neutral = neutral_pose(joints)
    n = int(round(seconds * FPS)) + 1
    t = np.arange(n) / FPS

    def extreme(base, js, ax, target):
        return _safe_extreme(body, joints, jix, base, js, ax, target)

    times, keys = _rom_keyframes(rng, neutral, jix, extreme, seconds, hold + blend + 0.2, amplitude, segment_seconds)
    # minimum-jerk between consecutive keyframes (each move starts and ends at rest)
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    w = smoothstep((t - times[k]) / (times[k + 1] - times[k]))
    track = keys[k] + w[:, None, None] * (keys[k + 1] - keys[k])
    local = np.zeros((n, skeleton.num_joints, 4))
    local[..., 0] = 1.0
    local[:, [skeleton.index(j) for j in joints]] = cv.euler_to_quat(track, LIMIT_EULER_ORDER)
    yaw = rng.uniform(-np.pi, np.pi)
    local[:, 0] = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), np.array(yaw))
    root = np.zeros((n, 3))
    root[:, :2] = rng.uniform(-0.5, 0.5, 2)
    root[:, 2] = body.hips_h
    meta = {"generator": "range_of_motion", "keyframes_s": times.tolist()}
    return with_tpose_intro(body, root, local, hold, blend, name, meta)


def _safe_extreme(body, joints: list[str], jix: dict[str, int], base: np.ndarray, js, ax: int,
                  target: dict) -> np.ndarray:
    """The pose ``(nj, 3)`` (Euler angles of ``joints``) the largest fraction of the way from
    ``base`` to ``target`` (``{joint: angle}`` on axis ``ax`` of joints ``js``) that does not
    collide (tried in 1/20 steps; 90 % of the last free one)."""
    skeleton = body.skel

    def collides(poses):  # poses (N, nj, 3)
        N = poses.shape[0]
        q = np.zeros((N, skeleton.num_joints, 4))
        q[..., 0] = 1.0
        q[:, [skeleton.index(j) for j in joints]] = cv.euler_to_quat(poses, LIMIT_EULER_ORDER)
        return collisions(body, np.zeros((N, 3)), q)

    def pose(f):
        p = base.copy()
        for j in js:
            p[jix[j], ax] = base[jix[j], ax] + f * (target[j] - base[jix[j], ax])
        return p

    fr = np.linspace(0, 1, 21)
    bad = collides(np.stack([pose(f) for f in fr]))
    if not bad.any():
        return pose(1.0)
    first = int(np.argmax(bad))
    return pose(0.9 * fr[max(first - 1, 0)])


def _rom_keyframes(rng: np.random.Generator, neutral: np.ndarray, jix: dict[str, int], extreme, seconds: float,
                   start: float, amplitude: tuple[float, float], segment_seconds: tuple[float, float]):
    """``(times (K,), keys (K, nj, 3))``: the sweeps' keyframes from standing at ``start`` s,
    the items in random order (each whole or not at all, to ``seconds − 0.4``), back to
    standing at the end; ``extreme(base, js, ax, target)`` is :func:`_safe_extreme`."""
    times, keys = [0.0, start], [neutral, neutral]
    items = _items()
    order = []
    while times[-1] < seconds - 1.0:
        if not order:
            order = list(rng.permutation(len(items)))
        js, axis, over = items[order.pop()]
        ax = _AX[axis]
        base = neutral.copy()
        for j, v in over.items():
            base[jix[j]] = v
        amp = rng.uniform(*amplitude)
        lo = {j: base[jix[j], ax] + amp * (limits_array(j)[ax, 0] - base[jix[j], ax]) for j in js}
        hi = {j: base[jix[j], ax] + amp * (limits_array(j)[ax, 1] - base[jix[j], ax]) for j in js}
        seq = [base, extreme(base, js, ax, lo), extreme(base, js, ax, hi), base]
        if rng.random() < 0.5:
            seq = [seq[0], seq[2], seq[1], seq[3]]
        if over:  # get into the base pose first, and back to standing after
            seq = [base] + seq + [neutral]
        dts = [rng.uniform(*segment_seconds) * (2.0 if k == 2 and not over or k == 3 and over else 1.0)
               for k in range(len(seq))]
        if times[-1] + sum(dts) > seconds - 0.4:   # an item is done whole or not at all
            break
        for dt, p in zip(dts, seq):
            times.append(times[-1] + dt)
            keys.append(p)
    if not np.allclose(keys[-1], neutral):
        times.append(min(times[-1] + 1.0, seconds))
        keys.append(neutral)
    return np.array(times), np.stack(keys)


