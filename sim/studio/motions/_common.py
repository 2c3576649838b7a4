"""Shared pieces of the procedural motions: body dimensions, Euler poses inside the joint
limits, the T-pose introduction, two-bone leg IK, collision checks, keyframe tracks.

Conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, Z up, quaternions w x y z; the
skeleton is the TotalCapture body (:func:`totalcap.sim.core.topology.default_skeleton` or a scaled one):
joint names from :data:`totalcap.sim.core.topology.TC_JOINTS` plus toe/hand/head end sites, rest T-pose
facing +X, left +Y. Joint angles are Euler angles in
:data:`totalcap.sim.studio.joint_limits.LIMIT_EULER_ORDER` (intrinsic y, x, z) about the joint's
local axes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.joint_limits import JOINT_LIMITS, LIMIT_EULER_ORDER, limits_array
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics

FPS = 60.0
SIDES = ("Left", "Right")
UPPER = ("Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head",
         "RightShoulder", "RightArm", "RightForeArm", "RightHand",
         "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand")
LOWER = ("RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot")


# ---------------------------------------------------------------------------
# Body dimensions from the skeleton
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Body:
    """Dimensions of a TotalCapture-topology skeleton, metres (rest pose, Z up)."""

    skel: Skeleton
    thigh: float          # hip joint -> knee
    shank: float          # knee -> ankle
    ankle_h: float        # ankle above the toe end site (the floor) at rest
    foot_fwd: float       # ankle -> toe tip, forward
    hip_half: float       # Hips -> hip joint, lateral
    hip_drop: float       # Hips above the hip joints
    hips_h: float         # standing Hips height with the toes on the floor (T-pose)
    shoulder_half: float  # body axis -> shoulder (glenohumeral) joint, lateral
    height: float

    @property
    def leg(self) -> float:
        return self.thigh + self.shank


def body_of(skel: Skeleton) -> Body:
    """Measure ``skel`` (must have the TotalCapture joint names and the toe end sites)."""
    need = ["Hips", "Neck", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe_End", "LeftArm", "RightToe_End"]
    missing = [n for n in need if n not in skel.names]
    if missing:
        raise ValueError(f"procedural motions need a TotalCapture-topology skeleton; missing {missing}")
    r = skel.rest_positions()
    i = skel.index
    toe_z = min(r[i("LeftToe_End"), 2], r[i("RightToe_End"), 2])
    return Body(
        skel=skel,
        thigh=float(np.linalg.norm(r[i("LeftLeg")] - r[i("LeftUpLeg")])),
        shank=float(np.linalg.norm(r[i("LeftFoot")] - r[i("LeftLeg")])),
        ankle_h=float(r[i("LeftFoot"), 2] - r[i("LeftToe_End"), 2]),
        foot_fwd=float(r[i("LeftToe_End"), 0] - r[i("LeftFoot"), 0]),
        hip_half=float(abs(r[i("LeftUpLeg"), 1] - r[i("Hips"), 1])),
        hip_drop=float(r[i("Hips"), 2] - r[i("LeftUpLeg"), 2]),
        hips_h=float(r[i("Hips"), 2] - toe_z),
        shoulder_half=float(abs(r[i("LeftArm"), 1] - r[i("Hips"), 1])),
        height=float(r[:, 2].max() - toe_z),
    )


# ---------------------------------------------------------------------------
# Euler angles inside the limits
# ---------------------------------------------------------------------------
def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def joint_angles(q: np.ndarray, joint: str) -> np.ndarray:
    """Euler angles ``(..., 3)`` (order y, x, z; radians) of local rotations ``q (..., 4)`` w x y z.

    Every rotation has two Tait-Bryan triples, ``(a, b, c)`` and ``(a+π, π−b, c+π)``;
    this returns, per rotation, the one nearer to (ideally inside) ``joint``'s limit box,
    so that a rotation is inside the limits iff the returned triple is. (Matters for the
    arms, whose box reaches past the gimbal angle ``x = ±π/2``.)
    """
    e1 = cv.quat_to_euler(q, LIMIT_EULER_ORDER)
    e2 = _wrap(np.stack([e1[..., 0] + np.pi, np.pi - e1[..., 1], e1[..., 2] + np.pi], -1))
    if joint not in JOINT_LIMITS:
        return e1
    b = limits_array(joint)

    def excess(e):
        return np.sum(np.maximum(b[:, 0] - e, 0) + np.maximum(e - b[:, 1], 0), axis=-1)

    return np.where((excess(e2) < excess(e1) - 1e-12)[..., None], e2, e1)


def limit_excess(motion: Motion) -> dict[str, float]:
    """Largest excursion (radians) outside its joint-limit box, per limited joint of ``motion``."""
    out = {}
    for j in JOINT_LIMITS:
        if j not in motion.skeleton.names:
            continue
        e = joint_angles(motion.local_quat[:, motion.skeleton.index(j)], j)
        b = limits_array(j)
        out[j] = float(np.max(np.maximum(b[:, 0] - e, 0) + np.maximum(e - b[:, 1], 0)))
    return out


def pose_quats(skel: Skeleton, angles: dict[str, np.ndarray], T: int) -> np.ndarray:
    """Local rotations ``(T, J, 4)`` w x y z from ``{joint: Euler (T, 3) or (3,)}`` (order y x z);
    other joints identity."""
    q = np.zeros((T, skel.num_joints, 4))
    q[..., 0] = 1.0
    for j, a in angles.items():
        q[:, skel.index(j)] = cv.euler_to_quat(np.broadcast_to(np.asarray(a, float), (T, 3)), LIMIT_EULER_ORDER)
    return q


def neutral_angles(arm_down: float = 1.42, elbow: float = 0.15) -> dict[str, np.ndarray]:
    """A relaxed standing pose: arms hanging ``arm_down`` rad below the T-pose, elbows slightly bent."""
    return {
        "RightArm": np.array([0.0, arm_down, 0.0]), "LeftArm": np.array([0.0, -arm_down, 0.0]),
        "RightForeArm": np.array([0.0, 0.0, elbow]), "LeftForeArm": np.array([0.0, 0.0, -elbow]),
    }


# ---------------------------------------------------------------------------
# Smooth timing and keyframe tracks
# ---------------------------------------------------------------------------
def smoothstep(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk 0 -> 1 on x in [0, 1] (clipped): 10x³ − 15x⁴ + 6x⁵."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


def keyframe_track(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Monotone cubic (PCHIP) through keyframes ``values (K, ...)`` at ``times (K,)``, sampled at ``t``.

    PCHIP never overshoots its keyframes, so a track whose keyframes are inside a
    box stays inside it.
    """
    from scipy.interpolate import PchipInterpolator

    v = np.asarray(values, float)
    return PchipInterpolator(times, v.reshape(len(times), -1), axis=0, extrapolate=False)(
        np.clip(t, times[0], times[-1])).reshape((len(t),) + v.shape[1:])


