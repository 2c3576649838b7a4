"""Random smooth motions inside the joint limits ("freestyle").

Keyframes every 0.5–1.3 s draw every joint uniformly inside its limit box shrunk
towards the relaxed standing pose by ``amplitude`` (:mod:`totalcap.sim.studio.motions._keys`); one
leg at a time carries the body (its hip, knee and ankle stay near straight) while
the other moves freely, its foot at least 3 cm above the supporting one in every
keyframe. Colliding poses are redrawn. The body's heading turns slowly at random, between
keyframes whose supporting leg differs. The body is then put on the floor
(:func:`place_on_floor`): it moves about its supporting foot, so steps come from the legs' own
motion rather than from a sliding root; the root's velocity changes smoothly where the support
passes to the other foot, each stance foot is held still on the floor and the legs reach it by
IK inside the joint limits, so the motion can be played physically
(:mod:`totalcap.sim.studio.physics`).
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.joint_limits import LIMIT_EULER_ORDER, limits_array
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics
from totalcap.sim.studio.motions._common import (
    FPS,
    LOWER,
    UPPER,
    body_of,
    foot_points,
    joint_angles,
    gaussian_smooth,
    keyframe_track,
    leg_gap,
    leg_ik,
    min_leg_gap,
    smoothstep,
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
    # heading: a smooth random walk that turns only as the supporting leg changes (a body turning
    # on one planted foot would twist that leg beyond the hip's and ankle's range)
    turns = rng.uniform(-turn_rate, turn_rate, K - 2) if K > 2 else np.zeros(0)
    turns = np.where([stance[k] != stance[k - 1] for k in range(2, K)], turns, 0.0)
    yaw_keys = np.cumsum(np.concatenate([[rng.uniform(-np.pi, np.pi)], [0.0], turns]))
    yaw = keyframe_track(times, yaw_keys, t)
    local[:, 0] = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), yaw)
    root, local = place_on_floor(body, local, rng.uniform(-0.5, 0.5, 2), still=int(np.ceil((hold + blend) * FPS)) + 1)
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


# ---------------------------------------------------------------------------
# On the floor: a smooth root, stance feet flat and still, swing feet above the floor
# ---------------------------------------------------------------------------
STANCE_HEIGHT_M = 0.01
"""A foot whose lowest sole point is this close to the floor (m) in the pivoting placement ..."""
STANCE_SPEED_MS = 1.0
"""... and whose ankle moves slower than this (m/s) stands (or the foot carries the body)."""
HANDOVER_S = 0.1
"""A foot that stops carrying the body stands this much longer (s): the weight passes to the
other foot in double support, not within a frame."""
ROOT_SMOOTH_S = 0.2
"""Gaussian σ (s) of the root's horizontal path: where the support passes to the other foot its
velocity changes over about half a second, not within a frame (at σ = 0.1 s a reversal of the
sideways sway reached 7 m/s², more than a foot's support allows: the heavy and tall bodies fell
over in physics playback; 3 m/s² at 0.2 s)."""
HEIGHT_SMOOTH_S = 0.067
"""Gaussian σ (s) of the root's height, after an erosion over ±2σ (so it never rises above the
height the stance legs reach: a drop onto the other foot is taken by the knees)."""
EASE_S = 0.15
"""A foot turns from its held rotation to its drawn one, and back, over this long (s) around a stance."""
SWING_CLEARANCE_M = 0.01
"""A swing foot's sole is kept at least this high (m)."""
LEG_SMOOTH_S = 0.04
"""Gaussian σ (s) of the solved legs' rotations: where the ankle's limits or a swing's start change
the IK's answer quickly, the joints still turn at most ~15 rad/s."""
ROLL_PASSES = 4
"""Times the legs are solved again for a foot rolled by its ankle's limits (:func:`_solve_legs`)."""
MAX_REACH = 0.995
"""A standing leg that does not carry the body reaches at most this fraction of its length."""
SIDE_NAMES = ("Left", "Right")


