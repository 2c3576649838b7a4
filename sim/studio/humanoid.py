"""The TotalCapture humanoid: body shape -> MuJoCo model (built with ``mujoco.MjSpec``).

Conventions (:mod:`totalcap.sim.core.conventions`): metres, kilograms, radians, Z-up world,
quaternions w x y z. The subject's rest pose is the skeleton's T-pose (facing +X,
left = +Y).

Model layout
------------
* One MuJoCo body per skeleton joint, named after it (``model.body('LeftFoot')``),
  with ``pos`` = the skeleton offset and the identity ``quat``: bone frames are
  world-aligned at rest exactly as in :mod:`totalcap.sim.core.skeleton`, so MuJoCo's ``xpos`` /
  ``xquat`` are the skeleton forward kinematics of the same local rotations.
  The root body (``Hips``) has a free joint named ``'root'``; every other body a
  ball joint named after it, limited to the cone :func:`totalcap.sim.studio.joint_limits.ball_range`.
* End sites of the skeleton (``Head_End``, ``LeftToe_End``, ...) become MuJoCo sites
  (same names) in their parent body; they only size the head, hands and feet.
* Segments: capsules for limbs, clavicles and neck, ellipsoids for pelvis and head,
  tapered elliptic cylinders (convex meshes) for the four trunk segments, a convex
  wedge mesh for each foot (flat sole, instep sloping to thin toes; sole sites
  ``<Side>Foot_heel`` / ``<Side>Foot_toe``), sized to the bones and scaled by :class:`BodyShape`'s
  girths. Segment masses follow de Leva's (1996) adjustment of Zatsiorsky-Seluyanov's
  parameters (male/female tables), the inertias are MuJoCo's from the geoms carrying
  those masses. Body geoms collide with the floor only (no self-collision, so
  neighbouring segments may overlap); the floor is a plane in the world body, not a
  body geom (:attr:`Humanoid.body_geom_ids` lists only the body's geoms).
* IMUs: 13 sites ``imu_<sensor>`` on the bones of :data:`totalcap.sim.core.topology.SENSOR_BONE`, placed on
  the skin where Xsens straps go (:func:`default_imu_mounts`), each with four MuJoCo
  sensors ``<sensor>_acc`` (accelerometer: specific force incl. gravity, site frame,
  m/s²), ``<sensor>_gyro`` (rad/s, site frame), ``<sensor>_quat`` (site -> world,
  w x y z) and ``<sensor>_mag`` (site frame, Tesla). The world's magnetic field is
  :data:`MAGNETIC_FIELD`: magnetic north is world +X.
* Cameras (optional): added by :func:`totalcap.sim.studio.render.add_cameras`; the offscreen buffer is
  made large enough for them.

References:
    de Leva P. (1996) "Adjustments to Zatsiorsky-Seluyanov's segment inertia
    parameters", J. Biomechanics 29(9):1223-1230 (mass fractions, Table 4).
    Winter D.A. (2009) "Biomechanics and Motor Control of Human Movement", 4th ed.,
    ch. 4 (segment lengths as fractions of height, used by :mod:`totalcap.sim.core.topology`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from totalcap import humanoid_models as _humanoid_models
import mujoco
import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.joint_limits import ball_range
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.core.topology import (
    DEFAULT_PROPORTIONS,
    SENSOR_BONE,
    TC_JOINTS,
    TC_PARENTS,
    TC_SENSORS,
    default_skeleton,
)

# ---------------------------------------------------------------------------
# Constants
# ---------------------------------------------------------------------------
_B_TOTAL = 48.9e-6        # Tesla, Guildford (UK) 2025, IGRF-13
_INCLINATION = np.deg2rad(66.3)
MAGNETIC_FIELD = (float(_B_TOTAL * np.cos(_INCLINATION)), 0.0, float(-_B_TOTAL * np.sin(_INCLINATION)))
"""World magnetic field (Tesla, Z-up world): Guildford, UK, |B| ≈ 48.9 µT, inclination
66.3° downwards, declination taken as 0 so that magnetic north is world +X."""

# de Leva (1996), Table 4: segment mass in % of body mass.
# head = head+neck (vertex -> C7), trunk split into upper (C7 -> xiphion), middle
# (xiphion -> omphalion) and lower (omphalion -> hip joint centres) trunk.
MASS_FRACTIONS: dict[str, dict[str, float]] = {
    "male": {"head": 6.94, "upper_trunk": 15.96, "middle_trunk": 16.33, "lower_trunk": 11.17,
             "upper_arm": 2.71, "forearm": 1.62, "hand": 0.61, "thigh": 14.16, "shank": 4.33, "foot": 1.37},
    "female": {"head": 6.68, "upper_trunk": 15.45, "middle_trunk": 14.65, "lower_trunk": 12.47,
               "upper_arm": 2.55, "forearm": 1.38, "hand": 0.56, "thigh": 14.78, "shank": 4.81, "foot": 1.29},
}

# How the de Leva segments are shared among the bodies (fractions of one segment).
_BODY_SEGMENT: dict[str, tuple[str, float]] = {
    "Hips": ("lower_trunk", 1.0), "Spine": ("middle_trunk", 0.5), "Spine1": ("middle_trunk", 0.5),
    "Spine2": ("upper_trunk", 0.42), "Spine3": ("upper_trunk", 0.42),
    "RightShoulder": ("upper_trunk", 0.08), "LeftShoulder": ("upper_trunk", 0.08),  # shoulder girdle
    "Neck": ("head", 0.2), "Head": ("head", 0.8),
}
for _s in ("Right", "Left"):
    _BODY_SEGMENT.update({f"{_s}Arm": ("upper_arm", 1.0), f"{_s}ForeArm": ("forearm", 1.0),
                          f"{_s}Hand": ("hand", 1.0), f"{_s}UpLeg": ("thigh", 1.0),
                          f"{_s}Leg": ("shank", 1.0), f"{_s}Foot": ("foot", 1.0)})

# Segment thickness as a fraction of height at girth 1 (a 1.75 m, 70 kg adult):
# capsule radii, and ellipsoid semi-axes (x = depth, y = half width) of the trunk.
_CAPSULE_RADIUS: dict[str, tuple[str, float]] = {"Neck": ("torso", 0.030)}
for _s in ("Right", "Left"):
    _CAPSULE_RADIUS.update({f"{_s}Shoulder": ("arms", 0.020), f"{_s}Arm": ("arms", 0.025),
                            f"{_s}ForeArm": ("arms", 0.019), f"{_s}Hand": ("arms", 0.014),
                            f"{_s}UpLeg": ("legs", 0.042), f"{_s}Leg": ("legs", 0.029)})
_PELVIS_SEMI = (0.062, 0.095)            # x (depth), y (half width) / height; z = 0.05
_TRUNK_RING = {"Spine": (0.058, 0.088), "Spine1": (0.056, 0.082), "Spine2": (0.060, 0.090),
               "Spine3": (0.064, 0.098), "Neck": (0.045, 0.075)}
"""Trunk cross-section (x = depth, y = half width) / height at each spine joint: each trunk
segment is the convex hull of the elliptic rings at its joint and at the next one."""
_TRUNK_CHILD = {"Spine": "Spine1", "Spine1": "Spine2", "Spine2": "Spine3", "Spine3": "Neck"}
_RING_POINTS = 24
_HEAD_SEMI = (0.056, 0.045, 0.062)      # x, y, z semi-axes / height
_FOOT_HEEL = 0.032                       # heel behind the ankle / height (foot length 0.152 H)
_FOOT_HALF_WIDTH = 0.028                 # / height (foot breadth 0.055 H)
_FOOT_TOP = 0.012                        # instep top above the ankle joint / height

SKIN_RGBA = (0.80, 0.62, 0.50, 1.0)
IMU_RGBA = (1.0, 0.45, 0.0, 1.0)
IMU_SITE_GROUP = 4
"""IMU sites are in site group 4, hidden by MuJoCo's default visualisation."""


