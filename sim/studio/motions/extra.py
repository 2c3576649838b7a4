"""Procedural motions where real motion is thin: crouching, kneeling, jumping, turning on the
spot, arm work above the head, sitting down on the floor and getting up.

Each generator has the library's signature ``(skeleton, rng, seconds, **params) -> Motion``
(60 fps, any TotalCapture-topology skeleton, only the ``rng`` it is given) and starts like the
library's other motions with a ~1 s T-pose hold and a blend into standing
(:func:`totalcap.sim.studio.motions._common.with_tpose_intro`). They are built the same way:

1. A **script** of keyframes of named scalar channels in the body's own frame (x forward, y
   left, the floor z = 0): the Hips position and the pelvis's pitch/roll/yaw; per foot its
   ground point, yaw, pitch about the toe tip (+ = heel up, toe down) and lift; the Euler
   angles (order y x z, :mod:`totalcap.sim.studio.joint_limits`) of the spine, neck, head and
   arms. A channel keeps its value until a key changes it; every channel is a monotone cubic
   (PCHIP) through its keys, so it never overshoots them, holds are flat and a key whose
   Euler angles are inside the limit box keeps the whole track inside it.
2. **Legs** by two-bone IK (:func:`totalcap.sim.studio.motions._common.leg_ik`) from the hip
   joints to the ankles, the foot's rotation from its yaw and pitch.
3. The script's frame is placed at a random spot and heading of the capture floor.

Floor contact: the feet (soles and toe tips) stay on or above z = 0. Where the body rests on
the floor, the keys put the contact geometry of the humanoid
(:mod:`totalcap.sim.studio.humanoid`, sizes in fractions of the height and the girths, which a
skeleton does not carry) at the floor for a typical girth: a kneeling knee's joint
:data:`KNEE_ON_FLOOR` × height above it (the shank capsule touches it, girth 1.0), a sitting
pelvis's ellipsoid on it (torso girth 1.2). On the named subject shapes the kneeling shank's
lowest point is then 4 mm in (heavy) to 8 mm above (slim) the floor, the sitting pelvis 5 mm in
to 9 mm above; the Hips keep the legs within 99 % of their length (lowered smoothly where the
keys ask for more).

Generators: :func:`crouch` (squats, flat-footed or deep on the toes), :func:`kneel` (on one
knee or both), :func:`jump` (in place or forward, counter-movement, flight, landing),
:func:`turn` (turning on the spot in small steps), :func:`overhead` (both or one arm above the
head, reaching, now and then on the toes), :func:`floor_sit` (down to the floor, sitting with
the knees up, and back up). :data:`EXTRA_GENERATORS` names them.
Conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, radians, Z up,
quaternions w x y z.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.studio.joint_limits import limits_array
from totalcap.sim.studio.motions._common import (FPS, SIDES, UPPER, Body, body_of, keyframe_track, leg_ik,
                                                  pose_quats, with_tpose_intro)
from totalcap.sim.studio.motions._keys import neutral_pose

KNEE_ON_FLOOR = 0.023
"""A kneeling knee joint's height above the floor, as a fraction of the body height: the
humanoid's shank capsule (radius 0.029 H × leg girth) touches the floor there for a girth
about 1.0, inclined as the kneeling shank is."""
_Y = np.array([0.0, 1.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])
_ARM_SIDE = {"Left": -1.0, "Right": 1.0}     # the right arm's x, z angles; the left's are mirrored


def _rz(a):
    return cv.quat_to_mat(cv.axis_angle_to_quat(np.broadcast_to(_Z, np.shape(a) + (3,)), np.asarray(a, float)))


def _ry(a):
    return cv.quat_to_mat(cv.axis_angle_to_quat(np.broadcast_to(_Y, np.shape(a) + (3,)), np.asarray(a, float)))


def _rx(a):
    X = np.array([1.0, 0.0, 0.0])
    return cv.quat_to_mat(cv.axis_angle_to_quat(np.broadcast_to(X, np.shape(a) + (3,)), np.asarray(a, float)))


# ---------------------------------------------------------------------------
# The keyframe script
# ---------------------------------------------------------------------------
class Script:
    """Keyframes of named scalar channels: ``key(dt, **channels)`` adds a key ``dt`` s after the
    last one, every channel not named keeping its value; :meth:`tracks` samples them."""

    def __init__(self, **start):
        self.times = [0.0]
        self.keys = [dict(start)]
        self.flights: list[dict] = []

    @property
    def now(self) -> float:
        return self.times[-1]

    def key(self, dt: float, **channels) -> None:
        k = dict(self.keys[-1])
        k.update(channels)
        self.times.append(self.now + float(dt))
        self.keys.append(k)

    def hold(self, dt: float) -> None:
        self.key(dt)

    def flight(self, t_dip: float, t_off: float, t_land: float, t_low: float) -> None:
        """Make the Hips' height ballistic between the keys at ``t_off`` and ``t_land`` (same
        height): the parabola under gravity through both, joined to the keys at ``t_dip`` and
        ``t_low`` (lowest points, at rest) by cubic Hermite pieces with the take-off and
        landing speeds, so the height's velocity is continuous. The feet's ``lift`` channels
        follow the parabola in the air (and a 5 cm tuck at the apex), and the feet travel
        horizontally with the Hips (the landing key should keep the take-off's offset)."""
        self.flights.append({"dip": t_dip, "off": t_off, "land": t_land, "low": t_low})

    def tracks(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """``{channel: (T,)}``: PCHIP through the keys, held after the last; flights ballistic."""
        names = self.keys[-1].keys()
        times = np.array(self.times)
        vals = np.array([[k[c] for c in names] for k in self.keys])
        tr = keyframe_track(times, vals, t)
        c = {n: tr[:, i].copy() for i, n in enumerate(names)}
        for f in self.flights:
            z = {k: self.keys[self.times.index(f[k])]["hz"] for k in ("dip", "off", "land", "low")}
            tf = f["land"] - f["off"]
            v0 = GRAVITY * tf / 2
            for a, b, za, zb, va, vb in ((f["dip"], f["off"], z["dip"], z["off"], 0.0, v0),
                                         (f["land"], f["low"], z["land"], z["low"], -v0, 0.0)):
                m = (t >= a) & (t <= b)
                c["hz"][m] = _hermite(t[m] - a, b - a, za, zb, va, vb)
            m = (t > f["off"]) & (t < f["land"])
            tau = t[m] - f["off"]
            par = v0 * tau - 0.5 * GRAVITY * tau ** 2
            c["hz"][m] = z["off"] + par
            k0 = int(np.searchsorted(t, f["off"]))
            for s in ("L", "R"):
                c[f"{s}lift"][m] = par + 0.05 * np.sin(np.pi * tau / tf)
                for a in ("x", "y"):     # the feet travel with the Hips
                    c[f"{s}{a}"][m] = c[f"{s}{a}"][k0] + c[f"h{a}"][m] - c[f"h{a}"][k0]
        return c


GRAVITY = 9.81


def _hermite(s: np.ndarray, T: float, a: float, b: float, va: float, vb: float) -> np.ndarray:
    """The cubic from ``a`` (slope ``va``) at 0 to ``b`` (slope ``vb``) at ``T``, at times ``s``."""
    x = s / T
    h00, h10, h01, h11 = 2 * x ** 3 - 3 * x ** 2 + 1, x ** 3 - 2 * x ** 2 + x, -2 * x ** 3 + 3 * x ** 2, x ** 3 - x ** 2
    return h00 * a + h10 * T * va + h01 * b + h11 * T * vb


def standing_channels(body: Body, width: float = 1.0, toe_out: float = 0.06) -> dict[str, float]:
    """The channels of relaxed standing: feet ``width`` × the hip width apart, Hips over them
    (legs at 99 % of their length), arms hanging (:func:`neutral_pose`)."""
    ch = {"hx": 0.0, "hy": 0.0, "hz": stand_height(body), "pitch": 0.0, "roll": 0.0, "yaw": 0.0}
    for s, sg in (("L", 1.0), ("R", -1.0)):
        ch.update({f"{s}x": 0.0, f"{s}y": sg * width * body.hip_half, f"{s}yaw": sg * toe_out, f"{s}phi": 0.0,
                   f"{s}lift": 0.0, f"{s}kt": sg * 0.1})
    neu = neutral_pose(list(UPPER))
    for j, e in zip(UPPER, neu):
        for a, v in zip("yxz", e):
            ch[f"{j}.{a}"] = float(v)
    return ch


def stand_height(body: Body, reach: float = 0.99) -> float:
    """Hips height (m) with both feet flat under the hip joints and the legs at ``reach`` × their length."""
    return body.ankle_h + reach * body.leg + body.hip_drop


def arm(ch_side: str, y: float, x: float, z: float, elbow: float | None = None) -> dict[str, float]:
    """Channels of one arm (``'Left'`` or ``'Right'``) from the right arm's Euler angles
    (mirrored for the left: x and z change sign) and the elbow flexion (rad)."""
    sg = _ARM_SIDE[ch_side]
    out = {f"{ch_side}Arm.y": y, f"{ch_side}Arm.x": sg * x, f"{ch_side}Arm.z": sg * z}
    if elbow is not None:
        out[f"{ch_side}ForeArm.z"] = sg * elbow
    return out


def spine(flex: float, bend: float = 0.0, twist: float = 0.0) -> dict[str, float]:
    """Channels of the four spine segments sharing a trunk flexion / lateral bend / twist (rad)."""
    out = {}
    for j in ("Spine", "Spine1", "Spine2", "Spine3"):
        out.update({f"{j}.y": flex / 4, f"{j}.x": bend / 4, f"{j}.z": twist / 4})
    return out


def clip_channels(ch: dict[str, float]) -> dict[str, float]:
    """The upper-body Euler channels of ``ch`` clipped into their limit boxes (1 mrad inside)."""
    out = dict(ch)
    for c, v in ch.items():
        if "." in c:
            j, a = c.split(".")
            lo, hi = limits_array(j)["yxz".index(a)]
            out[c] = float(np.clip(v, lo + 1e-3, hi - 1e-3))
    return out


# ---------------------------------------------------------------------------
# From the channels to a motion
# ---------------------------------------------------------------------------
def _toe_offset(body: Body) -> np.ndarray:
    sk = body.skel
    return sk.offsets[sk.index("LeftToe_End")] * np.array([1.0, 0.0, 1.0])


def ankle_about_toe(body: Body, xy: np.ndarray, yaw: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Ankle positions ``(T, 3)`` of feet whose flat-foot ankle ground point is ``xy (T, 2)``, turned
    by ``yaw`` and pitched by ``phi`` (+ = heel up) about the toe tip, which stays on the floor."""
    toe_off = _toe_offset(body)
    Rz = _rz(yaw)
    toe = np.concatenate([xy, np.zeros((len(xy), 1))], -1) + Rz @ toe_off + np.array([0.0, 0.0, body.ankle_h])
    return toe + np.einsum("tij,j->ti", Rz @ _ry(phi), -toe_off)


def build(body: Body, script: Script, seconds: float, origin: np.ndarray, heading: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """``(root (T, 3), local (T, J, 4))`` of ``script`` (its keys in the body frame) placed at the
    floor point ``origin (2,)`` facing ``heading`` (rad), 60 fps, ``seconds`` long; the Hips
    lowered where a leg would be stretched past 99 % of its length (:func:`_reach_drop`)."""
    sk = body.skel
    n = int(round(seconds * FPS)) + 1
    t = np.arange(n) / FPS
    c = script.tracks(t)
    R0 = _rz(np.array(heading))

    def world_xy(x, y):
        return origin + np.stack([x, y], -1) @ R0[:2, :2].T

    root = np.concatenate([world_xy(c["hx"], c["hy"]), c["hz"][:, None]], -1)
    G_hips = _rz(heading + c["yaw"]) @ _ry(c["pitch"]) @ _rx(c["roll"])
    ankles = {}
    for side, s in zip(SIDES, ("L", "R")):
        ankles[side] = ankle_about_toe(body, world_xy(c[f"{s}x"], c[f"{s}y"]), heading + c[f"{s}yaw"], c[f"{s}phi"])
        ankles[side][:, 2] += c[f"{s}lift"]
    root[:, 2] -= _reach_drop(body, root, G_hips, ankles)
    ang = {j: np.stack([c[f"{j}.{a}"] for a in "yxz"], -1) for j in UPPER}
    local = pose_quats(sk, ang, n)
    Gq = {"Hips": cv.mat_to_quat(G_hips)}
    local[:, 0] = Gq["Hips"]
    for side, s in zip(SIDES, ("L", "R")):
        yaw = heading + c[f"{s}yaw"]
        ankle = ankles[side]
        hip = root + np.einsum("tij,j->ti", G_hips, sk.offsets[sk.index(f"{side}UpLeg")])
        ky = yaw + c[f"{s}kt"]
        # the knee bends towards the foot's heading, and up where the hip-ankle line is level (sitting)
        u = ankle - hip
        up = 0.6 * np.clip(1.0 - np.abs(u[:, 2]) / np.linalg.norm(u, axis=-1) / 0.5, 0.0, 1.0)
        fwd = np.stack([np.cos(ky), np.sin(ky), up], -1)
        G1, G2, _ = leg_ik(hip, ankle, fwd, body.thigh, body.shank)
        q1, q2 = cv.mat_to_quat(G1), cv.mat_to_quat(G2)
        qf = cv.mat_to_quat(_rz(yaw) @ _ry(c[f"{s}phi"]))
        local[:, sk.index(f"{side}UpLeg")] = cv.quat_mul(cv.quat_conj(Gq["Hips"]), q1)
        local[:, sk.index(f"{side}Leg")] = cv.quat_mul(cv.quat_conj(q1), q2)
        local[:, sk.index(f"{side}Foot")] = cv.quat_mul(cv.quat_conj(q2), qf)
    return root, cv.quat_fix_sign(local, axis=0)


def _reach_drop(body: Body, root: np.ndarray, G_hips: np.ndarray, ankles: dict, reach: float = 0.99) -> np.ndarray:
    """``(T,)`` how far (m, >= 0) to lower the Hips so that neither leg is stretched past ``reach`` ×
    its length: the excess's running maximum over ±3 frames, Gaussian-smoothed (σ = 3 frames),
    which covers it and keeps the height smooth where the keys ask for more than the legs reach."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    sk = body.skel
    need = np.zeros(len(root))
    for side, a in ankles.items():
        hip = root + np.einsum("tij,j->ti", G_hips, sk.offsets[sk.index(f"{side}UpLeg")])
        dxy2 = np.sum((hip[:, :2] - a[:, :2]) ** 2, -1)
        zmax = a[:, 2] + np.sqrt(np.maximum((reach * body.leg) ** 2 - dxy2, 0.0))
        need = np.maximum(need, hip[:, 2] - zmax)
    need = np.maximum(need, 0.0)
    if not np.any(need > 0):
        return need
    return gaussian_filter1d(maximum_filter1d(need, size=7), 3.0, mode="nearest") * 1.05


def _finish(body: Body, rng: np.random.Generator, script: Script, seconds: float, hold: float, blend: float,
            name: str, meta: dict) -> Motion:
    """The motion of ``script`` at a random place and heading, with the T-pose introduction."""
    if script.now < seconds:
        script.hold(seconds - script.now + 0.1)
    heading = float(rng.uniform(-np.pi, np.pi))
    origin = rng.uniform(-0.5, 0.5, 2)
    root, local = build(body, script, seconds, origin, heading)
    meta = dict(meta, keyframes_s=[round(x, 4) for x in script.times])
    return with_tpose_intro(body, root, local, hold, blend, name, meta)


def _start(skeleton, rng, hold, blend, width: float = 1.0) -> tuple[Body, Script]:
    """The body of ``skeleton`` (default 1.75 m) and a script standing (feet ``width`` × the hip
    width apart) through the T-pose hold and blend and 0.3 s more."""
    if skeleton is None:
        from totalcap.sim.core.topology import default_skeleton

        skeleton = default_skeleton(1.75)
    if rng is None:
        raise ValueError("procedural motions need an explicit rng (np.random.Generator)")
    body = body_of(skeleton)
    sc = Script(**standing_channels(body, width))
    sc.hold(hold + blend + 0.3)
    return body, sc


def _stand(body: Body, width: float = 1.0, **extra) -> dict[str, float]:
    """:func:`standing_channels` with the channels ``extra`` changed."""
    ch = standing_channels(body, width)
    ch.update(extra)
    return ch


# ---------------------------------------------------------------------------
# Crouching
# ---------------------------------------------------------------------------
def crouch_channels(body: Body, depth: float, heels_up: float, width: float) -> dict[str, float]:
    """Squatting ``depth`` (0 standing .. 1 deepest) with the heels up by ``heels_up`` rad (0 flat).

    Built from the leg's angles, inside the limits (:mod:`totalcap.sim.studio.joint_limits`): the
    shank leans forward by up to ``heels_up + 0.3`` rad (the ankle's dorsiflexion limit is 0.40
    rad from the foot) and at most 0.78, the thigh tilts from vertical by up to 1.3 rad, so the
    knee bends up to 2.1 rad (limit 2.4) and the hip flexes thigh tilt + pelvis pitch ≤ 1.75 (limit
    2.0); the pelvis pitches forward 0.45 × depth and the trunk leans on, the arms reach forward."""
    ch = standing_channels(body, width)
    lam = depth * min(heels_up + 0.3, 0.78)
    theta = depth * 1.3
    pitch = 0.45 * depth
    a = ankle_about_toe(body, np.zeros((1, 2)), np.zeros(1), np.array([heels_up]))[0]
    knee = a + body.shank * np.array([np.sin(lam), 0.0, np.cos(lam)])
    hip = knee + body.thigh * np.array([-np.sin(theta), 0.0, np.cos(theta)])
    hips = hip + body.hip_drop * np.array([np.sin(pitch), 0.0, np.cos(pitch)])
    hips[2] = min(hips[2], stand_height(body) + a[2] - body.ankle_h)
    ch.update({"hz": float(hips[2]), "hx": float(hips[0]), "pitch": pitch, "Lphi": heels_up, "Rphi": heels_up,
               "Lkt": 0.15 * depth + 0.1, "Rkt": -0.15 * depth - 0.1})
    ch.update(spine(0.8 * depth))
    for s in SIDES:
        ch.update(arm(s, 0.0, 1.42 * (1 - depth) + 0.2 * depth, 1.2 * depth, 0.15 + 0.3 * depth))
    return clip_channels(ch)


def crouch(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
           hold: float = 1.0, blend: float = 0.8, name: str = "crouch") -> Motion:
    """Squats and crouches: down in 0.7–1.3 s, held 0.5–2.5 s (the trunk swaying, the arms
    moving), up again, a pause; each one flat-footed (depth 0.3–0.85) or deep on the toes
    (heels up 0.4–0.6 rad, depth 0.7–1), feet 1–1.6 × the hip width apart."""
    body, sc = _start(skeleton, rng, hold, blend)
    while sc.now < max(seconds - 3.5, hold + blend + 0.4):
        width = float(rng.uniform(1.0, 1.6))
        deep = rng.random() < 0.45
        depth = float(rng.uniform(0.7, 1.0) if deep else rng.uniform(0.3, 0.85))
        heels = float(rng.uniform(0.4, 0.6)) if deep else 0.0
        sc.key(rng.uniform(0.4, 0.7), **_stand(body, width))
        low = crouch_channels(body, depth, heels, width)
        sc.key(rng.uniform(0.7, 1.3), **low)
        for _ in range(int(rng.integers(0, 3))):
            sway = dict(low)
            sway.update(spine(0.25 * depth + rng.uniform(-0.1, 0.15), rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.3)))
            for s in SIDES:
                sway.update(arm(s, rng.uniform(-0.4, 0.4), rng.uniform(0.1, 1.0), rng.uniform(0.3, 1.5),
                                rng.uniform(0.1, 1.2)))
            sc.key(rng.uniform(0.5, 1.0), **clip_channels(sway))
        sc.key(rng.uniform(0.3, 0.8), **low)
        sc.key(rng.uniform(0.7, 1.3), **_stand(body, width))
        sc.hold(rng.uniform(0.4, 1.2))
    sc.key(0.6, **_stand(body))
    return _finish(body, rng, sc, seconds, hold, blend, name, {"generator": "crouch"})


# ---------------------------------------------------------------------------
# Kneeling
# ---------------------------------------------------------------------------
def kneel_leg(body: Body, phi: float, knee_x: float, lean: float = 0.0) -> tuple[float, float, float]:
    """A kneeling leg with the toes tucked (the foot pitched ``phi`` about its toe tip) and the
    knee joint :data:`KNEE_ON_FLOOR` × height above the floor at ``knee_x`` (body frame):
    ``(foot ground point x, hip joint x, hip joint z)``, the thigh leaning ``lean`` rad forward."""
    a = ankle_about_toe(body, np.zeros((1, 2)), np.zeros(1), np.array([phi]))[0]   # ground point at 0
    kz = KNEE_ON_FLOOR * body.height
    dx = np.sqrt(max(body.shank ** 2 - (a[2] - kz) ** 2, 1e-6))
    foot_x = knee_x - dx - a[0]
    return float(foot_x), float(knee_x + body.thigh * np.sin(lean)), float(kz + body.thigh * np.cos(lean))


def kneel_channels(body: Body, both: bool, side: str, lean: float, pitch: float, knee_x: float = 0.0
                   ) -> dict[str, float]:
    """Kneeling upright on one knee (``side``, 'L' or 'R': that leg's knee on the floor at ``knee_x``,
    below its hip, the other foot flat ahead) or on both (``both``), the toes tucked."""
    ch = standing_channels(body)
    phi = KNEEL_TOE_PITCH
    fx, hipx, hipz = kneel_leg(body, phi, knee_x, lean)
    hx, hz = hipx + body.hip_drop * np.sin(pitch), hipz + body.hip_drop * np.cos(pitch)
    ch.update({"hx": hx, "hz": hz, "pitch": pitch})
    for s in (("L", "R") if both else (side,)):
        ch.update({f"{s}x": fx, f"{s}phi": phi, f"{s}kt": 0.0})
    if not both:
        o = "R" if side == "L" else "L"
        ch.update({f"{o}x": hipx + 0.75 * body.thigh, f"{o}phi": 0.0, f"{o}kt": 0.15 if o == "L" else -0.15})
    ch.update(spine(-0.05))
    return ch


KNEEL_TOE_PITCH = 1.62
"""The kneeling foot's pitch about its toe tip (rad): nearly vertical, the toes tucked under,
0.07 rad inside the ankle's dorsiflexion limit with the shank's incline to the knee."""


def _one_knee_steps(body: Body, rng: np.random.Generator, side: str) -> list[tuple[float, dict]]:
    """Keys from standing down onto one knee: the front leg steps forward and the kneeling leg
    back (each about half the distance), a lunge up on the kneeling foot's toes, then the knee
    down."""
    o = "R" if side == "L" else "L"
    probe = kneel_channels(body, False, side, 0.0, 0.0)
    # the knee's place, so that both feet move about equally
    k = 0.5 * ((0.0 - probe[f"{side}x"]) - probe[f"{o}x"])
    low = kneel_channels(body, False, side, float(rng.uniform(-0.08, 0.1)), float(rng.uniform(0.0, 0.15)), k)
    fb, ff = low[f"{side}x"], low[f"{o}x"]
    lift = 0.06 * body.leg
    st = _stand(body)
    step1 = dict(st, **{f"{o}x": 0.5 * ff, f"{o}lift": lift, "hx": 0.25 * ff})
    split = dict(st, **{f"{o}x": ff, "hx": 0.5 * ff, "hz": st["hz"] - 0.06 * body.leg, f"{side}phi": 0.5})
    step2 = dict(split, **{f"{side}x": 0.5 * fb, f"{side}lift": lift, f"{side}phi": 1.1, "hx": 0.5 * (ff + 0.5 * fb),
                           "hz": split["hz"] - 0.05 * body.leg})
    lunge = dict(split, **{f"{side}x": fb, f"{side}phi": 1.45, "hx": 0.5 * (ff + fb) + 0.1 * body.leg,
                           "hz": 0.5 * (split["hz"] + low["hz"]), "pitch": 0.15, f"{side}kt": 0.0})
    return [(rng.uniform(0.3, 0.4), step1), (rng.uniform(0.25, 0.35), split), (rng.uniform(0.3, 0.4), step2),
            (rng.uniform(0.3, 0.45), lunge), (rng.uniform(0.8, 1.2), low)]


def kneel(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
          hold: float = 1.0, blend: float = 0.8, name: str = "kneel") -> Motion:
    """Kneeling on one knee (a step forward, a step back onto the toes, the knee down) or on both
    (squatting on the toes first, then the knees forward and down), half each, held 1–5 s with
    the arms and trunk moving, and back up the same way."""
    body, sc = _start(skeleton, rng, hold, blend)
    while sc.now < max(seconds - 6.0, hold + blend + 0.4):
        both = rng.random() < 0.5
        side = "L" if rng.random() < 0.5 else "R"
        if both:
            pre = crouch_channels(body, 1.0, 0.6, 1.0)
            low = kneel_channels(body, True, side, float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.05, 0.15)),
                                 knee_x=pre["hx"] + 0.35 * body.leg)
            # the toes tuck (the feet steepen) before the knees come far forward
            mid = {k: 0.5 * (pre[k] + low[k]) for k in pre}
            mid.update({"Lphi": 1.5, "Rphi": 1.5})
            steps = [(rng.uniform(0.9, 1.3), pre), (rng.uniform(0.5, 0.7), mid), (rng.uniform(0.5, 0.7), low)]
        else:
            steps = _one_knee_steps(body, rng, side)
            low = steps[-1][1]
        for dt, ch in steps:
            sc.key(dt, **ch)
        for _ in range(int(rng.integers(1, 4))):
            g = dict(low)
            g.update(spine(rng.uniform(-0.1, 0.4), rng.uniform(-0.2, 0.2), rng.uniform(-0.4, 0.4)))
            for s in SIDES:
                g.update(arm(s, rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 1.4), rng.uniform(-0.3, 1.6),
                             rng.uniform(0.1, 1.8)))
            sc.key(rng.uniform(0.6, 1.3), **clip_channels(g))
        sc.key(rng.uniform(0.5, 0.9), **low)
        for dt, ch in reversed(steps[:-1]):
            sc.key(dt * 1.1, **ch)
        sc.key(rng.uniform(0.5, 0.9), **_stand(body))
        sc.hold(rng.uniform(0.5, 1.5))
    return _finish(body, rng, sc, seconds, hold, blend, name, {"generator": "kneel"})