def sole_points(body, pos: np.ndarray, gq: np.ndarray) -> np.ndarray:
    """``(T, 2, 8, 3)`` the sole corners of the left, right foot (the humanoid's foot wedge:
    heel 0.032 H behind the ankle, breadth 0.056 H at the ball, flat at the toe end site's
    height; H the body height) for joint positions ``pos (T, J, 3)`` and global rotations
    ``gq (T, J, 4)``."""
    H, sk = body.height, body.skel
    out = []
    for s in SIDE_NAMES:
        toe = sk.offsets[sk.index(f"{s}Toe_End")]
        xh, xt, w = -0.032 * H, float(toe[0]), 0.028 * H
        pts = np.array([(x, sy * f * w + toe[1], toe[2]) for sy in (-1.0, 1.0)
                        for x, f in ((xh, 0.45), (xh + 0.015 * H, 0.75), (0.7 * xt, 1.0), (xt, 0.6))])
        j = sk.index(f"{s}Foot")
        out.append(pos[:, j, None] + cv.quat_rotate(gq[:, j, None], pts[None]))
    return np.stack(out, 1)


def place_on_floor(body, local: np.ndarray, xy0: np.ndarray, still: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(root (T, 3), local (T, J, 4))``: the drawn poses ``local`` (root yaw and joint rotations)
    put on the floor, starting at ``xy0`` (m); the first ``still`` frames (the body standing
    still) keep their drawn pose.

    First the body pivots about its lowest sole point (:func:`_pivot_root`: that point stays
    where it is while it is the lowest, the support passing to another point 1 cm lower): the
    drawn motion's steps, but the root's velocity jumps where the support passes. Then the root's
    horizontal path is smoothed (:data:`ROOT_SMOOTH_S`), each stance phase's foot (:func:`_stance`)
    is held at one place and rotation (:func:`_held_feet`), the root's height is the highest the
    carrying leg reaches at its drawn length, eroded and smoothed (:func:`_root_height`), and the
    legs reach their feet by two-bone IK inside the joint limits (:func:`_solve_legs`; a swing foot
    goes from where one stance held it to where the next holds it, above the floor); where the
    solved legs would touch, the drawn ones come back (:func:`_apart`); fast turns of the legs are
    smoothed and any foot left below the floor is raised (:func:`_smooth_fast_legs`,
    :func:`_lift_feet`). The upper body and the root's rotation are unchanged."""
    T = local.shape[0]
    pos, gq = forward_kinematics(body.skel, np.zeros((T, 3)), local)
    sole = sole_points(body, pos, gq)
    root0, support = _pivot_root(sole, xy0)
    root = root0.copy()
    root[:, :2] = gaussian_smooth(root0[:, :2], ROOT_SMOOTH_S * FPS)
    stance, carry = _stance(sole, pos, root0, support, body)
    held_pos, held_rot = _held_feet(body, pos + root0[:, None], gq, stance, still)
    root[:, 2] = _root_height(body, pos, root, held_pos, stance, carry)
    legs = _apart(body, local, pos, gq, root, _solve_legs(body, local, pos, gq, root, held_pos, held_rot, stance))
    return root, _lift_feet(body, pos, gq, root, _smooth_fast_legs(body, legs))


def _smooth_fast_legs(body, local: np.ndarray, fast: float = 10.0, spread: int = 4) -> np.ndarray:
    """``local (T, J, 4)`` with the leg joints' rotations smoothed (Gaussian :data:`LEG_SMOOTH_S`)
    around the frames where one of them turns faster than ``fast`` rad/s (eased in and out over
    ``spread`` frames), then put back inside their limit boxes."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    out = local.copy()
    joints = [f"{s}{b}" for s in SIDE_NAMES for b in ("UpLeg", "Leg", "Foot")]
    idx = [body.skel.index(j) for j in joints]
    speed = cv.quat_angle(local[1:, idx], local[:-1, idx]).max(axis=1) * FPS
    hot = np.concatenate([[0.0], (speed > fast).astype(float)])
    if not hot.any():
        return out
    w = np.clip(2.0 * uniform_filter1d(maximum_filter1d(hot, 2 * spread + 1, mode="nearest"), spread,
                                       mode="nearest"), 0.0, 1.0)[:, None]
    for j, i in zip(joints, idx):
        q = cv.quat_fix_sign(local[:, i], axis=0)
        sm = gaussian_smooth(q, LEG_SMOOTH_S * FPS)
        q = (1.0 - w) * q + w * sm
        out[:, i] = _clamp_to_limits(q / np.linalg.norm(q, axis=-1, keepdims=True), j)
    return out


def _apart(body, local: np.ndarray, pos: np.ndarray, gq: np.ndarray, root: np.ndarray, solved: np.ndarray,
           spread: int = 6) -> np.ndarray:
    """``solved (T, J, 4)``, but where its legs come closer than
    :func:`~totalcap.sim.studio.motions._common.min_leg_gap` (a held foot next to the other leg)
    the legs solved for the drawn feet instead (``pos``, ``gq``: the drawn pose about a root at the
    origin; each foot where the drawn pose has it relative to the new ``root``, kept above the
    floor: the drawn legs, which do not collide), eased in and out over ``spread`` frames."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    fk, _ = forward_kinematics(body.skel, root, solved)
    close = (leg_gap(body, fk) < min_leg_gap(body)).astype(float)
    if not close.any():
        return solved
    sk = body.skel
    feet = [sk.index(f"{s}Foot") for s in SIDE_NAMES]
    free = _solve_legs(body, local, pos, gq, root, pos[:, feet] + root[:, None], gq[:, feet],
                       np.zeros((len(root), 2), bool))
    w = np.clip(uniform_filter1d(maximum_filter1d(close, 2 * spread + 1, mode="nearest"), spread, mode="nearest")
                * 2.0, 0.0, 1.0)
    out = solved.copy()
    for j in (sk.index(f"{s}{b}") for s in SIDE_NAMES for b in ("UpLeg", "Leg", "Foot")):
        out[:, j] = cv.quat_slerp(solved[:, j], free[:, j] * np.sign(np.sum(solved[:, j] * free[:, j], -1,
                                                                           keepdims=True) + 1e-12), w)
    return out


def _lift_feet(body, pos: np.ndarray, gq: np.ndarray, root: np.ndarray, local: np.ndarray) -> np.ndarray:
    """``local (T, J, 4)`` with each foot that goes below the floor raised by its depth (spread over
    ±3 frames) by its leg (:func:`_leg_ik`, the foot's rotation kept; ``pos``, ``gq``: the drawn
    pose about a root at the origin, ``root (T, 3)`` the new root)."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    sk = body.skel
    out = local.copy()
    fk, fq = forward_kinematics(sk, root, local)
    for s in SIDE_NAMES:
        ia = sk.index(f"{s}Foot")
        depth = np.maximum(-_foot_sole(body, s, fk[:, ia], fq[:, ia])[:, :, 2].min(axis=1), 0.0)
        if depth.max() <= 1e-4:
            continue
        target = fk[:, ia].copy()
        target[:, 2] += uniform_filter1d(maximum_filter1d(depth, 7, mode="nearest"), 7, mode="nearest")
        for j, q in _leg_ik(body, s, pos, gq, root, target, fq[:, ia])[0].items():
            out[:, j] = q
    return out


def _pivot_root(sole: np.ndarray, xy0: np.ndarray, switch: float = 0.01, max_speed: float = 2.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(root (T, 3), support (T,) foot index)``: the root that puts the lowest of the sole points
    ``sole (T, 2, P, 3)`` (relative to the root) on the floor in every frame and keeps it where it
    was while it stays the lowest (the support passes to a point ``switch`` m lower), moving at
    most ``max_speed`` m/s horizontally."""
    T = sole.shape[0]
    fp = sole.reshape(T, -1, 3)
    z = fp[..., 2]
    new = np.empty((T, 3))
    new[0, :2] = xy0
    new[:, 2] = -z.min(axis=1)
    k = int(np.argmin(z[0]))
    sup = np.empty(T, int)
    sup[0] = k
    vmax = max_speed / FPS
    for t in range(1, T):
        kn = int(np.argmin(z[t]))
        if z[t, kn] < z[t, k] - switch:
            k = kn
        step = fp[t - 1, k, :2] - fp[t, k, :2]
        n = np.linalg.norm(step)
        if n > vmax:
            step *= vmax / n
        new[t, :2] = new[t - 1, :2] + step
        sup[t] = k
    return new, sup // sole.shape[2]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` the runs of True in ``mask (T,)``."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _stance(sole, pos, root0, support, body, min_gap: int = 12, min_run: int = 4
            ) -> tuple[np.ndarray, np.ndarray]:
    """``(stance (T, 2), carry (T, 2))`` bool: the left, right foot stands in the pivoting placement
    ``root0``: it carries the body (``support``) or did so less than :data:`HANDOVER_S` ago (that
    is ``carry``), or its lowest sole point is
    within :data:`STANCE_HEIGHT_M` of the floor and its ankle slower than :data:`STANCE_SPEED_MS`;
    gaps shorter than ``min_gap`` frames are closed and stands shorter than ``min_run`` frames
    (other than carrying) dropped."""
    T = sole.shape[0]
    low = sole[..., 2].min(axis=2) + root0[:, 2, None]
    sk = body.skel
    ank = np.stack([pos[:, sk.index(f"{s}Foot"), :2] for s in SIDE_NAMES], 1) + root0[:, None, :2]
    v = np.linalg.norm(np.gradient(ank, 1.0 / FPS, axis=0), axis=-1)
    out, carrying = np.zeros((T, 2), bool), np.zeros((T, 2), bool)
    for f in (0, 1):
        carry = support == f
        for a, b in _runs(carry):
            carry[b:b + int(round(HANDOVER_S * FPS))] = True
        st = carry | ((low[:, f] < STANCE_HEIGHT_M) & (v[:, f] < STANCE_SPEED_MS))
        for a, b in _runs(~st):
            if a > 0 and b < T and b - a < min_gap:
                st[a:b] = True
        for a, b in _runs(st):
            if b - a < min_run and not carry[a:b].any():
                st[a:b] = False
        out[:, f] = st
        carrying[:, f] = carry
    return out, carrying


