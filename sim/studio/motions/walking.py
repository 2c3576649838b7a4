"""Procedural walking: planned footsteps, ankle trajectories, pelvis, two-bone leg IK.

Method (all on the floor z = 0, metres, seconds, 60 fps, Z up):

1. **Footsteps.** Walking bouts separated by standing pauses. In a bout the body
   steers towards random waypoints across a disc of ``area_radius`` (each new one
   on the far side of the middle) (turning at most
   ``max_turn`` rad per step, and back towards the middle, at up to 0.5 rad per step,
   when two steps ahead would leave the disc); each step puts a foot ``step_length`` further along the
   centre line and ``hip half-width`` to its side, toes turned out slightly. A bout
   starts from feet side by side (the first swing is half a stride) and ends with a
   closing step that brings the trailing foot beside the leading one.
2. **Timing.** Heel strikes every ``T_s = step_length / speed``; each foot's stance
   lasts ``1.2 T_s`` (20 % double support at each end), swing ``0.8 T_s``.
3. **Feet.** In stance the foot is flat and fixed; before lift-off the heel rises
   (rotation about the toe tip, which stays put); in swing the ankle follows a
   minimum-jerk path with a lift arc, turning from toe-down to toe-up, the toe
   tip's clearance growing in after lift-off; after heel strike the foot rolls flat
   about the heel (which stays put) in ``0.2 T_s``, the loading response's 10 % of a
   stride.
4. **Pelvis.** Over the mean of the ankles, swayed towards the supporting foot,
   smoothed; its height is the standing height lowered, smoothly, where the legs
   would not reach (which gives the double-support dip of the inverted-pendulum
   gait); pelvic rotation, list and forward tilt follow the step phase.
5. **Legs.** Analytic two-bone IK (hip–knee–ankle), knee bending towards the foot's
   heading; foot orientation from step 3. **Trunk and arms.** The thorax
   counter-rotates against the pelvis, the head keeps facing the heading, the arms
   swing against the legs on the same side with the elbows flexing on the forward
   swing.

Every motion starts with a ``hold``-second T-pose, then blends (``blend`` s) into
standing before the first step.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter1d

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.studio.motions._common import (
    FPS,
    Body,
    body_of,
    gaussian_smooth,
    leg_ik,
    neutral_angles,
    pose_quats,
    smoothstep,
    with_tpose_intro,
)

_Z = np.array([0.0, 0.0, 1.0])


def _rz(a):
    return cv.quat_to_mat(cv.axis_angle_to_quat(np.broadcast_to(_Z, np.shape(a) + (3,)), np.asarray(a)))


def _ry(a):
    return cv.quat_to_mat(cv.axis_angle_to_quat(np.broadcast_to(np.array([0.0, 1.0, 0.0]), np.shape(a) + (3,)),
                                                 np.asarray(a)))


def _rx(a):
    return cv.quat_to_mat(cv.axis_angle_to_quat(np.broadcast_to(np.array([1.0, 0.0, 0.0]), np.shape(a) + (3,)),
                                                 np.asarray(a)))


def _dir(yaw):
    return np.array([np.cos(yaw), np.sin(yaw)])


def _perp(yaw):
    return np.array([-np.sin(yaw), np.cos(yaw)])


def _plan(body: Body, rng: np.random.Generator, seconds: float, t_start: float, speed: float, step: float,
          max_turn: float, area_radius: float, stops: bool, start_xy: np.ndarray, start_yaw: float,
          toe_out: float, bout_s: tuple[float, float], pause_s: tuple[float, float]):
    """Footstep events per foot: ``{side: [(t_lift, t_land, (x, y, yaw)_from, (x, y, yaw)_to, kind), ...]}``
    (kind 'first', 'normal' or 'closing'),
    initial foot placements, and the list of bouts ``(t_begin, t_end)``."""
    Ts = step / speed
    DS, SW = 0.2 * Ts, 0.8 * Ts
    w = body.hip_half
    yaw = start_yaw
    C = np.array(start_xy, float)
    feet = {"Left": (*(C + w * _perp(yaw)), yaw + toe_out), "Right": (*(C - w * _perp(yaw)), yaw - toe_out)}
    init = dict(feet)
    events = {"Left": [], "Right": []}
    bouts = []

    def across(c):
        return _across(rng, c, area_radius)

    wp = across(C)
    returning = False
    t = t_start
    while t + 2.5 * Ts < seconds - 0.6:
        remaining = seconds - 0.6 - t
        bout = min(rng.uniform(*bout_s), remaining) if stops else remaining
        n = max(2, int((bout - SW - SW) // Ts))          # full steps, then a closing step
        side = "Left" if rng.random() < 0.5 else "Right"
        land = t + SW
        lift = t
        for k in range(n + 1):
            closing = k == n
            if not closing:
                if np.linalg.norm(C + 2.0 * step * _dir(yaw)) > area_radius and not returning:
                    wp = across(C)                        # about to stray out: turn back across
                    returning = True
                elif np.linalg.norm(wp - C) < 0.8:
                    wp = across(C)
                yaw, returning = _steer(yaw, wp - C, returning, max_turn)
                C = C + step * _dir(yaw)
            sgn = 1.0 if side == "Left" else -1.0
            other = "Right" if side == "Left" else "Left"
            P = _apart(C + sgn * w * _perp(yaw), np.array(feet[other][:2]), sgn * _perp(yaw), 1.8 * w)
            new = (P[0], P[1], yaw + sgn * toe_out)
            kind = "first" if k == 0 else ("closing" if closing else "normal")
            events[side].append((lift, land, feet[side], new, kind))
            feet[side] = new
            side = "Right" if side == "Left" else "Left"
            lift = land + DS
            land = lift + SW
        t_end = lift - DS            # the closing step's landing
        bouts.append((t, t_end))
        t = t_end + (rng.uniform(*pause_s) if stops else 0.3)
    return events, init, bouts, Ts


def _across(rng: np.random.Generator, c: np.ndarray, area_radius: float) -> np.ndarray:
    """A waypoint on the far side of the middle from ``c`` (back and forth, loops, figures of eight)."""
    away = np.arctan2(-c[1], -c[0]) if np.linalg.norm(c) > 0.3 else rng.uniform(-np.pi, np.pi)
    return rng.uniform(0.4, 0.9) * area_radius * _dir(away + rng.uniform(-1.0, 1.0))


def _steer(yaw: float, to_wp: np.ndarray, returning: bool, max_turn: float) -> tuple[float, bool]:
    """``(yaw, returning)`` after one step towards the waypoint ``to_wp`` away (m): 60 % of the
    heading error, at most ``max_turn`` (0.5 rad when turning back into the area); the return ends
    within 0.3 rad of the waypoint's heading."""
    err = (np.arctan2(to_wp[1], to_wp[0]) - yaw + np.pi) % (2 * np.pi) - np.pi
    turn = max(max_turn, 0.5) if returning else max_turn
    if abs(err) < 0.3:
        returning = False
    return yaw + float(np.clip(0.6 * err, -turn, turn)), returning