# ---------------------------------------------------------------------------
# Jumping
# ---------------------------------------------------------------------------
def jump(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
         hold: float = 1.0, blend: float = 0.8, name: str = "jump") -> Motion:
    """Jumps in place or forward (0.25–0.6 m), half each: a counter-movement dip with the arms
    swinging back, the push onto the toes in 0.26 s, a ballistic flight (0.08–0.22 m high, forward
    ones at least 0.12: the Hips follow the parabola exactly, joined to the push and the landing
    with continuous vertical speed, the feet tuck 5 cm), landing on the toes, the heels down and
    a dip to absorb it. ``meta['jumps']`` lists each take-off time, flight time, height and distance."""
    body, sc = _start(skeleton, rng, hold, blend)
    jumps = []
    x = 0.0
    hz0 = stand_height(body)
    while sc.now < max(seconds - 3.5, hold + blend + 0.4):
        fwd = float(rng.uniform(0.25, 0.6)) if rng.random() < 0.5 else 0.0
        h = float(rng.uniform(0.12, 0.22) if fwd else rng.uniform(0.08, 0.22))
        tf = 2 * np.sqrt(2 * h / GRAVITY)
        sc.key(rng.uniform(0.5, 1.0), **_stand(body, **{"hx": x, "Lx": x, "Rx": x}))
        dip = crouch_channels(body, float(rng.uniform(0.25, 0.4)), 0.0, 1.0)
        dip.update({k: dip[k] + x for k in ("hx", "Lx", "Rx")})
        for s in SIDES:
            dip.update(arm(s, 0.9, 1.3, 0.0, 0.3))
        sc.key(rng.uniform(0.35, 0.5), **dip)
        t_dip = sc.now
        # take-off: legs near straight, on the toes; the Hips rise by the toes' lift
        toe_up = ankle_about_toe(body, np.zeros((1, 2)), np.zeros(1), np.array([0.75]))[0]
        up = _stand(body, **{"hz": hz0 + toe_up[2] - body.ankle_h - 0.015 * body.leg, "hx": x + toe_up[0],
                             "Lx": x, "Rx": x, "Lphi": 0.75, "Rphi": 0.75, "pitch": 0.1 if fwd else 0.0})
        for s in SIDES:
            up.update(arm(s, -0.8, 1.2, 0.4, 0.4))
        sc.key(0.26, **up)
        t_off = sc.now
        jumps.append({"takeoff_s": round(t_off, 4), "flight_s": round(tf, 4), "height_m": round(h, 4),
                      "forward_m": round(fwd, 4)})
        sc.key(0.5 * tf, **dict(up, hx=up["hx"] + 0.5 * fwd, Lx=x + 0.5 * fwd, Rx=x + 0.5 * fwd))
        x += fwd
        sc.key(0.5 * tf, **dict(up, hx=x + toe_up[0], Lx=x, Rx=x, pitch=0.05 if fwd else 0.0))
        t_land = sc.now
        absorb = crouch_channels(body, float(rng.uniform(0.2, 0.4)), 0.0, 1.0)
        absorb.update({k: absorb[k] + x for k in ("hx", "Lx", "Rx")})
        sc.key(rng.uniform(0.25, 0.32), **absorb)
        sc.flight(t_dip, t_off, t_land, sc.now)
        sc.key(rng.uniform(0.5, 0.8), **_stand(body, **{"hx": x, "Lx": x, "Rx": x}))
        sc.hold(rng.uniform(0.3, 1.0))
    return _finish(body, rng, sc, seconds, hold, blend, name, {"generator": "jump", "jumps": jumps})