def gaussian_smooth(x: np.ndarray, sigma_frames: float, axis: int = 0) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d

    return gaussian_filter1d(np.asarray(x, float), sigma_frames, axis=axis, mode="nearest") if sigma_frames > 0 else x


# ---------------------------------------------------------------------------
# T-pose introduction
# ---------------------------------------------------------------------------
def with_tpose_intro(body: Body, root: np.ndarray, local: np.ndarray, hold: float, blend: float,
                     name: str, meta: dict) -> Motion:
    """The motion ``(root (T,3), local (T,J,4))`` with its first ``hold`` seconds replaced by the
    T-pose (the IMU calibration pose: identity local rotations, feet on the floor, facing the
    motion's initial heading) and the next ``blend`` seconds a minimum-jerk slerp into it.

    The generator must keep the body still (standing) for ``hold + blend`` seconds.
    """
    T = local.shape[0]
    t = np.arange(T) / FPS
    w = smoothstep((t - hold) / max(blend, 1e-9))
    # T-pose: the root's heading only
    fwd = cv.quat_rotate(local[:, 0], np.array([1.0, 0.0, 0.0]))
    yaw = np.arctan2(fwd[:, 1], fwd[:, 0])
    tq = np.zeros_like(local)
    tq[..., 0] = 1.0
    tq[:, 0] = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), yaw)
    troot = root.copy()
    troot[:, 2] = body.hips_h
    lq = cv.quat_slerp(tq, local, np.broadcast_to(w[:, None], local.shape[:2]))
    rp = troot + w[:, None] * (root - troot)
    meta = dict(meta)
    meta.update({"tpose_hold_s": hold, "tpose_blend_s": blend})
    return Motion(body.skel, rp, cv.quat_fix_sign(lq, axis=0), FPS, name=name, meta=meta)