# ---------------------------------------------------------------------------
# Body shape
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class BodyShape:
    """A subject's body-shape parameters.

    Attributes:
        name: label.
        height: standing height, metres.
        mass: total body mass, kg (distributed over the segments after de Leva 1996).
        girth_torso, girth_arms, girth_legs: multipliers of the segment thickness
            (capsule radii, trunk depth and width) relative to a 1.75 m, 70 kg adult
            scaled to ``height``; 1 = average, < 1 slim, > 1 heavy.
        sex: 'male' or 'female': which de Leva mass table to use.
        proportions: overrides of :data:`totalcap.sim.core.topology.DEFAULT_PROPORTIONS` (fractions of height).
    """

    name: str = "default"
    height: float = 1.75
    mass: float = 70.0
    girth_torso: float = 1.0
    girth_arms: float = 1.0
    girth_legs: float = 1.0
    sex: str = "male"
    proportions: dict = field(default_factory=dict, hash=False)

    def __post_init__(self):
        if not 0.5 < self.height < 2.6:
            raise ValueError(f"BodyShape {self.name!r}: height {self.height} m is implausible")
        if not 10.0 < self.mass < 300.0:
            raise ValueError(f"BodyShape {self.name!r}: mass {self.mass} kg is implausible")
        for g in ("girth_torso", "girth_arms", "girth_legs"):
            if not 0.4 < getattr(self, g) < 2.5:
                raise ValueError(f"BodyShape {self.name!r}: {g} = {getattr(self, g)} is implausible")
        if self.sex not in MASS_FRACTIONS:
            raise ValueError(f"BodyShape {self.name!r}: sex must be one of {sorted(MASS_FRACTIONS)}")
        unknown = set(self.proportions) - set(DEFAULT_PROPORTIONS)
        if unknown:
            raise ValueError(f"BodyShape {self.name!r}: unknown proportions {sorted(unknown)}")

    def skeleton(self) -> Skeleton:
        """The default 21+5-joint skeleton (:func:`totalcap.sim.core.topology.default_skeleton`) for this shape (metres)."""
        return default_skeleton(self.height, self.proportions or None)

    def girth(self, group: str) -> float:
        return {"torso": self.girth_torso, "arms": self.girth_arms, "legs": self.girth_legs}[group]

    def segment_masses(self) -> dict[str, float]:
        """Mass (kg) of each body (skeleton joint name) of the humanoid; they sum to :attr:`mass`."""
        frac = MASS_FRACTIONS[self.sex]
        total = sum(frac.values()) + sum(frac[k] for k in ("upper_arm", "forearm", "hand", "thigh", "shank", "foot"))
        return {b: self.mass * frac[seg] * share / total for b, (seg, share) in _BODY_SEGMENT.items()}