# ---------------------------------------------------------------------------
# Turning on the spot
# ---------------------------------------------------------------------------
def turn(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
         hold: float = 1.0, blend: float = 0.8, name: str = "turn") -> Motion:
    """Turns on the spot by 60–200° to either side, in small steps (each foot lifted and turned
    by up to 0.45 rad about the point between the feet), the head and trunk leading the turn."""
    body, sc = _start(skeleton, rng, hold, blend)
    yaw = 0.0
    w = body.hip_half
    turns = []
    while sc.now < max(seconds - 3.0, hold + blend + 0.4):
        total = float(rng.uniform(1.0, 3.5)) * (1 if rng.random() < 0.5 else -1)
        nsteps = int(np.ceil(abs(total) / 0.45))
        d = total / nsteps
        turns.append({"start_s": sc.now, "turn_rad": total})
        lead, trail = ("L", "R") if total > 0 else ("R", "L")
        sc.key(0.3, **{"Neck.z": float(np.clip(0.5 * np.sign(total), -0.55, 0.55)), **spine(0.0, 0.0, 0.2 * np.sign(total))})
        for _ in range(nsteps):
            yaw += d
            for s in (lead, trail):
                sg = 1.0 if s == "L" else -1.0
                p = np.array([-np.sin(yaw), np.cos(yaw)]) * sg * w
                mid = {f"{s}lift": 0.05 * body.leg, f"{s}x": 0.5 * (sc.keys[-1][f"{s}x"] + p[0]),
                       f"{s}y": 0.5 * (sc.keys[-1][f"{s}y"] + p[1]), f"{s}yaw": yaw - 0.5 * d + sg * 0.06,
                       "yaw": yaw - 0.75 * d}
                sc.key(rng.uniform(0.16, 0.22), **mid)
                sc.key(rng.uniform(0.16, 0.22), **{f"{s}lift": 0.0, f"{s}x": p[0], f"{s}y": p[1],
                                                   f"{s}yaw": yaw + sg * 0.06, "yaw": yaw - 0.5 * d})
                sc.hold(rng.uniform(0.08, 0.15))
        sc.key(0.4, **{"yaw": yaw, "Neck.z": 0.0, **spine(0.0)})
        sc.hold(rng.uniform(0.4, 1.5))
    return _finish(body, rng, sc, seconds, hold, blend, name, {"generator": "turn", "turns": turns})