def _apart(P: np.ndarray, Q: np.ndarray, lat: np.ndarray, gap: float) -> np.ndarray:
    """Foot placement ``P`` moved along the foot's own side ``lat`` (unit) until it is ``gap``
    (m) from the other foot at ``Q`` (sharp turns); unchanged where it already is."""
    d = P - Q
    if np.linalg.norm(d) < gap:
        b = float(d @ lat)
        c = float(d @ d) - gap ** 2
        P = P + lat * (-b + np.sqrt(max(b * b - c, 0.0)))
    return P


def _about_toe(P, phi: np.ndarray, toe_off: np.ndarray, ah: float) -> np.ndarray:
    """Ankle positions ``(n, 3)`` of a foot placed at ``P = (x, y, yaw)`` pitched by ``phi (n,)`` (toe
    down) about its toe tip, fixed on the floor."""
    toe = np.array([P[0], P[1], 0.0]) + cv.quat_to_mat(cv.axis_angle_to_quat(_Z, np.array(P[2]))) @ toe_off \
        + np.array([0, 0, ah])
    R = _rz(np.full_like(phi, P[2])) @ _ry(phi)
    return toe + np.einsum("tij,j->ti", R, -toe_off)


def _about_heel(P, phi: np.ndarray, heel_back: float, ah: float) -> np.ndarray:
    """Ankle positions ``(n, 3)`` of a foot placed at ``P = (x, y, yaw)`` pitched by ``phi (n,)``
    about its heel (``heel_back`` m behind the ankle, on the floor)."""
    R0 = _rz(np.array(P[2]))
    heel = np.array([P[0], P[1], ah]) + R0 @ np.array([-heel_back, 0.0, -ah])
    R = _rz(np.full_like(phi, P[2])) @ _ry(phi)
    return heel + np.einsum("tij,j->ti", R, np.array([heel_back, 0.0, ah]))