SUBJECT_SHAPES: dict[str, BodyShape] = {
    s.name: s for s in (
        BodyShape("default", 1.75, 70.0),
        BodyShape("petite_slim", 1.55, 46.0, 0.85, 0.85, 0.88, "female"),
        BodyShape("average_female", 1.65, 60.0, 0.97, 0.95, 1.0, "female"),
        BodyShape("athletic_male", 1.80, 80.0, 1.05, 1.12, 1.08, "male"),
        BodyShape("heavy_male", 1.72, 105.0, 1.35, 1.20, 1.20, "male"),
        BodyShape("tall_slim", 1.95, 78.0, 0.88, 0.88, 0.90, "male", {"thigh": 0.250, "shank": 0.250}),
        BodyShape("heavy_female", 1.60, 85.0, 1.30, 1.18, 1.22, "female"),
    )
}
"""Named subject shapes: heights 1.55-1.95 m, slim to heavy (BMI 19-35)."""


def random_shape(rng: np.random.Generator, name: str = "random") -> BodyShape:
    """A random plausible adult: height U(1.55, 1.95) m, BMI U(18, 33) kg/m², girths from
    the BMI (∝ sqrt(BMI/23), the radius of a cylinder of fixed length) with ±6 % per
    limb group, limb proportions jittered by ±3 %."""
    sex = "female" if rng.random() < 0.5 else "male"
    h = float(rng.uniform(1.55, 1.95))
    bmi = float(rng.uniform(18.0, 33.0))
    g = np.sqrt(bmi / 23.0)
    jit = rng.uniform(-0.06, 0.06, 3)
    prop = {k: float(DEFAULT_PROPORTIONS[k] * (1.0 + rng.uniform(-0.03, 0.03)))
            for k in ("thigh", "shank", "upper_arm", "forearm")}
    return BodyShape(name, h, bmi * h * h, float(g * (1 + jit[0])), float(g * (1 + jit[1])),
                     float(g * (1 + jit[2])), sex, prop)


# ---------------------------------------------------------------------------
# Segment geometry
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Geom:
    type: int                 # mujoco.mjtGeom
    size: tuple               # MuJoCo size (capsule: radius; ellipsoid/box: semi-axes)
    pos: np.ndarray           # centre in the body frame
    quat: np.ndarray          # geom frame in the body frame, w x y z
    fromto: np.ndarray | None = None   # capsule ends (6,) in the body frame
    vert: np.ndarray | None = None     # mesh vertices (N, 3) in the body frame (convex hull)


def _check_topology(skel: Skeleton) -> None:
    missing = [j for j in TC_JOINTS if j not in skel.names]
    if missing:
        raise ValueError(f"the humanoid needs the 21 TotalCapture joints; missing {missing}")
    for j in TC_JOINTS[1:]:
        if skel.names[skel.parents[skel.index(j)]] != TC_PARENTS[j]:
            raise ValueError(f"joint {j!r} must have parent {TC_PARENTS[j]!r}")


def _offset(skel: Skeleton, name: str, fallback) -> np.ndarray:
    return skel.offsets[skel.index(name)].copy() if name in skel.names else np.asarray(fallback, float)


def _ring(center: np.ndarray, sx: float, sy: float) -> np.ndarray:
    a = np.arange(_RING_POINTS) * (2 * np.pi / _RING_POINTS)
    return center + np.stack([sx * np.cos(a), sy * np.sin(a), np.zeros_like(a)], 1)