# ---------------------------------------------------------------------------
# Arm work above the head
# ---------------------------------------------------------------------------
def _overhead_arm(rng: np.random.Generator, side: str, up: bool) -> dict[str, float]:
    """Channels of an arm raised above the head (``up``) or working at shoulder height, elbow
    and wrist random; the clavicle raised with it."""
    sg = _ARM_SIDE[side]
    if up:
        ch = arm(side, rng.uniform(-0.5, 0.5), rng.uniform(-1.38, -0.9), rng.uniform(-0.3, 1.2),
                 rng.uniform(0.0, 1.6))
        ch[f"{side}Shoulder.x"] = sg * rng.uniform(-0.33, -0.1)
    else:
        ch = arm(side, rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.6), rng.uniform(0.2, 1.6), rng.uniform(0.2, 1.8))
        ch[f"{side}Shoulder.x"] = 0.0
    ch[f"{side}Hand.z"] = rng.uniform(-1.0, 1.0)
    ch[f"{side}Hand.y"] = rng.uniform(-0.25, 0.25)
    return ch


def overhead(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
             hold: float = 1.0, blend: float = 0.8, name: str = "overhead") -> Motion:
    """Arm work above the head: keyframes every 0.6–1.4 s with both arms (or one, the other at
    shoulder height or down) raised, elbows and wrists moving, the trunk leaning back or aside a
    little, the head looking up; now and then up on the toes, or a small weight shift."""
    body, sc = _start(skeleton, rng, hold, blend)
    width = float(rng.uniform(1.0, 1.8))
    sc.key(0.6, **_stand(body, width))
    while sc.now < max(seconds - 2.0, hold + blend + 0.4):
        k = dict(_stand(body, width))
        both = rng.random() < 0.6
        for s in SIDES:
            k.update(_overhead_arm(rng, s, both or rng.random() < 0.5))
        k.update(spine(rng.uniform(-0.5, 0.1), rng.uniform(-0.25, 0.25), rng.uniform(-0.3, 0.3)))
        k.update({"Neck.y": rng.uniform(-0.45, 0.1), "Head.y": rng.uniform(-0.35, 0.1),
                  "Neck.z": rng.uniform(-0.3, 0.3)})
        if rng.random() < 0.25:
            toes = float(rng.uniform(0.25, 0.5))
            a = ankle_about_toe(body, np.zeros((1, 2)), np.zeros(1), np.array([toes]))[0]
            k.update({"Lphi": toes, "Rphi": toes, "hz": stand_height(body) + a[2] - body.ankle_h, "hx": a[0]})
        else:
            k["hy"] = float(rng.uniform(-0.5, 0.5) * (width - 0.8) * body.hip_half)
        sc.key(rng.uniform(0.6, 1.4), **clip_channels(k))
    sc.key(0.8, **_stand(body, width))
    return _finish(body, rng, sc, seconds, hold, blend, name, {"generator": "overhead", "stance_width": width})


