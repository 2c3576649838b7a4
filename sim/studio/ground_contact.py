"""Ground contact of a played motion: stance feet planted on the floor by leg IK.

One home for the planting that both playbacks use. The physics playback plants its reference
(:func:`plant_stance_feet`, vertically: the root's height and a stance leg shortened); the
kinematic playback plants the retargeted motion itself (:func:`plant_motion`): the same vertical
planting, each stance phase's foot held at one place on the floor, every foot kept on or
above it, and a swing foot moving fast kept clear of it. A foot is in stance where its lowest
point is below ``stance_height`` and it moves slower than ``stance_speed`` (the source's own foot
height and speed, as played on the humanoid). Where the motion sits or kneels on the floor (the pelvis or a knee near it for a
while), its feet are left as they are and the frames are reported.

All work on MuJoCo ``qpos (T, nq)`` of a :class:`~totalcap.sim.studio.humanoid.Humanoid` (the free
root, then one ball joint per body, w x y z); metres, seconds, radians, Z up, floor z = 0.
"""
from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
from scipy.ndimage import gaussian_filter1d

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.humanoid import Humanoid
from totalcap.sim.studio.playback import FOOT_POINTS, STANCE_GLIDE_SPEED_MS, geom_lowest_z, motion_to_qpos

STANCE_HEIGHT_M = 0.03
"""A foot whose lowest point is below this height (m) ..."""
STANCE_SPEED_MS = 0.3
"""... and that moves slower than this (m/s) is in stance."""
GLIDE_SPEED_MS = STANCE_GLIDE_SPEED_MS
"""A sole point moving horizontally faster than this (m/s) is not held (real heels touch down at
well under 1 m/s: a faster one near the floor is a swing foot passing low)."""
SWING_CLEARANCE_M = 0.01
"""A sole point of a foot in swing (none of its points standing) that moves horizontally faster
than :data:`GLIDE_SPEED_MS` is kept at least this high (m): twice
:data:`totalcap.sim.studio.playback.BRUSH_HEIGHT_M`, under which it would brush the floor."""
FLOOR_SIT_HEIGHT_M = 0.05
"""The pelvis's lowest point below this height (m) sits on the floor ..."""
FLOOR_KNEEL_HEIGHT_M = 0.10
"""... a knee joint below this height (m) kneels on it ..."""
FLOOR_CONTACT_MIN_S = 0.25
"""... when it lasts at least this long (s)."""


def _two_bone(m: mujoco.MjModel, d: mujoco.MjData, hb: int, kb: int, ab: int, hq: int, kq: int,
              target: np.ndarray) -> None:
    """Move the ankle (body ``ab``) of the leg hip ``hb`` – knee ``kb`` to ``target`` (world, m),
    analytically: the knee flexes about its own y axis (the lateral axis of the world-aligned
    rest frame; positive = the shank swings back) to the hip–target distance (law of cosines,
    within reach), then the hip turns the leg onto the target by the least rotation. Changes
    ``d.qpos`` (the hip and knee ball joints at ``hq``, ``kq``) and runs ``mj_kinematics``."""
    H, K, A = d.xpos[hb].copy(), d.xpos[kb].copy(), d.xpos[ab].copy()
    l1, l2 = np.linalg.norm(K - H), np.linalg.norm(A - K)
    dist = np.clip(np.linalg.norm(target - H), abs(l1 - l2) + 1e-4, l1 + l2 - 1e-4)
    cur = np.arccos(np.clip(np.dot(H - K, A - K) / (l1 * l2), -1.0, 1.0))        # interior knee angle
    want = np.arccos(np.clip((l1 * l1 + l2 * l2 - dist * dist) / (2 * l1 * l2), -1.0, 1.0))
    flex = cur - want
    d.qpos[kq:kq + 4] = cv.quat_mul(d.qpos[kq:kq + 4],
                                    cv.axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), flex))
    mujoco.mj_kinematics(m, d)
    a, b = d.xpos[ab] - H, target - H
    axis = np.cross(a, b)
    n = np.linalg.norm(axis)
    if n > 1e-12:
        ang = np.arctan2(n, np.dot(a, b))
        turn = cv.axis_angle_to_quat(axis / n, ang)                  # world rotation, a -> b
        hip_world = cv.quat_mul(turn, d.xquat[hb])
        parent = d.xquat[int(m.body_parentid[hb])]
        d.qpos[hq:hq + 4] = cv.quat_mul(cv.quat_conj(parent), hip_world)
        mujoco.mj_kinematics(m, d)