def _segment_geoms(shape: BodyShape, skel: Skeleton) -> dict[str, _Geom]:
    """One geom per body (skeleton joint), in that body's frame."""
    H = shape.height
    _check_topology(skel)
    off = {n: skel.offsets[i] for i, n in enumerate(skel.names)}
    out: dict[str, _Geom] = {}
    gt = shape.girth_torso
    # pelvis: centred between the Hips joint and the hip joints
    hipc = 0.5 * (off["RightUpLeg"] + off["LeftUpLeg"])
    half_w = max(_PELVIS_SEMI[1] * H * gt, 0.5 * np.linalg.norm(off["RightUpLeg"] - off["LeftUpLeg"]) + 0.03 * H)
    out["Hips"] = _Geom(mujoco.mjtGeom.mjGEOM_ELLIPSOID, (_PELVIS_SEMI[0] * H * gt, half_w, 0.05 * H),
                        0.5 * hipc, np.array([1.0, 0, 0, 0]))
    for j, c in _TRUNK_CHILD.items():
        (ax, ay), (bx, by) = _TRUNK_RING[j], _TRUNK_RING[c]
        v = np.vstack([_ring(np.zeros(3), ax * H * gt, ay * H * gt), _ring(off[c], bx * H * gt, by * H * gt)])
        out[j] = _Geom(mujoco.mjtGeom.mjGEOM_MESH, (), 0.5 * off[c], np.array([1.0, 0, 0, 0]), vert=v)
    # head: the top of the ellipsoid at Head_End, a little forward of the neck axis
    top = _offset(skel, "Head_End", (0.0, 0.0, DEFAULT_PROPORTIONS["head_top"] * H))
    hx, hy, hz = (s * H for s in _HEAD_SEMI)
    u = top / np.linalg.norm(top)
    out["Head"] = _Geom(mujoco.mjtGeom.mjGEOM_ELLIPSOID, (hx, hy, hz),
                        top - hz * u + np.array([0.012 * H, 0, 0]), cv.rotation_between(np.array([0.0, 0, 1]), top))
    ends = {"Neck": "Head"}
    for s in ("Right", "Left"):
        ends.update({f"{s}Shoulder": f"{s}Arm", f"{s}Arm": f"{s}ForeArm", f"{s}ForeArm": f"{s}Hand",
                     f"{s}UpLeg": f"{s}Leg", f"{s}Leg": f"{s}Foot"})
    for j, c in ends.items():
        grp, rf = _CAPSULE_RADIUS[j]
        r = rf * H * shape.girth(grp)
        b = off[c]
        u = b / np.linalg.norm(b)
        a0, b0 = 0.5 * r * u, b - 0.5 * r * u
        out[j] = _Geom(mujoco.mjtGeom.mjGEOM_CAPSULE, (r,), 0.5 * (a0 + b0),
                       cv.rotation_between(np.array([0, 0, 1.0]), b), np.concatenate([a0, b0]))
    for s, sgn in (("Right", -1.0), ("Left", 1.0)):
        # hand: capsule whose tip is the hand end site
        grp, rf = _CAPSULE_RADIUS[f"{s}Hand"]
        r = rf * H * shape.girth(grp)
        tip = _offset(skel, f"{s}Hand_End", (0.0, sgn * DEFAULT_PROPORTIONS["hand"] * H, 0.0))
        u = tip / np.linalg.norm(tip)
        a0, b0 = 0.5 * r * u, tip - r * u
        out[f"{s}Hand"] = _Geom(mujoco.mjtGeom.mjGEOM_CAPSULE, (r,), 0.5 * (a0 + b0),
                                cv.rotation_between(np.array([0, 0, 1.0]), tip), np.concatenate([a0, b0]))
        # foot: a convex wedge from the heel to the toe tip, its sole at the toe end site's height
        out[f"{s}Foot"] = _foot_geom(_toe_offset(skel, s, H), H)
    return out


def _foot_profile(toe: np.ndarray, H: float) -> dict[str, np.ndarray]:
    """Key points of the foot wedge in the foot frame (ankle at the origin), metres.

    Heel ``_FOOT_HEEL`` H behind the ankle, sole at the toe end site's height, the
    ball of the foot at 70 % of the ankle-to-toe distance; the instep slopes from
    above the ankle down to the ball (2.6 % H thick), the toes are 0.9 % H thick at the tip.
    Breadths after Winter (2009): foot breadth 0.055 H at the ball.
    """
    z0, xt, yc = toe[2], toe[0], toe[1]
    xh = -_FOOT_HEEL * H
    xb = 0.7 * xt
    return {"sole": z0, "heel_x": xh, "toe_x": xt, "ball_x": xb, "y": yc,
            "instep": np.array([0.01 * H, _FOOT_TOP * H]), "ball_top": np.array([xb, z0 + 0.026 * H])}