def _held_feet(body, pos: np.ndarray, gq: np.ndarray, stance: np.ndarray, still: int = 0
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(ankle (T, 2, 3), rotation (T, 2, 4))``: where each foot is held in its stance phases
    (``stance (T, 2)``; elsewhere the drawn foot), from the drawn foot (``pos (T, J, 3)`` world, in
    the pivoting placement, where the carrying foot stays put; ``gq (T, J, 4)``): at the phase's
    mean ankle position, flat on the floor at its mean heading (a pure turn about Z) where the
    drawn shank lets the ankle do that inside its limits (:func:`_flat_fits`), otherwise at its
    mean rotation; lowered or raised so that its lowest sole corner is on the floor. A phase that
    starts in the first ``still`` frames keeps the pose of its first frame."""
    sk = body.skel
    ankle = np.stack([pos[:, sk.index(f"{s}Foot")] for s in SIDE_NAMES], 1)
    rot = np.stack([gq[:, sk.index(f"{s}Foot")] for s in SIDE_NAMES], 1)
    for f, s in enumerate(SIDE_NAMES):
        fwd = cv.quat_rotate(rot[:, f], np.array([1.0, 0.0, 0.0]))
        shank = gq[:, sk.index(f"{s}Leg")]
        for a, b in _runs(stance[:, f]):
            span = slice(a, a + 1) if a < still else slice(a, b)
            flat = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), np.array(np.arctan2(fwd[span, 1].sum(),
                                                                                        fwd[span, 0].sum())))
            if _flat_fits(f"{s}Foot", shank[span], flat):
                q = flat
            else:
                q = cv.quat_fix_sign(rot[span, f], axis=0).mean(axis=0)
                q = q / np.linalg.norm(q)
            ankle[a:b, f, :2] = ankle[span, f, :2].mean(axis=0)
            ankle[a:b, f, 2] = -_foot_sole(body, s, np.zeros((1, 3)), q[None])[0, :, 2].min()
            rot[a:b, f] = q
    return ankle, rot


def _flat_fits(joint: str, shank: np.ndarray, flat: np.ndarray, margin: float = 0.05) -> bool:
    """Whether the ankle ``joint`` holds the foot at rotation ``flat (4,)`` under the shank
    rotations ``shank (n, 4)`` within its limit box shrunk by ``margin`` rad."""
    e = joint_angles(cv.quat_mul(cv.quat_conj(shank), flat[None]), joint)
    box = limits_array(joint)
    return bool(np.all((e >= box[:, 0] + margin) & (e <= box[:, 1] - margin)))


def _clamp_to_limits(q: np.ndarray, joint: str) -> np.ndarray:
    """Local rotations ``q (T, 4)`` of ``joint`` moved into its limit box (Euler angles clipped)
    where they leave it; the others unchanged."""
    e = joint_angles(q, joint)
    box = limits_array(joint)
    c = np.clip(e, box[:, 0], box[:, 1])
    out = np.asarray(q, float).copy()
    bad = np.any(np.abs(c - e) > 0, axis=1)
    out[bad] = cv.euler_to_quat(c[bad], LIMIT_EULER_ORDER)
    return out


def _swing_blend(stance: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(before (T,), after (T,), s (T,))`` for one foot's ``stance (T,)``: each frame's correction
    is that of frame ``before`` blended into that of frame ``after`` by ``s`` (a stance frame: its
    own; a swing frame: the last stance frame before it into the first after it, minimum jerk over
    the swing; before the first stance or after the last, the nearest one's)."""
    T = len(stance)
    t = np.arange(T)
    idx = np.flatnonzero(stance)
    if not len(idx):
        return t, t, np.zeros(T)
    before = idx[np.clip(np.searchsorted(idx, t, side="right") - 1, 0, len(idx) - 1)]
    after = idx[np.clip(np.searchsorted(idx, t, side="left"), 0, len(idx) - 1)]
    span = np.maximum(after - before, 1)
    s = np.where(after > before, smoothstep((t - before) / span), 0.0)
    return before, after, s


def _root_height(body, pos: np.ndarray, root: np.ndarray, held: np.ndarray, stance: np.ndarray,
                 carry: np.ndarray, radius_s: float = 2 * HEIGHT_SMOOTH_S) -> np.ndarray:
    """``(T,)`` the root's height: the highest at which every standing foot (``held (T, 2, 3)``
    where ``stance (T, 2)``) is within :data:`MAX_REACH` of the leg's length from its hip, and the
    carrying one (``carry (T, 2)``) at its hip's drawn hip–ankle distance (``pos (T, J, 3)``: the
    drawn pose about a root at the origin), the root's horizontal position ``root (T, 3)`` given; then eroded (running minimum over ±``radius_s``) and smoothed
    (Gaussian :data:`HEIGHT_SMOOTH_S`, truncated at the same radius), so that it never rises above
    that height and its vertical velocity changes over about 0.1 s."""
    from scipy.ndimage import gaussian_filter1d, minimum_filter1d

    sk = body.skel
    T = pos.shape[0]
    top = np.full(T, np.inf)
    for f, s in enumerate(SIDE_NAMES):
        hip, ank = pos[:, sk.index(f"{s}UpLeg")], pos[:, sk.index(f"{s}Foot")]
        reach = np.where(carry[:, f], np.minimum(np.linalg.norm(ank - hip, axis=1), body.leg), MAX_REACH * body.leg)
        dxy = np.linalg.norm(root[:, :2] + hip[:, :2] - held[:, f, :2], axis=1)
        z = held[:, f, 2] + np.sqrt(np.maximum(reach ** 2 - dxy ** 2, (0.5 * reach) ** 2)) - hip[:, 2]
        top = np.where(stance[:, f], np.minimum(top, z), top)
    ok = np.isfinite(top)
    top = np.interp(np.arange(T), np.flatnonzero(ok), top[ok])
    r = int(round(radius_s * FPS))
    return gaussian_filter1d(minimum_filter1d(top, 2 * r + 1, mode="nearest"), HEIGHT_SMOOTH_S * FPS,
                             mode="nearest", truncate=r / (HEIGHT_SMOOTH_S * FPS))


def _foot_targets(body, side: str, free: np.ndarray, free_rot: np.ndarray, held: np.ndarray,
                  held_rot: np.ndarray, stance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(ankle (T, 3), rotation (T, 4))`` of foot ``side``: the held pose in stance; in swing the
    drawn foot (``free``, ``free_rot``: its pose on the new root) moved by the position correction
    (held − drawn) of the stance before it, blending into that of the stance after it
    (:func:`_swing_blend`), so the foot leaves and reaches the floor where it is held, and turned
    from and to the held rotation over :data:`EASE_S` after and before a stance; then
    lifted where its sole comes within :data:`SWING_CLEARANCE_M` of the floor (0 at the stance,
    reached over 3 frames)."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    before, after, sb = _swing_blend(stance)
    dpos = held - free
    dpos = (1.0 - sb[:, None]) * dpos[before] + sb[:, None] * dpos[after]
    T = len(free)
    near = np.minimum(np.abs(np.arange(T) - before), np.abs(after - np.arange(T)))
    hq = cv.quat_fix_sign(held_rot, axis=0)
    hq = cv.quat_slerp(hq[before], hq[after], sb)
    hq = hq * np.sign(np.sum(hq * free_rot, axis=-1, keepdims=True) + 1e-12)
    ankle = free + dpos
    rot = cv.quat_slerp(free_rot, hq, smoothstep(1.0 - near / (EASE_S * FPS)))
    ramp = np.where(stance, 0.0, np.minimum(near / 3.0, 1.0)) if stance.any() else np.ones(T)
    need = np.maximum(SWING_CLEARANCE_M * ramp - _foot_sole(body, side, ankle, rot)[:, :, 2].min(axis=1), 0.0)
    ankle[:, 2] += uniform_filter1d(maximum_filter1d(need, 7, mode="nearest"), 7, mode="nearest") * ramp
    return ankle, rot


def _solve_legs(body, local: np.ndarray, pos: np.ndarray, gq: np.ndarray, root: np.ndarray,
                held: np.ndarray, held_rot: np.ndarray, stance: np.ndarray) -> np.ndarray:
    """``local (T, J, 4)`` with each leg's hip, knee and ankle rotations solved so that the foot
    reaches its target (:func:`_foot_targets`; ``pos``, ``gq``: the drawn pose about a root at the
    origin, ``root (T, 3)`` the new root, ``held``, ``held_rot``: the held feet, ``stance (T, 2)``)
    inside the joint limits (:func:`_leg_ik`). Where the ankle's limits keep the foot from the
    target rotation, the foot rolls about the sole corner lowest in the rotation it can take,
    that corner kept where the target pose has it (on the floor in stance), and the leg is
    solved again for that pose (:data:`ROLL_PASSES` times); a foot still below the floor then is
    raised by its depth (spread over ±3 frames) and solved once more."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    sk = body.skel
    out = local.copy()
    for f, s in enumerate(SIDE_NAMES):
        ia = sk.index(f"{s}Foot")
        target, rot = _foot_targets(body, s, pos[:, ia] + root, gq[:, ia], held[:, f], held_rot[:, f],
                                    stance[:, f])
        target, got = _roll_feet(body, s, pos, gq, root, target, rot)
        legs, got = _leg_ik(body, s, pos, gq, root, target, got)
        for j, q in legs.items():
            out[:, j] = q
        fk, fq = forward_kinematics(sk, root, out)
        depth = np.maximum(-_foot_sole(body, s, fk[:, ia], fq[:, ia])[:, :, 2].min(axis=1), 0.0)
        if depth.max() > 1e-4:
            target[:, 2] += uniform_filter1d(maximum_filter1d(depth, 7, mode="nearest"), 7, mode="nearest")
            for j, q in _leg_ik(body, s, pos, gq, root, target, got)[0].items():
                out[:, j] = q
    return cv.quat_fix_sign(out, axis=0)


def _roll_feet(body, side: str, pos: np.ndarray, gq: np.ndarray, root: np.ndarray, target: np.ndarray,
               rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(ankle target (T, 3), foot rotation (T, 4))`` of leg ``side`` that its joint limits allow
    (:func:`_solve_legs`): where :func:`_leg_ik` cannot turn the foot to ``rot``, the rotation it
    can, the ankle moved so that the lowest sole corner in that rotation stays where ``target``,
    ``rot`` have it."""
    c0 = _foot_sole(body, side, np.zeros_like(target), rot)
    moved, got = target, _leg_ik(body, side, pos, gq, root, target, rot)[1]
    for _ in range(ROLL_PASSES):
        rolled = cv.quat_angle(got, rot) > 1e-9
        if not rolled.any():
            break
        c1 = _foot_sole(body, side, np.zeros_like(target), got)
        k = np.argmin(c1[:, :, 2], axis=1)
        shift = np.where(rolled[:, None], c0[np.arange(len(k)), k] - c1[np.arange(len(k)), k], 0.0)
        moved = target + gaussian_smooth(shift, 1.5)
        got = _leg_ik(body, side, pos, gq, root, moved, np.where(rolled[:, None], got, rot))[1]
    return moved, got


def _leg_ik(body, side: str, pos: np.ndarray, gq: np.ndarray, root: np.ndarray, target: np.ndarray,
            rot: np.ndarray) -> tuple[dict, np.ndarray]:
    """``({joint index: local (T, 4)}, foot rotation (T, 4))``: leg ``side``'s hip, knee and ankle
    by two-bone IK onto the ankle ``target (T, 3)`` (the knee bending towards the drawn thigh's
    forward axis turned by half the foot's change of heading, so that the hip and the ankle share
    the twist) and the ankle turning the foot to ``rot (T, 4)``, each clamped to its limit box
    (:func:`_clamp_to_limits`); the foot's global rotation they give."""
    sk = body.skel
    iu, ik, ia = sk.index(f"{side}UpLeg"), sk.index(f"{side}Leg"), sk.index(f"{side}Foot")
    fwd = _turned(cv.quat_rotate(gq[:, iu], np.array([1.0, 0.0, 0.0])),
                  0.5 * _wrap_angle(_heading(rot) - _heading(gq[:, ia])))
    G1, G2, _ = leg_ik(pos[:, iu] + root, target, fwd, body.thigh, body.shank)
    hip = _clamp_to_limits(cv.mat_to_quat(np.swapaxes(cv.quat_to_mat(gq[:, 0]), -1, -2) @ G1), f"{side}UpLeg")
    knee = _clamp_to_limits(cv.mat_to_quat(np.swapaxes(G1, -1, -2) @ G2), f"{side}Leg")
    shank = cv.quat_mul(cv.quat_mul(gq[:, 0], hip), knee)
    ankle = _clamp_to_limits(cv.quat_mul(cv.quat_conj(shank), rot), f"{side}Foot")
    return {iu: hip, ik: knee, ia: ankle}, cv.quat_normalize(cv.quat_mul(shank, ankle))


def _foot_sole(body, side: str, ankle: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """``(T, 8, 3)`` the sole corners (:func:`sole_points`) of foot ``side`` with its ankle at
    ``ankle (T, 3)`` and its global rotation ``rot (T, 4)``."""
    T = len(ankle)
    sk = body.skel
    j = sk.index(f"{side}Foot")
    pos = np.zeros((T, sk.num_joints, 3))
    gq = np.zeros((T, sk.num_joints, 4))
    gq[..., 0] = 1.0
    pos[:, j], gq[:, j] = ankle, rot
    return sole_points(body, pos, gq)[:, SIDE_NAMES.index(side)]


def _heading(q: np.ndarray) -> np.ndarray:
    """``(T,)`` the heading (rad about Z) of the local x axis of rotations ``q (T, 4)``."""
    x = cv.quat_rotate(q, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(x[:, 1], x[:, 0])


def _wrap_angle(a: np.ndarray) -> np.ndarray:
    """``a`` wrapped to [−π, π), rad."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def _turned(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``v (T, 3)`` turned about Z by ``angle (T,)``, rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)