def _foot_track(body: Body, toe_off: np.ndarray, events, init, t: np.ndarray, Ts: float, clearance: float,
                phi_to: float, phi_hs: float):
    """Ankle position ``(T, 3)``, foot yaw ``(T,)`` and pitch ``(T,)`` (positive = toe down) of one foot,
    and ``stance (T,)`` bool (the foot touches the floor)."""
    T = t.shape[0]
    ah = -toe_off[2]
    heel_back = 0.25 * toe_off[0]
    ankle_rest = np.array([0.0, 0.0, ah])                  # ankle above the flat-foot ground point
    x0, y0, yaw0 = init
    pos = np.tile([x0, y0, ah], (T, 1))
    yaw = np.full(T, yaw0)
    pitch = np.zeros(T)
    stance = np.ones(T, bool)
    HO, HR = 0.6 * Ts, 0.2 * Ts

    def place(P, mask):
        pos[mask] = [P[0], P[1], ah]
        yaw[mask] = P[2]
        pitch[mask] = 0.0

    for (tl, td, Pf, Pt, kind) in events:
        # the first step starts from standing (little heel rise); the closing step lands flat
        phi_to_k = phi_to * (0.4 if kind == "first" else 1.0)
        phi_hs_k = phi_hs * (0.25 if kind == "closing" else 1.0)
        # heel-off before lift-off
        m = (t >= tl - HO) & (t < tl)
        if np.any(m):
            ph = phi_to_k * smoothstep((t[m] - (tl - HO)) / HO)
            pos[m] = _about_toe(Pf, ph, toe_off, ah)
            pitch[m] = ph
            yaw[m] = Pf[2]
        # swing
        m = (t >= tl) & (t < td)
        if np.any(m):
            tau = (t[m] - tl) / (td - tl)
            s = smoothstep(tau)
            a0 = _about_toe(Pf, np.array([phi_to_k]), toe_off, ah)[0]
            a1 = _about_heel(Pt, np.array([-phi_hs_k]), heel_back, ah)[0]
            p = a0 + s[:, None] * (a1 - a0)
            p[:, 2] += clearance * np.sin(np.pi * tau) ** 1.5 * (1 + 0.3 * np.sin(np.pi * tau))
            pos[m] = p
            pitch[m] = phi_to_k + (-phi_hs_k - phi_to_k) * smoothstep(tau * 1.3)
            dyaw = (Pt[2] - Pf[2] + np.pi) % (2 * np.pi) - np.pi
            yaw[m] = Pf[2] + s * dyaw
            stance[m] = False
        # heel rocker after heel strike, then flat
        m = (t >= td) & (t < td + HR)
        if np.any(m):
            ph = -phi_hs_k * (1 - smoothstep((t[m] - td) / HR))
            pos[m] = _about_heel(Pt, ph, heel_back, ah)
            pitch[m] = ph
            yaw[m] = Pt[2]
        nxt = [e[0] for e in events if e[0] > td]
        t_next = (min(nxt) - HO) if nxt else np.inf
        place(Pt, (t >= td + HR) & (t < t_next))
    return pos, np.unwrap(yaw), pitch, stance