# ---------------------------------------------------------------------------
# Sitting down on the floor and getting up
# ---------------------------------------------------------------------------
SIT_PITCH = -0.5
"""The sitting pelvis's tilt (rad, backwards): with the thighs up at 0.8–0.86 rad it keeps the
hip's flexion (1.87–1.93 rad) and the ankle's plantarflexion (0.71–0.77 rad) inside their limits
(2.0 and 0.85); the spine bends forward over it."""


def sit_channels(body: Body, thigh_up: float, lean: float) -> dict[str, float]:
    """Sitting on the floor with the knees up: the pelvis's ellipsoid on the floor (the
    humanoid's: semi-axes 0.062 H × torso girth deep, here for a girth 1.2, and 0.05 H high,
    centred half-way to the hip joints) tilted back by :data:`SIT_PITCH`, the thighs rising at ``thigh_up`` rad, the feet flat, the
    trunk bent ``lean`` rad forward, the hands on the knees."""
    ch = standing_channels(body, 1.2)
    H, p = body.height, SIT_PITCH
    sx, sz = 0.062 * H * 1.2, 0.05 * H
    low = np.sqrt((np.sin(p) * sx) ** 2 + (np.cos(p) * sz) ** 2)
    hz = 0.5 * body.hip_drop * np.cos(p) + low
    hip = np.array([-body.hip_drop * np.sin(p), hz - body.hip_drop * np.cos(p)])
    knee = hip + body.thigh * np.array([np.cos(thigh_up), np.sin(thigh_up)])
    feet_x = knee[0] + np.sqrt(max(body.shank ** 2 - (knee[1] - body.ankle_h) ** 2, 0.0))
    ch.update({"hx": 0.0, "hz": float(hz), "pitch": p, "Lx": float(feet_x), "Rx": float(feet_x),
               "Lkt": 0.08, "Rkt": -0.08})
    ch.update(spine(lean))
    for s in SIDES:
        ch.update(arm(s, 0.0, 0.6, 1.2, 0.6))
    return clip_channels(ch)