def _foot_geom(toe: np.ndarray, H: float) -> _Geom:
    f = _foot_profile(toe, H)
    z0, xh, xt, xb, yc = f["sole"], f["heel_x"], f["toe_x"], f["ball_x"], f["y"]
    w = _FOOT_HALF_WIDTH * H
    ztop = _FOOT_TOP * H
    pts = []
    for sy in (-1.0, 1.0):
        pts += [(xh, 0.45 * w * sy, z0), (xh + 0.015 * H, 0.75 * w * sy, z0), (xb, w * sy, z0), (xt, 0.6 * w * sy, z0),
                (xh, 0.55 * w * sy, 0.0), (f["instep"][0], 0.8 * w * sy, ztop), (xb, 0.95 * w * sy, f["ball_top"][1]),
                (xt, 0.5 * w * sy, z0 + 0.009 * H)]
    v = np.array(pts) + np.array([0.0, yc, 0.0])
    return _Geom(mujoco.mjtGeom.mjGEOM_MESH, (), v.mean(0), np.array([1.0, 0, 0, 0]), vert=v)


def _toe_offset(skel: Skeleton, side: str, H: float) -> np.ndarray:
    """The toe tip in the foot frame: the ``<side>Toe_End`` offset, or the default proportions."""
    return _offset(skel, f"{side}Toe_End", (DEFAULT_PROPORTIONS["foot_forward"] * H, 0.0,
                                            -DEFAULT_PROPORTIONS["ankle_height"] * H))


def _foot_sole_points(skel: Skeleton, side: str, H: float) -> dict[str, np.ndarray]:
    f = _foot_profile(_toe_offset(skel, side, H), H)
    return {"heel": np.array([f["heel_x"], f["y"], f["sole"]]), "toe": np.array([f["toe_x"], f["y"], f["sole"]])}


# ---------------------------------------------------------------------------
# IMU mounts
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ImuMount:
    """Where a sensor sits on its bone.

    Attributes:
        pos: ``(3,)`` site position in the bone (body) frame, metres.
        quat: ``(4,)`` w x y z, the site frame in the bone frame (``R_bone_site``:
            site axes expressed in bone coordinates, column vectors).
    """

    pos: np.ndarray
    quat: np.ndarray

    def __post_init__(self):
        p = np.asarray(self.pos, float).reshape(3)
        q = cv.quat_normalize(np.asarray(self.quat, float).reshape(4))
        object.__setattr__(self, "pos", p)
        object.__setattr__(self, "quat", q)


def _frame(normal, along) -> np.ndarray:
    """Quaternion of a sensor frame with z = ``normal`` (out of the skin) and x along ``along``."""
    z = np.asarray(normal, float) / np.linalg.norm(normal)
    x = np.asarray(along, float)
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    return cv.mat_to_quat(np.stack([x, np.cross(z, x), z], axis=1))


def _on_ellipsoid(g: _Geom, direction) -> tuple[np.ndarray, np.ndarray]:
    """Surface point and outward normal of ellipsoid ``g`` in the direction ``direction`` (body frame)."""
    R = cv.quat_to_mat(g.quat)
    s = np.asarray(g.size, float)
    u = R.T @ (np.asarray(direction, float) / np.linalg.norm(direction))
    p = u / np.sqrt(np.sum((u / s) ** 2))
    n = p / s**2
    return g.pos + R @ p, R @ (n / np.linalg.norm(n))