def _swing_foot(lf: np.ndarray, stance: np.ndarray, G_shank: np.ndarray, ankle: np.ndarray, toe_off: np.ndarray,
                clear: float = 0.01, dorsi_max: float = 0.38) -> np.ndarray:
    """Local foot rotations ``(T, 4)``: in stance as given (flat, heel-off, heel rocker); in swing a
    slerp, relative to the shank, between the local rotations at lift-off and at heel strike, then
    dorsiflexed where needed so the toe tip clears the floor by ``clear`` m (never past
    ``dorsi_max`` rad of dorsiflexion)."""
    lf = cv.quat_fix_sign(lf, axis=0)
    out = lf.copy()
    T = lf.shape[0]
    sw = ~stance
    edges = np.flatnonzero(np.diff(sw.astype(int)))
    starts = [e + 1 for e in edges if sw[e + 1]]
    # the toe clearance grows in over the swing's first 10 % (at lift-off the toe tip is on the floor):
    # quickly at first, so that the toe leaves the floor before it moves much (no scuff), without the
    # one-frame jump to the full clearance that kinked the ankle (~400 rad/s²)
    ramp = np.ones(T)
    for a in starts:
        b = a
        while b < T and sw[b]:
            b += 1
        if b >= T:
            b = T - 1
        tau = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
        out[a:b] = cv.quat_slerp(np.broadcast_to(lf[a - 1], (b - a, 4)), np.broadcast_to(lf[b], (b - a, 4)),
                                 smoothstep(tau))
        u = np.clip(tau / 0.1, 0.0, 1.0)
        ramp[a:b] = u * (2.0 - u)
    # toe clearance in swing: extra dorsiflexion delta >= 0 about the local Y axis
    idx = np.flatnonzero(sw)
    if idx.size:
        Y = np.array([0.0, 1.0, 0.0])

        def toe_z(delta):
            q = cv.quat_mul(out[idx], cv.axis_angle_to_quat(np.broadcast_to(Y, (idx.size, 3)), -delta))
            R = G_shank[idx] @ cv.quat_to_mat(q)
            return ankle[idx, 2] + (R @ toe_off)[:, 2], q

        z0, _ = toe_z(np.zeros(idx.size))
        pitch0 = np.array([_local_pitch(q) for q in out[idx]])
        hi = np.maximum(dorsi_max + pitch0, 0.0)        # most extra dorsiflexion allowed
        lo = np.zeros(idx.size)
        c = clear * ramp[idx]
        need = z0 < c
        for _ in range(25):
            mid = 0.5 * (lo + hi)
            z, _ = toe_z(mid)
            ok = z >= c
            hi = np.where(need & ok, mid, hi)
            lo = np.where(need & ~ok, mid, lo)
        delta = np.where(need, hi, 0.0)
        _, q = toe_z(delta)
        out[idx] = q
    return cv.quat_fix_sign(out, axis=0)