def hand_height(body: Body, ch: dict[str, float]) -> float:
    """The lowest hand point's height (m: wrists and hand tips) in the pose of the channels ``ch``."""
    sc = Script(**ch)
    sc.hold(0.05)
    root, local = build(body, sc, 0.0, np.zeros(2), 0.0)
    from totalcap.sim.core.skeleton import forward_kinematics

    pos, _ = forward_kinematics(body.skel, root, local)
    return float(min(pos[0, body.skel.index(n), 2] for n in ("LeftHand", "RightHand", "LeftHand_End",
                                                              "RightHand_End")))


def _clear_hands(body: Body, rng: np.random.Generator, ch: dict[str, float], fallback: dict[str, float],
                 clear: float = 0.06) -> dict[str, float]:
    """``ch`` with random arm poses (forward, not far down) whose hands stay ``clear`` m above the
    floor (up to 8 draws; else the arms of ``fallback``)."""
    for _ in range(8):
        g = dict(ch)
        for s in SIDES:
            g.update(arm(s, rng.uniform(-0.3, 0.3), rng.uniform(-0.4, 0.5), rng.uniform(0.7, 1.5),
                         rng.uniform(0.2, 1.4)))
        g = clip_channels(g)
        if hand_height(body, g) > clear:
            return g
    g = dict(ch)
    g.update({k: v for k, v in fallback.items() if "Arm." in k or "ForeArm." in k})
    return g