def default_imu_mounts(shape: BodyShape | None = None, skeleton: Skeleton | None = None) -> dict[str, ImuMount]:
    """Default sensor placements on the skin, where Xsens MTw straps go (bone frames, metres).

    Each site's z axis is the skin's outward normal and its x axis lies along the
    segment (proximal -> distal on limbs, up on the trunk, forward on head and
    feet), so no site frame equals its bone frame:

    * Pelvis: on the sacrum (back of the pelvis), x up. Sternum: front of the chest, x up.
    * Head: left side / top of the head (headband), x forward.
    * UpLeg: front of the thigh, half way down. LowLeg: lateral shank, 35 % below the knee.
    * Foot: top of the foot over the instep, x forward tilted nose-down with the instep
      (about 19° for the default proportions).
    * UpArm: lateral upper arm (up in the T-pose, palms down), half way.
      LowArm: dorsal/lateral forearm near the wrist (70 %).
    """
    shape = shape or BodyShape()
    skel = skeleton or shape.skeleton()
    g = _segment_geoms(shape, skel)
    out = {}
    for sensor in TC_SENSORS:
        bone = SENSOR_BONE[sensor]
        geom = g[bone]
        sgn = -1.0 if bone.startswith("Right") else 1.0
        if sensor == "Pelvis":
            p, n = _on_ellipsoid(geom, (-1.0, 0.0, 0.25))
            out[sensor] = ImuMount(p, _frame(n, (0, 0, 1)))
        elif sensor == "Sternum":
            # front of the chest half way up the Spine3 segment, normal to its taper
            a, b = geom.vert[0], geom.vert[_RING_POINTS]      # the front (+x) points of the two rings
            t = b - a
            out[sensor] = ImuMount(0.5 * (a + b), _frame((t[2], 0.0, -t[0]), t))
        elif sensor == "Head":
            p, n = _on_ellipsoid(geom, (0.0, 0.55, 0.85))
            out[sensor] = ImuMount(p, _frame(n, (1, 0, 0)))
        elif sensor.endswith("_Foot"):
            # on the instep, 40 % of the way from above the ankle to the ball, normal to its slope
            f = _foot_profile(_toe_offset(skel, bone[:-4], shape.height), shape.height)
            a, b = f["instep"], f["ball_top"]
            x, z = a + 0.4 * (b - a)
            t = np.array([b[0] - a[0], 0.0, b[1] - a[1]])
            n = np.array([-t[2], 0.0, t[0]])
            out[sensor] = ImuMount(np.array([x, f["y"], z]), _frame(n, t))
        else:
            a, b = geom.fromto[:3], geom.fromto[3:]
            r = geom.size[0]
            u = (b - a) / np.linalg.norm(b - a)
            frac, normal = {"UpLeg": (0.5, (1.0, 0, 0)), "LowLeg": (0.35, (0, sgn, 0)),
                            "UpArm": (0.5, (0, 0, 1.0)), "LowArm": (0.7, (0.5, 0, 0.87))}[sensor[2:]]
            n = np.asarray(normal, float)
            n = n - u * (n @ u)
            n /= np.linalg.norm(n)
            out[sensor] = ImuMount(a + frac * (b - a) + r * n, _frame(n, u))
    return out


# ---------------------------------------------------------------------------
# Building
# ---------------------------------------------------------------------------
def build_humanoid(shape: BodyShape | None = None, cameras: list | None = None, imu_mounts: dict | None = None,
                   floor: bool = True, *, skeleton: Skeleton | None = None,
                   inertials: dict | None = None) -> mujoco.MjSpec:
    """Build the humanoid ``MjSpec`` (see the module docstring for the layout).

    Args:
        shape: body shape (default :class:`BodyShape()`, 1.75 m, 70 kg).
        cameras: optional list of :class:`totalcap.sim.core.camera.Camera` (Z-up world) added with
            :func:`totalcap.sim.studio.render.add_cameras`.
        imu_mounts: ``{sensor: ImuMount}`` overriding :func:`default_imu_mounts` per sensor.
        floor: add the floor plane z = 0 (and a light).
        skeleton: the joint tree to build on (default ``shape.skeleton()``); it must
            have the 21 TotalCapture joints with their parents; end sites optional.
        inertials: ``{joint: (mass kg, com (3,), fullinertia (6,) Ixx Iyy Izz Ixy Ixz Iyz about the
            com)}`` in the body frames for all 21 bodies (e.g.
            :func:`totalcap.sim.studio.body_physics.segment_inertials`): explicit body inertials
            replace the geoms' (the geoms stay for contact, their masses no longer count).
            Default: the de Leva masses on the geoms.
    """
    shape = shape or BodyShape()
    skel = skeleton or shape.skeleton()
    _check_inertials(inertials, skel)
    geoms = _segment_geoms(shape, skel)
    masses = shape.segment_masses()
    mounts = _mounts(shape, skel, imu_mounts)
    spec = _new_spec(shape.name)
    if floor:
        _add_floor(spec)
    bodies = {}
    sensor_of_bone = {}
    for s in TC_SENSORS:
        sensor_of_bone.setdefault(SENSOR_BONE[s], []).append(s)
    for j, name in enumerate(skel.names):
        par = skel.parents[j]
        if name in skel.end_sites or name not in _BODY_SEGMENT:
            if name not in skel.end_sites:
                raise ValueError(f"joint {name!r} is neither a TotalCapture joint nor an end site")
            bodies[skel.names[par]].add_site(name=name, pos=skel.offsets[j], size=[0.005, 0.005, 0.005],
                                             group=IMU_SITE_GROUP + 1)
            continue
        parent_body = spec.worldbody if par < 0 else bodies[skel.names[par]]
        bodies[name] = b = _add_segment(spec, parent_body, skel, j, geoms[name], masses[name], shape.height)
        if inertials:
            mass, com, full = inertials[name]
            b.explicitinertial, b.mass, b.ipos, b.fullinertia = True, float(mass), list(com), list(full)
        for sensor in sensor_of_bone.get(name, ()):
            m = mounts[sensor]
            b.add_site(name=f"imu_{sensor}", pos=list(m.pos), quat=list(m.quat), type=mujoco.mjtGeom.mjGEOM_BOX,
                       size=[0.024, 0.019, 0.006], rgba=list(IMU_RGBA), group=IMU_SITE_GROUP)
    _add_imu_sensors(spec)
    if cameras:
        from totalcap.sim.studio.render import add_cameras  # the camera engineer's module

        add_cameras(spec, list(cameras))
        spec.visual.global_.offwidth = max(640, max(int(c.width) for c in cameras))
        spec.visual.global_.offheight = max(480, max(int(c.height) for c in cameras))
    return spec