# ---------------------------------------------------------------------------
# Leg IK (analytic, two bones)
# ---------------------------------------------------------------------------
def leg_ik(hip: np.ndarray, ankle: np.ndarray, forward: np.ndarray, thigh: float, shank: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-bone IK for a leg, knee bending towards ``forward``.

    Args:
        hip, ankle: ``(T, 3)`` world positions of the hip joint and the ankle target.
        forward: ``(T, 3)`` direction the knee should point (the foot's heading).
        thigh, shank: bone lengths.

    Returns:
        ``G_thigh (T, 3, 3)``, ``G_shank (T, 3, 3)`` global rotations (rest: bones
        along −Z, knee hinge about the local Y axis; knee flexion is a positive
        rotation about Y) and ``reach (T,)``, the hip–ankle distance over the leg
        length before clamping (> 1: the ankle was out of reach).
    """
    d = ankle - hip
    dist = np.linalg.norm(d, axis=-1)
    reach = dist / (thigh + shank)
    dmax = (thigh + shank) * (1 - 1e-6)
    dmin = abs(thigh - shank) + 1e-6
    dc = np.clip(dist, dmin, dmax)
    u = d / np.maximum(dist, 1e-12)[:, None]
    f = forward - np.sum(forward * u, -1, keepdims=True) * u
    f = f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-12)
    cos_a = np.clip((thigh ** 2 + dc ** 2 - shank ** 2) / (2 * thigh * dc), -1, 1)
    a = np.arccos(cos_a)
    knee = hip + thigh * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * f)
    foot = knee + shank * _unit(hip + dc[:, None] * u - knee)

    def frame(bone_dir, fwd):
        z = -_unit(bone_dir)                      # local +Z is opposite the bone (bone along −Z)
        x = _unit(fwd - np.sum(fwd * z, -1, keepdims=True) * z)
        y = np.cross(z, x)
        return np.stack([x, y, z], axis=-1)      # columns = local axes in world

    G1 = frame(knee - hip, f)
    # the shank shares the thigh's hinge axis y
    y = G1[..., 1]
    z2 = -_unit(foot - knee)
    x2 = np.cross(y, z2)
    G2 = np.stack([x2, y, z2], axis=-1)
    return G1, G2, reach


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


# ---------------------------------------------------------------------------
# Collisions: arms vs torso, leg vs leg
# ---------------------------------------------------------------------------
def _seg_dist(p0, p1, q0, q1):
    """Closest distance between segments p0-p1 and q0-q1, ``(..., 3)`` each -> ``(...)`` (sampled)."""
    s = np.linspace(0, 1, 9)
    P = p0[..., None, :] + s[:, None] * (p1 - p0)[..., None, :]
    Q = q0[..., None, :] + s[:, None] * (q1 - q0)[..., None, :]
    return np.min(np.linalg.norm(P[..., :, None, :] - Q[..., None, :, :], axis=-1), axis=(-1, -2))


def torso_penetration(body: Body, pos: np.ndarray, gq: np.ndarray) -> np.ndarray:
    """``(T,)`` how deep (normalised, > 0 = inside) the elbows, forearms and hands go into the torso.

    The torso is an elliptic cylinder around the Hips–Neck line (from a little below
    the hips to the neck), in the Spine2 frame: half-depth 0.65·b, half-width
    ``b = 0.75 ×`` the shoulder half-width. Checked points: elbow, mid-forearm, wrist,
    mid-hand and hand tip of both arms.
    """
    sk = body.skel
    i = sk.index
    hips, neck = pos[:, i("Hips")], pos[:, i("Neck")]
    R = cv.quat_to_mat(gq[:, i("Spine2")])
    b = 0.75 * body.shoulder_half
    a = 0.65 * b
    below = 0.5 * body.hip_drop + 0.04 * body.height
    axis = neck - hips
    L = np.linalg.norm(axis, axis=-1)
    pts = []
    for s in SIDES:
        e, w, h = pos[:, i(f"{s}ForeArm")], pos[:, i(f"{s}Hand")], pos[:, i(f"{s}Hand_End")]
        pts += [e, 0.5 * (e + w), w, 0.5 * (w + h), h]
    P = np.stack(pts, 1) - hips[:, None]                        # (T, K, 3)
    loc = np.einsum("tji,tkj->tki", R, P)                       # in the Spine2 frame
    along = np.einsum("tki,ti->tk", P, axis) / np.maximum(L, 1e-9)[:, None] ** 2
    inside_h = (along >= -below / np.maximum(L, 1e-9)[:, None]) & (along <= 1.0)
    r2 = (loc[..., 0] / a) ** 2 + (loc[..., 1] / b) ** 2
    pen = np.where(inside_h, 1.0 - np.sqrt(r2), -np.inf)
    return pen.max(axis=1)


def leg_gap(body: Body, pos: np.ndarray) -> np.ndarray:
    """``(T,)`` closest distance (m) between the left and right leg segments (thigh, shank, foot)."""
    i = body.skel.index
    segs = {}
    for s in SIDES:
        segs[s] = [(pos[:, i(f"{s}UpLeg")], pos[:, i(f"{s}Leg")]), (pos[:, i(f"{s}Leg")], pos[:, i(f"{s}Foot")]),
                   (pos[:, i(f"{s}Foot")], pos[:, i(f"{s}Toe_End")])]
    d = np.full(pos.shape[0], np.inf)
    for a in segs["Left"]:
        for b in segs["Right"]:
            d = np.minimum(d, _seg_dist(a[0], a[1], b[0], b[1]))
    return d


def min_leg_gap(body: Body) -> float:
    """The smallest allowed :func:`leg_gap`: 0.55 × the rest distance between the hip joints."""
    return 0.55 * 2 * body.hip_half


def collisions(body: Body, root: np.ndarray, local: np.ndarray) -> np.ndarray:
    """``(T,)`` bool: a frame where an arm enters the torso or the legs come too close."""
    pos, gq = forward_kinematics(body.skel, root, local)
    return (torso_penetration(body, pos, gq) > 0) | (leg_gap(body, pos) < min_leg_gap(body))


# ---------------------------------------------------------------------------
# Contact: per-frame grounding and planted feet
# ---------------------------------------------------------------------------
def foot_points(body: Body, pos: np.ndarray) -> np.ndarray:
    """``(T, 4, 3)`` contact points: left toe, left heel, right toe, right heel (heel = ankle − ankle height)."""
    i = body.skel.index
    pts = []
    for s in SIDES:
        pts.append(pos[:, i(f"{s}Toe_End")])
        pts.append(pos[:, i(f"{s}Foot")] - np.array([0.0, 0.0, body.ankle_h]))
    return np.stack(pts, 1)


def plant_feet(body: Body, root: np.ndarray, local: np.ndarray, switch: float = 0.01,
               max_speed: float = 2.0) -> np.ndarray:
    """A new root trajectory ``(T, 3)`` that puts the lowest foot contact point (:func:`foot_points`)
    on z = 0 in every frame and keeps the supporting point fixed horizontally from the previous
    frame (no skating): the body moves about whichever point supports it. The support passes to
    another point only once that one is ``switch`` m lower (so two points level on the floor do not
    hand over every frame), and the root never moves faster than ``max_speed`` m/s horizontally.
    The root's own horizontal motion in ``root`` is ignored after the first frame."""
    pos, _ = forward_kinematics(body.skel, np.zeros_like(root), local)
    fp = foot_points(body, pos)                              # relative to the root
    z = fp[..., 2]
    T = root.shape[0]
    new = np.empty_like(root)
    new[0, :2] = root[0, :2]
    new[:, 2] = -z.min(axis=1)
    k = int(np.argmin(z[0]))
    vmax = max_speed / FPS
    for t in range(1, T):
        kn = int(np.argmin(z[t]))
        if z[t, kn] < z[t, k] - switch:
            k = kn
        step = fp[t - 1, k, :2] - fp[t, k, :2]             # keep point k where it was at t-1
        n = np.linalg.norm(step)
        if n > vmax:
            step *= vmax / n
        new[t, :2] = new[t - 1, :2] + step
    return new