def floor_sit(skeleton: Skeleton | None = None, rng: np.random.Generator | None = None, seconds: float = 30.0, *,
              hold: float = 1.0, blend: float = 0.8, name: str = "floorsit") -> Motion:
    """Down to the floor and back up: a deep squat on the toes, the Hips going back and down onto
    the floor, sitting with the knees up (3–8 s: the trunk leaning and turning, the arms moving,
    the knees rising and falling), then forward onto the feet, the deep squat and up."""
    body, sc = _start(skeleton, rng, hold, blend, width=1.2)
    while sc.now < max(seconds - 9.0, hold + blend + 0.4):
        squat = crouch_channels(body, 1.0, 0.55, 1.2)
        sc.key(rng.uniform(1.0, 1.4), **squat)
        seat = sit_channels(body, float(rng.uniform(0.8, 0.86)), 0.9)
        # the body moves back from over the feet to behind them: the seat in the squat's frame
        shift = squat["Lx"] - seat["Lx"]
        seat = {k: (v + shift if k in ("hx", "Lx", "Rx") else v) for k, v in seat.items()}
        # on the way down the Hips pass behind the heels, low, the feet flattening
        via = dict(squat, hx=0.5 * (squat["hx"] + seat["hx"]), hz=0.5 * (squat["hz"] + seat["hz"]),
                   Lphi=0.25, Rphi=0.25, pitch=-0.25, Lkt=0.1, Rkt=-0.1)
        sc.key(rng.uniform(0.6, 0.9), **via)
        sc.key(rng.uniform(0.6, 0.9), **seat)
        end = sc.now + rng.uniform(3.0, 8.0)
        while sc.now < end:
            g = sit_channels(body, float(rng.uniform(0.8, 0.86)), float(rng.uniform(0.6, 1.3)))
            g = {k: (v + shift if k in ("hx", "Lx", "Rx") else v) for k, v in g.items()}
            g.update({"Lx": seat["Lx"], "Rx": seat["Rx"]})
            g.update(spine(float(rng.uniform(0.6, 1.0)), rng.uniform(-0.2, 0.2), rng.uniform(-0.5, 0.5)))
            g = _clear_hands(body, rng, clip_channels(g), seat)
            sc.key(rng.uniform(0.8, 1.6), **g)
        sc.key(0.8, **seat)
        sc.key(rng.uniform(0.7, 1.0), **via)
        sc.key(rng.uniform(0.7, 1.0), **squat)
        sc.key(rng.uniform(1.0, 1.4), **_stand(body, 1.2))
        sc.hold(rng.uniform(0.5, 1.5))
    return _finish(body, rng, sc, seconds, hold, blend, name, {"generator": "floor_sit"})


EXTRA_GENERATORS = {"crouch": crouch, "kneel": kneel, "jump": jump, "turn": turn, "overhead": overhead,
                    "floorsit": floor_sit}
"""Sequence kind -> generator of the motions outside the TotalCapture sequence types."""

__all__ = ["EXTRA_GENERATORS", "crouch", "kneel", "jump", "turn", "overhead", "floor_sit", "Script", "build",
           "KNEE_ON_FLOOR"]