def _mounts(shape: BodyShape, skel: Skeleton, imu_mounts: dict | None) -> dict:
    """:func:`default_imu_mounts` with ``imu_mounts`` replacing the sensors it names (ValueError
    for a name that is not a TotalCapture sensor)."""
    mounts = default_imu_mounts(shape, skel)
    if imu_mounts:
        unknown = set(imu_mounts) - set(TC_SENSORS)
        if unknown:
            raise ValueError(f"unknown IMU sensors {sorted(unknown)}; expected names from {TC_SENSORS}")
        mounts.update(imu_mounts)
    return mounts


def _add_imu_sensors(spec: mujoco.MjSpec) -> None:
    """The accelerometer, gyroscope, orientation and magnetometer of every ``imu_<sensor>`` site."""
    for sensor in TC_SENSORS:
        site = f"imu_{sensor}"
        for suffix, st in (("acc", mujoco.mjtSensor.mjSENS_ACCELEROMETER), ("gyro", mujoco.mjtSensor.mjSENS_GYRO),
                           ("quat", mujoco.mjtSensor.mjSENS_FRAMEQUAT), ("mag", mujoco.mjtSensor.mjSENS_MAGNETOMETER)):
            spec.add_sensor(name=f"{sensor}_{suffix}", type=st, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)


def _check_inertials(inertials: dict | None, skel: Skeleton) -> None:
    if not inertials:
        return
    want = {n for n in skel.names if n not in skel.end_sites}
    if set(inertials) != want:
        raise ValueError(f"inertials must cover exactly the bodies {sorted(want)}; "
                         f"missing {sorted(want - set(inertials))}, unknown {sorted(set(inertials) - want)}")
    for n, (mass, com, full) in inertials.items():
        if not (mass > 0 and np.shape(com) == (3,) and np.shape(full) == (6,)):
            raise ValueError(f"inertials[{n!r}]: expected (mass > 0, com (3,), fullinertia (6,))")


def _new_spec(name: str) -> mujoco.MjSpec:
    """An empty ``MjSpec`` named ``totalcap_<name>``: radians, 240 Hz, gravity and the magnetic
    field of :data:`MAGNETIC_FIELD`, a 640x480 offscreen buffer."""
    spec = mujoco.MjSpec()
    spec.modelname = f"totalcap_{name}"
    spec.option.timestep = 1.0 / 240.0
    spec.option.magnetic = np.array(MAGNETIC_FIELD)
    spec.option.gravity = np.array([0.0, 0.0, -cv.GRAVITY])
    spec.compiler.degree = False
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    return spec


def _add_floor(spec: mujoco.MjSpec) -> None:
    """The floor plane z = 0 (checkered, colliding with the body geoms), a sky box and a light."""
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=256, height=256, rgb1=[0.55, 0.62, 0.70], rgb2=[0.10, 0.12, 0.15])
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=512, height=512,
                           rgb1=[0.35, 0.37, 0.40], rgb2=[0.28, 0.30, 0.33])
    mat = spec.add_material(name="floor", texrepeat=[8, 8], reflectance=0.05)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20.0, 20.0, 0.1],
                            material="floor", contype=0, conaffinity=1, condim=3)
    spec.worldbody.add_light(name="sun", pos=[0.0, 0.0, 6.0], dir=[0.0, 0.0, -1.0], diffuse=[0.8, 0.8, 0.8],
                             castshadow=False)


def _add_segment(spec: mujoco.MjSpec, parent_body, skel: Skeleton, j: int, g: "_Geom", mass: float,
                 height: float):
    """The body of joint ``j`` under ``parent_body``: its joint (the free root or a limited ball),
    its geom ``g`` of ``mass`` kg (a mesh added to ``spec``), and a foot's sole sites; returns it."""
    name, par = skel.names[j], skel.parents[j]
    b = parent_body.add_body(name=name, pos=skel.offsets[j], quat=[1.0, 0.0, 0.0, 0.0])
    if par < 0:
        b.add_freejoint(name="root")
    else:
        b.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_BALL, range=[0.0, ball_range(name)],
                    limited=mujoco.mjtLimited.mjLIMITED_TRUE)
    kw = dict(name=name, type=g.type, mass=mass, contype=1, conaffinity=0, condim=3,
              rgba=list(SKIN_RGBA), group=1)
    if g.fromto is not None:
        kw.update(size=[g.size[0], 0.0, 0.0], fromto=list(g.fromto))
    elif g.vert is not None:
        spec.add_mesh(name=f"{name}_mesh", uservert=g.vert.ravel().tolist())
        kw.update(meshname=f"{name}_mesh")
    else:
        kw.update(size=list(g.size), pos=list(g.pos), quat=list(g.quat))
    b.add_geom(**kw)
    if name.endswith("Foot"):
        for k, p in _foot_sole_points(skel, name[:-4], height).items():
            b.add_site(name=f"{name}_{k}", pos=list(p), size=[0.005, 0.005, 0.005], group=IMU_SITE_GROUP + 1)
    return b