def _smooth_cover(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """A smooth version of ``x (T,)`` that (about) covers it: the running maximum over ±3σ, then
    Gaussian-smoothed with σ = ``sigma_frames``; a narrow peak of ``x`` is widened, not cut down."""
    return gaussian_smooth(maximum_filter1d(x, size=int(6 * sigma_frames) + 1), sigma_frames)


def _local_pitch(q: np.ndarray) -> float:
    """The y (first) angle of the y-x-z Euler decomposition (foot plantarflexion, + = toe down)."""
    return float(cv.quat_to_euler(q, "yxz")[0])


def _keep_apart(feet: dict, gap: float, toe_off: dict, foot_gap: float, shin_h: float) -> None:
    """Push a swinging foot sideways (in place) where its ankle would pass closer than ``gap`` to the
    other ankle (horizontally) or its ankle-toe segment closer than ``foot_gap`` to the other foot or
    to the bottom ``shin_h`` of the other shank;
    the push is smooth in time (the need's running maximum over ±3σ, Gaussian-smoothed with σ = 4
    frames, so it covers ≥ 95 % of the need and the next pass adds the rest) and is shaped by a
    smoothstep bump over each swing (zero, with zero velocity, at lift-off and heel strike). The need
    comes mostly from turns, where the inner foot's straight swing chord cuts towards the other foot.
    (Clipping ``max(smoothed, need)`` and cutting the push at the swing's ends instead put 200–330 m/s²
    one-frame kinks into the swinging ankle.)"""
    from totalcap.sim.studio.motions._common import _seg_dist

    sig = 4.0

    def toe(s):
        a, yaw, pitch, _ = feet[s]
        R = _rz(yaw) @ _ry(pitch)
        return a + np.einsum("tij,j->ti", R, toe_off[s])

    for s, o in (("Left", "Right"), ("Right", "Left")):
        a, yaw, _, stance = feet[s]
        side = 1.0 if s == "Left" else -1.0
        lat = side * np.stack([-np.sin(yaw), np.cos(yaw)], -1)
        taper = _swing_taper(stance, 0.5)
        for _ in range(5):
            d = a[:, :2] - feet[o][0][:, :2]
            dist = np.linalg.norm(d, axis=-1)
            # how far to move along the foot's own side so the ankle distance reaches gap
            bb = np.sum(d * lat, -1)
            cc = dist ** 2 - gap ** 2
            need = np.where(dist < gap, -bb + np.sqrt(np.maximum(bb * bb - cc, 0.0)), 0.0)
            fd = _seg_dist(a, toe(s), feet[o][0], toe(o))
            shin = feet[o][0] + np.array([0.0, 0.0, shin_h])      # the other leg's lower shank
            fd = np.minimum(fd, _seg_dist(a, toe(s), feet[o][0], shin))
            need = np.maximum(need, np.maximum(foot_gap - fd, 0.0))
            need = np.where(stance, 0.0, need)
            if not np.any(need > 1e-4):
                break
            push = _smooth_cover(need, sig) * taper
            a[:, :2] += push[:, None] * lat


def _swing_taper(stance: np.ndarray, edge: float) -> np.ndarray:
    """``(T,)`` 0 in stance, 1 inside each swing, a smoothstep 0 -> 1 over its first ``edge``
    fraction and back over its last (a swing still running at an end of the clip is not tapered there)."""
    T = stance.shape[0]
    out = np.zeros(T)
    sw = np.flatnonzero(~stance)
    if not sw.size:
        return out
    runs = np.split(sw, np.flatnonzero(np.diff(sw) > 1) + 1)
    for r in runs:
        a, b = r[0] - 1, r[-1] + 1                   # the stance frames around the swing
        tau = (r - a) / (b - a)
        up = smoothstep(tau / edge) if a >= 0 else np.ones(r.size)
        down = smoothstep((1 - tau) / edge) if b < T else np.ones(r.size)
        out[r] = np.minimum(up, down)
    return out


def walk_arrays(body: Body, rng: np.random.Generator, seconds: float, *, t_start: float,
                speed: float | None = None, step_length: float | None = None, arm_swing: float | None = None,
                max_turn: float = 0.3, area_radius: float = 2.0, stops: bool = True,
                bout_seconds: tuple[float, float] = (4.0, 9.0), pause_seconds: tuple[float, float] = (0.8, 2.0)):
    """The walking generator without the T-pose introduction.

    Args:
        rng: the only source of randomness (waypoints, bout lengths, defaults).
        seconds: duration.
        t_start: the first step's time, s (standing still before).
        speed: walking speed, m/s (default 1.0–1.4 × sqrt(leg / 0.86 m)).
        step_length: heel strike to heel strike of the other foot, m (default 0.62–0.74 × leg length).
        arm_swing: peak shoulder flexion/extension, rad (default 0.25–0.4).
        max_turn: largest heading change per step, rad (at least 0.5 when turning back into the area).
        area_radius: waypoints lie inside this disc around the origin, m.
        stops: walking bouts (``bout_seconds``) separated by standing pauses (``pause_seconds``);
            False: one bout.

    Ordinary gaits (step up to about 0.8 × leg length, turns up to 0.6 rad per step) stay
    inside :mod:`totalcap.sim.studio.joint_limits` and collision-free; much longer steps or sharper turns can
    push the hip extension or the ankle past them (and lower the pelvis a lot).

    Returns ``root (T, 3)``, ``local (T, J, 4)`` w x y z, ``meta`` (parameters, bouts) and
    ``info``: ``stance {'Left'|'Right': (T,) bool}`` (foot on the floor) and ``moving (T,)``
    (0 standing .. 1 walking).
    """
    sk = body.skel
    legk = body.leg / 0.8575
    speed = float(speed if speed is not None else rng.uniform(1.0, 1.4) * np.sqrt(legk))
    step = float(step_length if step_length is not None else rng.uniform(0.62, 0.74) * body.leg)
    arm_swing = float(arm_swing if arm_swing is not None else rng.uniform(0.25, 0.4))
    n = int(round(seconds * FPS)) + 1
    t = np.arange(n) / FPS
    start_yaw = float(rng.uniform(-np.pi, np.pi))
    start_xy = rng.uniform(-0.5, 0.5, 2)
    events, init, bouts, Ts = _plan(body, rng, seconds, t_start, speed, step, max_turn, area_radius,
                                    stops, start_xy, start_yaw, toe_out=0.06, bout_s=bout_seconds,
                                    pause_s=pause_seconds)

    toe_off = {s: sk.offsets[sk.index(f"{s}Toe_End")] for s in ("Left", "Right")}
    feet = {s: _foot_track(body, toe_off[s], events[s], init[s], t, Ts, clearance=0.07 * body.leg,
                           phi_to=0.75, phi_hs=0.22) for s in ("Left", "Right")}
    _keep_apart(feet, 1.8 * body.hip_half, toe_off, 1.3 * body.hip_half, 0.5 * body.shank)
    pel_xy, heading, wL, g, moving = _pelvis_track(feet, step, Ts)
    # --- pelvis orientation
    yaw_p = heading - 0.08 * g
    tilt = 0.05 * moving
    roll = 0.05 * (2 * wL - 1) * moving
    G_hips = _rz(yaw_p) @ _ry(tilt) @ _rx(roll)
    hip_off = {s: sk.offsets[sk.index(f"{s}UpLeg")] for s in ("Left", "Right")}
    z = _pelvis_height(body, feet, G_hips, pel_xy, hip_off, moving)
    root = np.concatenate([pel_xy, z[:, None]], -1)
    G = _leg_frames(body, feet, root, G_hips, yaw_p, hip_off)
    ang = _upper_body_angles(g, tilt, roll, moving, arm_swing, n)
    local = _assemble_local(sk, pose_quats(sk, ang, n), G, feet, toe_off)
    meta = {"generator": "walking", "speed_mps": speed, "step_length_m": step, "arm_swing_rad": arm_swing,
            "bouts": [(float(a), float(b)) for a, b in bouts]}
    info = {"stance": {"Left": feet["Left"][3], "Right": feet["Right"][3]}, "moving": moving}
    return root, local, meta, info


def _pelvis_track(feet: dict, step: float, Ts: float):
    """``(pel_xy (T, 2), heading (T,), wL (T,), g (T,), moving (T,))`` from the feet's tracks:
    the pelvis's ground point (between the feet, drawn towards the supporting one), its heading,
    the support weight (1 = on the left foot), which leg is ahead (+1 left ahead by a step, −1
    right) and how much the body walks (0 standing .. 1 walking); all smoothed over fractions of
    the step time ``Ts`` (s)."""
    aL, yL, _, sL = feet["Left"]
    aR, yR, _, sR = feet["Right"]
    wL = np.where(sL & ~sR, 1.0, np.where(sR & ~sL, 0.0, 0.5))
    wL = gaussian_smooth(wL, 0.12 * Ts * FPS)
    mid = 0.5 * (aL[:, :2] + aR[:, :2])
    support = wL[:, None] * aL[:, :2] + (1 - wL[:, None]) * aR[:, :2]
    pel_xy = gaussian_smooth(mid + 0.35 * (support - mid), 0.2 * Ts * FPS)
    heading = gaussian_smooth(0.5 * (yL + yR), 0.3 * Ts * FPS)
    fwd = np.stack([np.cos(heading), np.sin(heading)], -1)
    g = np.clip(np.sum((aL[:, :2] - aR[:, :2]) * fwd, -1) / step, -1.2, 1.2)
    g = gaussian_smooth(g, 0.08 * Ts * FPS)
    moving = gaussian_smooth((~(sL & sR)).astype(float), 0.3 * Ts * FPS)   # 0 standing .. 1 walking
    return pel_xy, heading, wL, g, moving


def _pelvis_height(body: Body, feet: dict, G_hips: np.ndarray, pel_xy: np.ndarray, hip_off: dict,
                   moving: np.ndarray) -> np.ndarray:
    """``(T,)`` the pelvis height, m: standing height, lowered where a leg would not reach its
    ankle (at most 98.5 % of the leg's length, smoothed; then 99.4 %, 99.7 %)."""
    aL, aR = feet["Left"][0], feet["Right"][0]
    hips_z0 = body.hips_h - (0.002 + 0.02 * moving) * body.leg

    def zmax(r):
        zs = []
        for s, a in (("Left", aL), ("Right", aR)):
            hip_rel = np.einsum("tij,j->ti", G_hips, hip_off[s])
            dxy = np.linalg.norm(pel_xy + hip_rel[:, :2] - a[:, :2], axis=-1)
            zs.append(a[:, 2] + np.sqrt(np.maximum((r * body.leg) ** 2 - dxy ** 2, 0.0)) - hip_rel[:, 2])
        return np.minimum(*zs)

    z = np.minimum(hips_z0, zmax(0.985))
    z = gaussian_smooth(z, 0.05 * FPS)
    # where the smoothed height still stretches a leg past 99.4 % of its length, lower it smoothly (a
    # running maximum of the excess, then smoothed over 0.05 s, so that it covers the excess); the hard
    # clamp that follows then hardly bites (alone it held the leading leg at 99.7 % of its length for
    # a few frames at each landing and kinked the knee; 98.5 % lowers the pelvis in double support
    # enough to push the trailing ankle past its dorsiflexion limit)
    excess = np.maximum(z - zmax(0.994), 0.0)
    z = z - _smooth_cover(excess, 0.05 * FPS)
    return np.minimum(z, zmax(0.997))


def _leg_frames(body: Body, feet: dict, root: np.ndarray, G_hips: np.ndarray, yaw_p: np.ndarray,
                hip_off: dict) -> dict[str, np.ndarray]:
    """Global rotation matrices ``(T, 3, 3)`` of the hips and of each leg's thigh, shank (two-bone
    IK onto the ankle track, the knee between the foot's and the pelvis's heading, a little
    outwards) and foot (its yaw and pitch)."""
    G = {"Hips": G_hips}
    for s, (a, yw, ph, _) in feet.items():
        hip = root + np.einsum("tij,j->ti", G_hips, hip_off[s])
        sg = 1.0 if s == "Left" else -1.0
        kyaw = 0.5 * (yw + yaw_p) + sg * 0.12
        f3 = np.stack([np.cos(kyaw), np.sin(kyaw), np.zeros_like(yw)], -1)
        G1, G2, _ = leg_ik(hip, a, f3, body.thigh, body.shank)
        G[f"{s}UpLeg"], G[f"{s}Leg"] = G1, G2
        G[f"{s}Foot"] = _rz(yw) @ _ry(ph)
    return G


def _upper_body_angles(g: np.ndarray, tilt: np.ndarray, roll: np.ndarray, moving: np.ndarray,
                       arm_swing: float, Tn: int) -> dict[str, np.ndarray]:
    """Euler angles ``(T, 3)`` (order y x z, relative to the parents, rad) of the trunk, head and
    arms: the thorax turned against the pelvis, the arms swinging opposite to the legs."""
    ang = {}
    thorax_rel = 0.08 * g + 0.05 * g            # thorax turns opposite to the pelvis
    for seg in ("Spine", "Spine1", "Spine2", "Spine3"):
        ang[seg] = np.stack([(-tilt + 0.02 * moving) / 4, -roll / 4, thorax_rel / 4], -1)
    ang["Neck"] = np.stack([0.03 * moving, np.zeros(Tn), -0.5 * 0.05 * g], -1)
    ang["Head"] = np.stack([-0.02 * moving, np.zeros(Tn), -0.5 * 0.05 * g], -1)
    neutral = neutral_angles()
    A = arm_swing * moving
    for s, sg in (("Left", 1.0), ("Right", -1.0)):
        swing = sg * A * g                       # + = arm back (same-side leg forward)
        base = neutral[f"{s}Arm"]
        ang[f"{s}Arm"] = np.stack([swing - 0.04 * moving, np.full(Tn, base[1]), np.zeros(Tn)], -1)
        flex = 0.15 + 0.35 * moving * np.clip(-swing / max(arm_swing, 1e-6), 0, 1) + 0.1 * moving
        ang[f"{s}ForeArm"] = np.stack([np.zeros(Tn), np.zeros(Tn), -sg * flex], -1)
    return ang


def _assemble_local(sk: Skeleton, local: np.ndarray, G: dict, feet: dict, toe_off: dict) -> np.ndarray:
    """``local (T, J, 4)`` (the upper body's, changed in place) with the root and legs from their
    global frames ``G`` (the swing foot pitched by :func:`_swing_foot`)."""
    i = sk.index
    Gq = {k: cv.mat_to_quat(v) for k, v in G.items()}
    local[:, 0] = Gq["Hips"]
    for s in ("Left", "Right"):
        local[:, i(f"{s}UpLeg")] = cv.quat_mul(cv.quat_conj(Gq["Hips"]), Gq[f"{s}UpLeg"])
        local[:, i(f"{s}Leg")] = cv.quat_mul(cv.quat_conj(Gq[f"{s}UpLeg"]), Gq[f"{s}Leg"])
        lf = cv.quat_mul(cv.quat_conj(Gq[f"{s}Leg"]), Gq[f"{s}Foot"])
        local[:, i(f"{s}Foot")] = _swing_foot(lf, feet[s][3], G[f"{s}Leg"], feet[s][0], toe_off[s])
    return local


def walking(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
            hold: float = 1.0, blend: float = 0.8, name: str = "walking", **params) -> Motion:
    """A walking motion at 60 fps on ``skeleton`` (default ``totalcap.sim.core.topology.default_skeleton(1.75)``), see the
    module docstring; ``params`` are those of :func:`walk_arrays` (speed, step_length, arm_swing,
    max_turn, area_radius, stops, bout_seconds, pause_seconds). ``meta['bouts']`` lists the walking
    bouts (start, end) in seconds.
    """
    if skeleton is None:
        from totalcap.sim.core.topology import default_skeleton

        skeleton = default_skeleton(1.75)
    if rng is None:
        raise ValueError("walking needs an explicit rng (np.random.Generator)")
    body = body_of(skeleton)
    root, local, meta, _ = walk_arrays(body, rng, seconds, t_start=hold + blend + 0.5, **params)
    return with_tpose_intro(body, root, local, hold, blend, name, meta)