def plant_stance_feet(humanoid: Humanoid, qpos: np.ndarray, fps: float, stance_height: float = STANCE_HEIGHT_M,
                      stance_speed: float = STANCE_SPEED_MS, smooth_s: float = 0.05, max_shift: float = 0.08,
                      iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Put the reference's stance feet on the floor z = 0; returns ``(root (T,), feet (T, 2))``,
    the vertical shifts (m) applied to the root and to the left, right foot (``qpos (T, nq)``
    is changed in place).

    A retargeted clip's stance feet hover over the floor or sink into it by a few centimetres
    where the source's legs and floor differ from the humanoid's (CMU 131_01 on the default
    humanoid: a stance foot 25 mm up in single support, another 55 mm down after a landing;
    the recording's floor also drifts). Played through physics, a hovering stance leaves the
    body in free fall (both feet off the floor: 10 % of that clip's frames, unplanted) and it
    lands hard;
    a sinking foot is stopped by the floor at the speed the reference drove it down. Here a
    foot is in stance where its lowest point is below ``stance_height`` (m) and moves slower
    than ``stance_speed`` (m/s). Per frame with a stance foot, the root
    moves vertically so that the highest stance foot touches the floor (interpolated across
    frames without one, so a jump or a flight phase keeps its height profile), and every
    other stance foot is raised by shortening its leg (the knee flexed to the hip–ankle
    distance and the hip turned onto the target, analytically, then hip and knee flexion
    refined by ``iterations`` damped least-squares steps on the foot's position), and the ankle
    restores the foot's orientation. Both shifts are smoothed over ``smooth_s`` (Gaussian
    σ, s) and capped at ``max_shift`` (m). A foot in the air is carried by the root shift
    only.
    """
    T = len(qpos)
    root_shift, foot_shift = np.zeros(T), np.zeros((T, 2))
    if T < 3:
        return root_shift, foot_shift
    z, _, stance = _foot_tracks(humanoid, qpos, fps, stance_height, stance_speed)
    if not stance.any():
        return root_shift, foot_shift
    root_shift, foot_shift = _vertical_shifts(z, stance, max(smooth_s * fps, 1e-6), max_shift)
    qpos[:, 2] += root_shift
    offset = np.zeros((T, 2, 3))
    offset[..., 2] = foot_shift
    _move_feet(humanoid, qpos, offset, iterations)
    return root_shift, foot_shift


def _vertical_shifts(z: np.ndarray, stance: np.ndarray, sigma: float, max_shift: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``(root (T,), feet (T, 2))`` vertical shifts (m) of :func:`plant_stance_feet` from the feet's
    lowest points ``z (T, 2)`` and ``stance (T, 2)`` (at least one stance frame), Gaussian ``sigma``
    in frames, capped at ``max_shift``: the root puts the highest stance foot on the floor, each
    stance foot's own shift puts it there too (below 0.1 mm: 0)."""
    T = len(z)
    top = np.where(stance, z, -np.inf).max(axis=1)                                # highest stance foot
    idx = np.flatnonzero(stance.any(axis=1))
    root_shift = np.clip(gaussian_filter1d(np.interp(np.arange(T), idx, -top[idx]), sigma, mode="nearest"),
                         -max_shift, max_shift)
    zr = z + root_shift[:, None]
    foot_shift = np.clip(gaussian_filter1d(np.where(stance, -zr, 0.0), sigma, axis=0, mode="nearest"),
                         -max_shift, max_shift)
    foot_shift[np.abs(foot_shift) < 1e-4] = 0.0
    return root_shift, foot_shift


def _foot_tracks(humanoid: Humanoid, qpos: np.ndarray, fps: float, stance_height: float,
                 stance_speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(z (T, 2), xy (T, 2, 2), stance (T, 2))``: the lowest point of the left, right foot (m above
    the floor), the foot body's horizontal position (m) and whether the foot is in stance (lower
    than ``stance_height``, slower than ``stance_speed``), for the trajectory ``qpos (T, nq)``."""
    m = humanoid.model
    d = mujoco.MjData(m)
    T = len(qpos)
    fb = [humanoid.body_ids[n] for n in ("LeftFoot", "RightFoot")]
    geoms = [[g for g in humanoid.body_geom_ids if int(m.geom_bodyid[g]) == b] for b in fb]
    z = np.empty((T, 2))                                 # each foot's lowest point, m
    xy = np.empty((T, 2, 2))                             # and its body origin, horizontally
    for i in range(T):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        z[i] = [geom_lowest_z(m, d, g).min() for g in geoms]
        xy[i] = d.xpos[fb, :2]
    speed = np.linalg.norm(np.gradient(xy, 1.0 / fps, axis=0), axis=-1)           # (T, 2)
    speed = np.hypot(speed, np.gradient(z, 1.0 / fps, axis=0))                      # and vertically
    return z, xy, (z < stance_height) & (speed < stance_speed)


def _move_feet(humanoid: Humanoid, qpos: np.ndarray, offset: np.ndarray, iterations: int,
               turn: np.ndarray | None = None) -> None:
    """Move the left, right foot of ``qpos (T, nq)`` (in place) by ``offset (T, 2, 3)`` (m, world)
    where it is not zero: the leg by :func:`_two_bone`, refined by ``iterations`` damped
    least-squares steps of hip and knee flexion on the foot's position, the foot's orientation
    kept by the ankle (turned by ``turn (T, 2)`` rad about the world vertical, if given)."""
    m = humanoid.model
    d = mujoco.MjData(m)
    jp = np.zeros((3, m.nv))
    dq = np.zeros(m.nv)
    for f, side in enumerate(("Left", "Right")):
        fb = humanoid.body_ids[f"{side}Foot"]
        hip, knee, ankle = (m.joint(f"{side}{j}") for j in ("UpLeg", "Leg", "Foot"))
        hb, kb = int(m.jnt_bodyid[hip.id]), int(m.jnt_bodyid[knee.id])
        hq, kq, aq = (int(j.qposadr[0]) for j in (hip, knee, ankle))
        cols = [int(hip.dofadr[0]) + k for k in range(3)] + [int(knee.dofadr[0]) + 1]   # knee: flexion (y)
        moved = np.any(offset[:, f] != 0.0, axis=1) if turn is None else np.any(offset[:, f] != 0.0, axis=1) | (
            turn[:, f] != 0.0)
        for i in np.flatnonzero(moved):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            target = d.xpos[fb] + offset[i, f]
            quat = d.xquat[fb].copy()
            if turn is not None and turn[i, f] != 0.0:
                quat = cv.quat_mul(cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), turn[i, f]), quat)
            _two_bone(m, d, hb, kb, fb, hq, kq, target)
            for _ in range(iterations):          # refine (the leg is bent now: no singularity)
                e = target - d.xpos[fb]
                if np.linalg.norm(e) < 1e-5:
                    break
                mujoco.mj_jacBody(m, d, jp, None, fb)
                J = jp[:, cols]
                dq[:] = 0.0
                dq[cols] = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(3), e)
                mujoco.mj_integratePos(m, d.qpos, dq, 1.0)
                mujoco.mj_kinematics(m, d)
            d.qpos[aq:aq + 4] = cv.quat_mul(cv.quat_conj(d.xquat[kb]), quat)     # the foot's orientation back
            qpos[i] = d.qpos


# ---------------------------------------------------------------------------
# Kinematic playback: the motion itself planted
# ---------------------------------------------------------------------------
def floor_contact_frames(humanoid: Humanoid, qpos: np.ndarray, fps: float) -> dict[str, np.ndarray]:
    """Where the motion rests on the floor with more than its feet: ``{"pelvis": (T,) bool,
    "knee": (T,) bool}``, runs of at least :data:`FLOOR_CONTACT_MIN_S` where the pelvis's lowest
    point is below :data:`FLOOR_SIT_HEIGHT_M` (sitting) or a knee joint below
    :data:`FLOOR_KNEEL_HEIGHT_M` (kneeling)."""
    m = humanoid.model
    d = mujoco.MjData(m)
    T = len(qpos)
    hips = humanoid.body_ids[humanoid.skeleton.names[0]]
    pelvis_geoms = [g for g in humanoid.body_geom_ids if int(m.geom_bodyid[g]) == hips]
    knees = [humanoid.body_ids[n] for n in ("LeftLeg", "RightLeg")]
    sit, kneel = np.zeros(T, bool), np.zeros(T, bool)
    for i in range(T):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        sit[i] = bool(pelvis_geoms) and geom_lowest_z(m, d, pelvis_geoms).min() < FLOOR_SIT_HEIGHT_M
        kneel[i] = d.xpos[knees, 2].min() < FLOOR_KNEEL_HEIGHT_M
    n = int(np.ceil(FLOOR_CONTACT_MIN_S * fps))
    return {"pelvis": _long_runs(sit, n), "knee": _long_runs(kneel, n)}


def _long_runs(x: np.ndarray, n: int) -> np.ndarray:
    """``x (T,)`` bool with its runs of True shorter than ``n`` frames set False."""
    out = np.zeros_like(x)
    for a, b in _runs(x):
        if b - a >= n:
            out[a:b] = True
    return out


def _runs(x: np.ndarray) -> list[tuple[int, int]]:
    """The runs ``[a, b)`` of True in ``x (T,)`` bool."""
    e = np.flatnonzero(np.diff(np.r_[0, x.astype(np.int8), 0]))
    return list(zip(e[::2].tolist(), e[1::2].tolist()))


def _sole_tracks(humanoid: Humanoid, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(soles (T, 2, 2, 3), origins (T, 2, 3))``: world positions (m) of the heel and toe sole sites
    (:data:`totalcap.sim.studio.playback.FOOT_POINTS`) and of the body origin (the ankle) of the left,
    right foot over the trajectory ``qpos (T, nq)``."""
    m = humanoid.model
    d = mujoco.MjData(m)
    sites = [m.site(n).id for n in FOOT_POINTS]
    fb = [humanoid.body_ids[n] for n in ("LeftFoot", "RightFoot")]
    out, org = np.empty((len(qpos), 4, 3)), np.empty((len(qpos), 2, 3))
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out[i] = d.site_xpos[sites]
        org[i] = d.xpos[fb]
    return out.reshape(len(qpos), 2, 2, 3), org


def _sole_contacts(points: np.ndarray, fps: float, resting: np.ndarray) -> np.ndarray:
    """``(T, 2, 2)`` bool: the sole points ``points (T, 2, 2, 3)`` (heel, toe of the left, right foot;
    heights as planted) standing: below :data:`STANCE_HEIGHT_M`, moving vertically slower than
    0.15 m/s and horizontally slower than :data:`GLIDE_SPEED_MS` (a swing heel passing low and fast
    is not standing), outside the ``resting (T,)`` frames, for at least 2 frames in a row."""
    vz = np.gradient(points[..., 2], 1.0 / fps, axis=0)
    vh = np.linalg.norm(np.gradient(points[..., :2], 1.0 / fps, axis=0), axis=-1)
    c = ((points[..., 2] < STANCE_HEIGHT_M) & (np.abs(vz) < 0.15) & (vh < GLIDE_SPEED_MS)
         & ~resting[:, None, None])
    for f in range(2):
        for k in range(2):
            for a, b in _runs(c[:, f, k]):
                if b - a < 2:
                    c[a:b, f, k] = False
    return c


def _ease_out(off: np.ndarray, held: np.ndarray, ramp: int) -> None:
    """Extend offsets ``off (T, ...)`` (in place), zero outside the ``held (T,)`` runs, over ``ramp``
    frames on either side of each run, from the run's end value down to 0 (smoothstep)."""
    T = len(off)
    for a, b in _runs(held):
        for k in range(1, ramp + 1):
            w = 1.0 - k / (ramp + 1)
            w = w * w * (3.0 - 2.0 * w)
            if a - k >= 0 and not held[a - k]:
                off[a - k] += w * off[a]
            if b - 1 + k < T and not held[b - 1 + k]:
                off[b - 1 + k] += w * off[b - 1]


def _hold_feet(soles: np.ndarray, origins: np.ndarray, contact: np.ndarray, ramp: int, max_turn: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(offset (T, 2, 2), turn (T, 2))``: the horizontal move (m) and the turn about the vertical
    through the ankle (rad, at most ``max_turn``) of the left, right foot that hold its standing
    sole points (``contact (T, 2, 2)``) still.

    Over each run of frames with a point of the foot standing, the foot keeps the mean of its
    heading (heel to toe) over the run, and each standing point its mean position (a foot with
    both points standing: the mean of their offsets); both are eased in and out over ``ramp``
    frames on either side of the run."""
    T = len(soles)
    offset, turn = np.zeros((T, 2, 2)), np.zeros((T, 2))
    for f in range(2):
        held = contact[:, f].any(axis=1)
        v = soles[:, f, 1, :2] - soles[:, f, 0, :2]
        head = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
        for a, b in _runs(held):
            turn[a:b, f] = np.clip(head[a:b].mean() - head[a:b], -max_turn, max_turn)
        _ease_out(turn[:, f], held, ramp)
        turn[:, f] = np.clip(turn[:, f], -max_turn, max_turn)
        c, s = np.cos(turn[:, f]), np.sin(turn[:, f])
        rel = soles[:, f, :, :2] - origins[:, f, None, :2]                  # (T, 2, 2) about the ankle
        p = origins[:, f, None, :2] + np.stack([c[:, None] * rel[..., 0] - s[:, None] * rel[..., 1],
                                                s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]], -1)
        acc, n = np.zeros((T, 2)), np.zeros(T)
        for k in range(2):
            for a, b in _runs(contact[:, f, k]):
                acc[a:b] += p[a:b, k].mean(axis=0) - p[a:b, k]
                n[a:b] += 1
        offset[held, f] = acc[held] / n[held, None]
        _ease_out(offset[:, f], held, ramp)
    return offset, turn


def _floor_lift(z: np.ndarray, k: int) -> np.ndarray:
    """Upward shifts ``(T, 2)`` (m) of each foot, smooth, that put lowest points ``z (T, 2)`` on or above
    the floor: the depth below it, its running maximum over ±``k`` frames averaged over ±``k``
    (at least the depth in every frame)."""
    need = np.maximum(-z, 0.0)
    if not need.any():
        return need
    w = 2 * k + 1
    out = np.empty_like(need)
    for f in range(2):
        mx = np.lib.stride_tricks.sliding_window_view(np.pad(need[:, f], k, mode="edge"), w).max(axis=1)
        out[:, f] = np.convolve(np.pad(mx, k, mode="edge"), np.ones(w) / w, mode="valid")
    return out


def _swing_lift(soles: np.ndarray, contact: np.ndarray, resting: np.ndarray, fps: float, k: int) -> np.ndarray:
    """Upward shifts ``(T, 2)`` (m) of the left, right foot that keep its fast sole points
    (``soles (T, 2, 2, 3)`` as planted, horizontally faster than :data:`GLIDE_SPEED_MS`) at least
    :data:`SWING_CLEARANCE_M` above the floor where the foot swings: none of its points standing
    (``contact (T, 2, 2)``) and outside the ``resting (T,)`` frames. Smooth over ±``k`` frames as
    :func:`_floor_lift` on the swing side; 0 where the foot stands."""
    vh = np.linalg.norm(np.gradient(soles[..., :2], 1.0 / fps, axis=0), axis=-1)       # (T, 2, 2)
    swing = ~contact.any(axis=2) & ~resting[:, None]                                    # (T, 2)
    low = np.where((vh > GLIDE_SPEED_MS) & swing[..., None], soles[..., 2] - SWING_CLEARANCE_M, np.inf)
    lift = _floor_lift(low.min(axis=2), k)
    lift[~swing] = 0.0
    return lift


def plant_qpos(humanoid: Humanoid, qpos: np.ndarray, fps: float, smooth_s: float = 0.05,
               max_shift: float = 0.08, ramp_s: float = 0.1, max_turn: float = np.deg2rad(20.0),
               iterations: int = 8) -> dict:
    """Ground contact of a kinematic trajectory ``qpos (T, nq)``, in place; returns what it did.

    The root and the stance feet are planted vertically as :func:`plant_stance_feet` does, and any
    foot still below the floor is lifted onto it (smoothly, never less than its depth); each
    standing sole point is held at its mean position over its contact phase, the foot at its mean
    heading (at most ``max_turn`` rad of correction), both eased in and out over ``ramp_s`` s
    (:func:`_hold_feet`); a foot in swing is lifted where a fast sole point of it passes lower
    than :data:`SWING_CLEARANCE_M` (:func:`_swing_lift`); the leg reaches each foot's new place by
    IK, the foot keeping its (turned) orientation. Frames where the pelvis or a knee rests on the floor
    (:func:`floor_contact_frames`) have no stance, no lift and no hold (the root's vertical shift
    is interpolated across them). The report: ``stance_frames`` per foot, the largest root shift,
    stance-foot shift, hold, turn, lift and swing lift (mm, deg), and the ``floor_contact``
    stretches (s).
    """
    T = len(qpos)
    rep = {"stance_frames": [0, 0], "root_shift_max_mm": 0.0, "foot_shift_max_mm": 0.0,
           "pin_max_mm": 0.0, "turn_max_deg": 0.0, "lift_max_mm": 0.0, "swing_lift_max_mm": 0.0,
           "sitting_frames": 0, "kneeling_frames": 0, "floor_contact": []}
    if T < 3:
        return rep
    floor = floor_contact_frames(humanoid, qpos, fps)
    resting = floor["pelvis"] | floor["knee"]
    rep["sitting_frames"], rep["kneeling_frames"] = int(floor["pelvis"].sum()), int(floor["knee"].sum())
    for part, mask in floor.items():
        rep["floor_contact"] += [{"part": part, "start_s": round(a / fps, 3), "end_s": round((b - 1) / fps, 3)}
                                 for a, b in _runs(mask)]
    z, _, stance = _foot_tracks(humanoid, qpos, fps, STANCE_HEIGHT_M, STANCE_SPEED_MS)
    stance &= ~resting[:, None]
    rep["stance_frames"] = [int(n) for n in stance.sum(axis=0)]
    sigma = max(smooth_s * fps, 1e-6)
    root, feet = (_vertical_shifts(z, stance, sigma, max_shift) if stance.any()
                  else (np.zeros(T), np.zeros((T, 2))))
    lift = _floor_lift(z + root[:, None] + feet, int(np.ceil(smooth_s * fps)))
    lift[resting] = 0.0
    offset = np.zeros((T, 2, 3))
    offset[..., 2] = feet + lift
    soles, origins = _sole_tracks(humanoid, qpos)
    soles[..., 2] += (root[:, None] + offset[..., 2])[..., None]
    contact = _sole_contacts(soles, fps, resting)
    offset[..., :2], turn = _hold_feet(soles, origins, contact, int(round(ramp_s * fps)), max_turn)
    swing = _swing_lift(soles, contact, resting, fps, int(np.ceil(smooth_s * fps)))
    offset[..., 2] += swing
    qpos[:, 2] += root
    _move_feet(humanoid, qpos, offset, iterations, turn)
    rep.update(root_shift_max_mm=float(np.abs(root).max() * 1e3), foot_shift_max_mm=float(np.abs(feet).max() * 1e3),
               pin_max_mm=float(np.linalg.norm(offset[..., :2], axis=-1).max() * 1e3),
               turn_max_deg=float(np.rad2deg(np.abs(turn).max())),
               lift_max_mm=float(lift.max() * 1e3), swing_lift_max_mm=float(swing.max() * 1e3))
    return rep


def plant_motion(humanoid: Humanoid, motion: Motion) -> Motion:
    """``motion`` (on ``humanoid.skeleton``) with ground contact (:func:`plant_qpos`): the root
    translation and the legs' local rotations changed, everything else as it was; what was done
    is in ``meta['ground_contact']`` (shifts in mm, stance frames per foot, the stretches where
    the pelvis or a knee rests on the floor)."""
    qpos = motion_to_qpos(humanoid, motion)
    rep = plant_qpos(humanoid, qpos, motion.fps)
    m = humanoid.model
    lq = motion.local_quat.copy()
    for side in ("Left", "Right"):
        for j in ("UpLeg", "Leg", "Foot"):
            name = f"{side}{j}"
            a = int(m.jnt_qposadr[m.joint(name).id])
            lq[:, motion.skeleton.index(name)] = qpos[:, a:a + 4]
    a = int(m.jnt_qposadr[m.joint("root").id])
    meta = {**motion.meta, "ground_contact": rep}
    return replace(motion, root_pos=qpos[:, a:a + 3].copy(), local_quat=lq, meta=meta)