@dataclass(frozen=True, eq=False)
class Humanoid:
    """A compiled humanoid: the static model and its name maps (no per-frame state).

    Attributes:
        model: the ``mujoco.MjModel``.
        shape: the :class:`BodyShape` it was built from.
        skeleton: its joint tree (bodies = the non-end-site joints), metres.
        imu_mounts: ``{sensor: ImuMount}`` actually used.
        body_ids: ``{joint: MuJoCo body id}``.
        site_ids: ``{sensor: MuJoCo site id}`` of the IMU sites.
        sensor_adr: ``{(sensor, 'acc'|'gyro'|'quat'|'mag'): slice into data.sensordata}``.
        body_geom_ids: ids of the body's geoms (not the floor), for segmentation.
        camera_names: MuJoCo camera names, in the order the cameras were given.
    """

    model: mujoco.MjModel
    shape: BodyShape
    skeleton: Skeleton
    imu_mounts: dict
    body_ids: dict
    site_ids: dict
    sensor_adr: dict
    body_geom_ids: tuple
    camera_names: tuple

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Skeleton joints that are MuJoCo bodies (end sites excluded), in skeleton order."""
        return tuple(n for n in self.skeleton.names if n in self.body_ids)

    def sensor(self, data: mujoco.MjData, sensor: str, kind: str) -> np.ndarray:
        """The reading of ``<sensor>_<kind>`` from ``data.sensordata`` (a copy)."""
        return np.array(data.sensordata[self.sensor_adr[(sensor, kind)]])


def compile_humanoid(shape: BodyShape | None = None, cameras: list | None = None, imu_mounts: dict | None = None,
                     floor: bool = True, *, skeleton: Skeleton | None = None,
                     inertials: dict | None = None) -> Humanoid:
    """Build (:func:`build_humanoid`) and compile the humanoid; see :class:`Humanoid`."""
    shape = shape or BodyShape()
    skel = skeleton or shape.skeleton()
    spec = build_humanoid(shape, cameras, imu_mounts, floor, skeleton=skel, inertials=inertials)
    model = spec.compile()
    return _wrap(model, shape, skel, imu_mounts)


def _wrap(model: mujoco.MjModel, shape: BodyShape, skel: Skeleton, imu_mounts: dict | None) -> Humanoid:
    mounts = default_imu_mounts(shape, skel)
    mounts.update(imu_mounts or {})
    body_ids = {n: model.body(n).id for n in skel.names if n not in skel.end_sites}
    site_ids = {s: model.site(f"imu_{s}").id for s in TC_SENSORS}
    sensor_adr = {}
    for s in TC_SENSORS:
        for k in ("acc", "gyro", "quat", "mag"):
            sen = model.sensor(f"{s}_{k}")
            a = int(sen.adr[0])
            sensor_adr[(s, k)] = slice(a, a + int(sen.dim[0]))
    bid = set(body_ids.values())
    geom_ids = tuple(int(g) for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bid)
    cams = tuple(model.camera(i).name for i in range(model.ncam))
    return Humanoid(model, shape, skel, mounts, body_ids, site_ids, sensor_adr, geom_ids, cams)


# ---------------------------------------------------------------------------
# The default model shipped in humanoid_models/
# ---------------------------------------------------------------------------
DEFAULT_MODEL_PATH = Path(_humanoid_models.DIR) / "totalcap_humanoid.xml"


def default_cameras() -> list | None:
    """The 8-camera default rig (:func:`totalcap.sim.studio.rig.default_rig`) if that module exists, else None."""
    try:
        from totalcap.sim.studio.rig import default_rig
    except ImportError:
        return None
    return default_rig()


def default_model_xml() -> str:
    """MJCF of the default humanoid (default shape, 13 IMUs, the default rig if available)."""
    return build_humanoid(BodyShape(), default_cameras()).to_xml()


def load_default_model() -> mujoco.MjModel:
    """The shipped default model ``humanoid_models/totalcap_humanoid.xml``."""
    return mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL_PATH))


def default_humanoid() -> Humanoid:
    """The shipped default model wrapped as a :class:`Humanoid` (default :class:`BodyShape`)."""
    shape = BodyShape()
    return _wrap(load_default_model(), shape, shape.skeleton(), None)
