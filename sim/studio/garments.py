"""Clothes and hair over the skinned body mesh: closed surfaces per frame for the silhouettes.

A :class:`GarmentSpec` names what a subject wears (a top, a bottom, shoes, a hair style) with
its sizes; :func:`sample_garment` draws one over realistic ranges from a seeded generator.
A :class:`GarmentLayer` turns a spec and a :class:`~totalcap.sim.studio.body_mesh.BodyMesh`
into closed triangle meshes frame by frame::

    spec = sample_garment(rng, "female")
    layer = GarmentLayer(body, spec, fps=60.0)
    for t in range(T):                       # call order = frame order; layer.reset() between sequences
        surfaces = layer.step(global_quat[t], root_pos[t], body_vertices[t])
        # [(vertices (N, 3), faces (F, 3), two_sided)]: rasterize them instead of the body

The surfaces (metres, world frame, outward normals, every one closed, so ``two_sided`` is
``False`` and back faces may be culled), merged into one by default (``merge=False`` keeps
them apart, in this order):

* **the clothed body**: the body's own mesh with each vertex pushed out along its
  skinned rest normal by the cloth thickness over it (0 on bare skin, ramping over
  :data:`HEM_BLEND` at the hems; the sleeves, shirt hem, waistband, trouser legs, shoes and
  the hair on the scalp are regions of that one thickness field). It has the body's faces, so
  it stays closed and, the offset being ≥ 0, contains the naked body.
* **a skirt**: a tube of :data:`SKIRT_RINGS` horizontal rings from the hips down to its hem,
  capped at both ends. Each ring is the hull of the body's vertices at that level (both thighs,
  so the ring hangs between them), widened by the thickness and an A-line flare.
* **hair volumes** on the head: long hair (an ellipsoid behind the head and down the back), a
  bun (a sphere at the back of the crown) or a ponytail (a gather and a hanging tail).

Looseness follows the motion through damped springs (:data:`SPRING_HZ`, :data:`SPRING_DAMPING`)
driven by the world accelerations of the joints: each joint's cloth lags its segment and the
lag, skinned onto the vertices, bulges loose cloth outward on the trailing side and widens it a
little (never inward: the cloth does not enter the body); the skirt's hem and the hanging hair
swing the same way. The layer is deterministic: the same frames give the same surfaces.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import TC_JOINTS
from totalcap.sim.studio.body_mesh import BodyMesh

TOPS = ("shirt", "tshirt", "tank", "none")
"""Tops: a long-sleeved shirt, a T-shirt, a sleeveless tank top, none (bare torso)."""
BOTTOMS = ("trousers", "shorts", "skirt")
HAIRS = ("none", "short", "long", "bun", "ponytail")

HEM_BLEND = 0.03
"""Length (m) over which a garment's thickness ramps from 0 to its value at a hem."""
SKIRT_RINGS, RING_POINTS = 9, 28
SPRING_HZ = {"cloth": 2.5, "skirt": 1.4, "hair": 1.2}
"""Natural frequencies (Hz) of the damped springs that make cloth, skirt hem and hair lag."""
SPRING_DAMPING = {"cloth": 0.5, "skirt": 0.3, "hair": 0.25}
"""Damping ratios of those springs (below 1: one overshoot, then settled)."""
MAX_LAG = 0.12
"""Largest lag (m) a spring reaches; a jump in the motion (a new sequence, a cut) saturates here."""
MAX_ACCEL = 60.0
"""Accelerations (m/s²) above this are clipped before they drive the springs."""
LOOSE_GAIN = 0.5
"""Outward bulge (m) per metre of lag for looseness 1."""
LOOSE_MAX = 0.03
"""Largest bulge (m) motion adds to loose cloth (looseness 1)."""

# Realistic ranges sample_garment draws from (metres; looseness in [0, 1]).
RANGES = {
    "top_thickness": {"shirt": (0.012, 0.035), "tshirt": (0.006, 0.022), "tank": (0.004, 0.012), "none": (0.0, 0.0)},
    "sleeve_length": {"shirt": (0.88, 1.0), "tshirt": (0.15, 0.45), "tank": (0.0, 0.0), "none": (0.0, 0.0)},
    "bottom_thickness": {"trousers": (0.006, 0.03), "shorts": (0.006, 0.025), "skirt": (0.005, 0.02)},
    "bottom_length": {"trousers": (0.9, 0.98), "shorts": (0.2, 0.45), "skirt": (0.3, 0.8)},
    "shoe_thickness": (0.005, 0.02),
    "looseness": (0.0, 1.0),
    "hair_size": {"none": (0.0, 0.0), "short": (0.008, 0.03), "long": (0.18, 0.42), "bun": (0.035, 0.06),
                  "ponytail": (0.14, 0.32)},
}
_HAIR_ODDS = {"male": (0.12, 0.68, 0.08, 0.04, 0.08), "female": (0.03, 0.22, 0.40, 0.13, 0.22)}
_TOP_ODDS = {"male": (0.30, 0.50, 0.14, 0.06), "female": (0.33, 0.45, 0.20, 0.02)}
_BOTTOM_ODDS = {"male": (0.72, 0.25, 0.03), "female": (0.55, 0.20, 0.25)}


@dataclass(frozen=True)
class GarmentSpec:
    """What one subject wears, in metres (looseness in [0, 1]).

    Attributes:
        top: one of :data:`TOPS`; bottom: one of :data:`BOTTOMS`; hair: one of :data:`HAIRS`.
        top_thickness, bottom_thickness, shoe_thickness: the cloth's distance from the skin
            (fabric and the air under it) over the torso and sleeves, the hips and legs (the
            waistband only for a skirt; the skirt adds it to its rings), the feet.
        sleeve_length: sleeve hem as a fraction of shoulder → wrist (0 none, ~0.55 the elbow).
        bottom_length: trouser, shorts or skirt hem as a fraction of hip → ankle (~0.5 the knee).
        top_looseness, bottom_looseness: how much the cloth bulges and swings with the motion
            (0 tight, 1 baggy); for a skirt also its A-line flare.
        hair_size: short hair's thickness on the scalp; long hair's and a ponytail's length
            below the crown; a bun's radius.
    """

    top: str = "tshirt"
    bottom: str = "trousers"
    hair: str = "short"
    top_thickness: float = 0.012
    bottom_thickness: float = 0.012
    shoe_thickness: float = 0.01
    sleeve_length: float = 0.3
    bottom_length: float = 0.95
    top_looseness: float = 0.3
    bottom_looseness: float = 0.3
    hair_size: float = 0.015

    def __post_init__(self):
        for name, allowed in (("top", TOPS), ("bottom", BOTTOMS), ("hair", HAIRS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"GarmentSpec.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for f in fields(self):
            if f.type == "float" and not 0.0 <= getattr(self, f.name) <= (1.0 if "looseness" in f.name or
                                                                          "length" in f.name else 0.5):
                raise ValueError(f"GarmentSpec.{f.name} = {getattr(self, f.name)!r} is out of range")

    def to_json(self) -> dict:
        """The spec as a JSON-ready dict (``from_json`` reads it back)."""
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict | str) -> "GarmentSpec":
        """A spec from :meth:`to_json`'s dict (or its JSON text); unknown keys are an error."""
        d = json.loads(d) if isinstance(d, str) else dict(d)
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"GarmentSpec: unknown fields {sorted(unknown)}")
        return cls(**{k: (float(v) if isinstance(v, (int, float)) else v) for k, v in d.items()})


def sample_garment(rng: np.random.Generator, sex: str | None = None) -> GarmentSpec:
    """A garment drawn from ``rng`` over :data:`RANGES`. ``sex`` ('male', 'female' or None for
    the average) shifts the odds of the hair styles, tops and skirts; every combination keeps a
    non-zero chance. Deterministic for a seeded ``rng``."""
    if sex not in (None, "male", "female"):
        raise ValueError(f"sex must be 'male', 'female' or None, got {sex!r}")

    def odds(table):
        p = np.mean([table["male"], table["female"]], axis=0) if sex is None else np.asarray(table[sex])
        return p / p.sum()

    top = TOPS[rng.choice(len(TOPS), p=odds(_TOP_ODDS))]
    bottom = BOTTOMS[rng.choice(len(BOTTOMS), p=odds(_BOTTOM_ODDS))]
    hair = HAIRS[rng.choice(len(HAIRS), p=odds(_HAIR_ODDS))]

    def u(lo_hi):
        return float(np.round(rng.uniform(*lo_hi), 4))

    return GarmentSpec(
        top=top, bottom=bottom, hair=hair,
        top_thickness=u(RANGES["top_thickness"][top]), bottom_thickness=u(RANGES["bottom_thickness"][bottom]),
        shoe_thickness=u(RANGES["shoe_thickness"]), sleeve_length=u(RANGES["sleeve_length"][top]),
        bottom_length=u(RANGES["bottom_length"][bottom]), top_looseness=u(RANGES["looseness"]),
        bottom_looseness=u(RANGES["looseness"]), hair_size=u(RANGES["hair_size"][hair]))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _below(x: np.ndarray, edge: float, blend: float) -> np.ndarray:
    """1 well below ``edge``, 0 above it, a smooth ramp over ``blend`` ending at the edge."""
    return _smoothstep((edge - x) / blend)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(V, 3)`` unit area-weighted vertex normals of a mesh (outward for outward faces)."""
    v = np.asarray(vertices, float)
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        for c in range(3):
            n[:, c] += np.bincount(faces[:, k], fn[:, c], minlength=len(v))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


class _Spring:
    """Damped springs ``x'' = -ω² x - 2ζω x' - a`` (one per row of ``x``), the lag of something
    attached to a point accelerating at ``a``; integrated semi-implicitly in sub-steps."""

    def __init__(self, n: int, hz: float, damping: float, dt: float):
        self.w, self.z, self.dt = 2.0 * np.pi * hz, damping, dt
        self.sub = max(1, int(np.ceil(self.w * dt / 0.2)))
        self.x, self.v = np.zeros((n, 3)), np.zeros((n, 3))

    def reset(self) -> None:
        self.x[:], self.v[:] = 0.0, 0.0

    def step(self, accel: np.ndarray) -> np.ndarray:
        h = self.dt / self.sub
        for _ in range(self.sub):
            self.v += h * (-self.w ** 2 * self.x - 2.0 * self.z * self.w * self.v - accel)
            self.x += h * self.v
        norm = np.linalg.norm(self.x, axis=1, keepdims=True)
        over = norm[:, 0] > MAX_LAG
        if np.any(over):
            self.x[over] *= MAX_LAG / norm[over]
            self.v[over] = 0.0
        return self.x


class _Accel:
    """World accelerations of a set of points from their positions frame by frame (zero until
    three frames are known), clipped to :data:`MAX_ACCEL`."""

    def __init__(self, dt: float):
        self.dt, self.hist = dt, []

    def reset(self) -> None:
        self.hist = []

    def __call__(self, p: np.ndarray) -> np.ndarray:
        self.hist = (self.hist + [np.array(p, float)])[-3:]
        if len(self.hist) < 3:
            return np.zeros_like(self.hist[-1])
        a = (self.hist[2] - 2.0 * self.hist[1] + self.hist[0]) / self.dt ** 2
        n = np.linalg.norm(a, axis=-1, keepdims=True)
        return a * np.minimum(1.0, MAX_ACCEL / np.maximum(n, 1e-12))


def _icosphere(level: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A unit sphere: ``(V, 3)`` vertices, ``(F, 3)`` outward triangles (an icosahedron
    subdivided ``level`` times; level 2 has 162 vertices, 320 triangles)."""
    t = (1.0 + 5 ** 0.5) / 2.0
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
         (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(level):
        mid: dict[tuple[int, int], int] = {}

        def m(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = verts[a] + verts[b]
                verts.append(p / np.linalg.norm(p))
                mid[key] = len(verts) - 1
            return mid[key]

        f = [g for a, b, c in f for g in ((a, m(a, b), m(c, a)), (b, m(b, c), m(a, b)),
                                          (c, m(c, a), m(b, c)), (m(a, b), m(b, c), m(c, a)))]
    return np.array(verts), np.array(f, dtype=np.int64)


def _ring_faces(rings: int, n: int) -> np.ndarray:
    """Triangles of a tube of ``rings`` rings of ``n`` points (counter-clockwise seen from above,
    ring 0 on top), capped by a centre point above (index ``rings·n``) and below (``rings·n + 1``);
    outward normals."""
    k, i = np.meshgrid(np.arange(rings - 1), np.arange(n), indexing="ij")
    a, b = k * n + i, k * n + (i + 1) % n
    c, d = a + n, b + n
    side = np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)])
    i = np.arange(n)
    top = np.stack([np.full(n, rings * n), i, (i + 1) % n], -1)
    last = (rings - 1) * n
    bottom = np.stack([np.full(n, rings * n + 1), last + (i + 1) % n, last + i], -1)
    return np.concatenate([side, top, bottom]).astype(np.int64)


@dataclass(frozen=True)
class _Frame:
    """The body's rest landmarks the regions are measured from (metres, rest pose)."""

    joints: dict
    up: np.ndarray          # trunk axis Hips -> Neck
    fwd: np.ndarray         # facing direction
    left: np.ndarray        # towards the body's left
    groups: dict            # group name -> (V,) summed skin weight


def _rest_frame(body: BodyMesh) -> _Frame:
    J = dict(zip(TC_JOINTS, body.rest_joints))
    sk = body.skeleton
    rest = sk.rest_positions()
    J.update({n: rest[sk.index(n)] for n in sk.names if n not in J})
    up = J["Neck"] - J["Hips"]
    up /= np.linalg.norm(up)
    left = J["LeftUpLeg"] - J["RightUpLeg"]
    left -= up * np.dot(left, up)
    left /= np.linalg.norm(left)
    W = body.skin_weights
    col = {n: i for i, n in enumerate(TC_JOINTS)}

    def w(*names):
        return W[:, [col[n] for n in names]].sum(1)

    groups = {"trunk": w("Hips", "Spine", "Spine1", "Spine2", "Spine3", "LeftShoulder", "RightShoulder"),
              "neck": w("Neck"), "head": w("Head"),
              **{f"arm{s}": w(f"{s}Arm", f"{s}ForeArm", f"{s}Hand") for s in ("Left", "Right")},
              **{f"leg{s}": w(f"{s}UpLeg", f"{s}Leg", f"{s}Foot") for s in ("Left", "Right")}}
    return _Frame(J, up, np.cross(left, up), left, groups)


def _along(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Distance (m) of the points ``v`` along the axis ``a -> b`` from ``a``, and the axis length."""
    d = b - a
    L = float(np.linalg.norm(d))
    return (v - a) @ (d / L), L


def _head_box(body: BodyMesh, fr: _Frame) -> tuple[np.ndarray, np.ndarray]:
    """Centre (world, rest) and half extents (forward, sideways, up) of the box around the
    vertices skinned mostly to the head."""
    head = fr.groups["head"] > 0.5
    R = np.stack([fr.fwd, fr.left, fr.up], 1)
    loc = body.rest_vertices[head] @ R if np.any(head) else np.array([fr.joints["Head"] @ R] * 2)
    lo, hi = loc.min(0), loc.max(0)
    return R @ (0.5 * (lo + hi)), np.maximum(0.5 * (hi - lo), 1e-3)


def coverage(body: BodyMesh, spec: GarmentSpec, fr: _Frame | None = None) -> dict[str, np.ndarray]:
    """Per-vertex coverage in [0, 1] of the rest mesh by each garment region: ``top``,
    ``bottom`` (the waistband alone under a skirt), ``shoes``, ``hair`` (the scalp).

    Each vertex's coverage is its skin weights' split over the body parts (trunk, neck, head,
    arms, legs) times each part's rule, ramped over :data:`HEM_BLEND` at each hem: the top
    covers the trunk from below the hip joints up to the collar (the neck stays bare) and the
    arms to ``sleeve_length`` of shoulder → wrist; the bottom covers the trunk below the waist
    and the legs to ``bottom_length`` of hip → ankle; shoes the feet up to the ankle; hair the
    scalp above a hairline from the forehead to the nape.
    """
    fr = fr or _rest_frame(body)
    v, J, g = body.rest_vertices, fr.joints, fr.groups
    u = (v - J["Hips"]) @ fr.up
    u_neck = float((J["Neck"] - J["Hips"]) @ fr.up)
    lateral = np.linalg.norm((v - J["Neck"]) - np.outer((v - J["Neck"]) @ fr.up, fr.up), axis=1)
    neck_r = float(np.median(lateral[g["neck"] > 0.8])) if np.any(g["neck"] > 0.8) else 0.06
    drop = {"shirt": 0.01, "tshirt": 0.02, "tank": 0.06, "none": 0.0}[spec.top]
    collar = 1.0 - (1.0 - _below(u, u_neck - drop, HEM_BLEND)) * _below(lateral, neck_r + 0.02 + drop, HEM_BLEND)
    hip_u = float((0.5 * (J["LeftUpLeg"] + J["RightUpLeg"]) - J["Hips"]) @ fr.up)
    trunk_top = collar * _below(-u, -(hip_u - 0.05), HEM_BLEND)
    if spec.top == "tank":  # arm holes: bare beyond the straps, above the armpits
        half_span = 0.5 * float(np.linalg.norm(J["LeftArm"] - J["RightArm"]))
        across = np.abs((v - J["Hips"]) @ fr.left)
        armpit = float((J["LeftArm"] - J["Hips"]) @ fr.up) - 0.12
        trunk_top = trunk_top * (1.0 - _below(-across, -0.7 * half_span, HEM_BLEND) * _below(-u, -armpit, HEM_BLEND))
    top = (g["trunk"] + g["neck"]) * trunk_top
    bottom = g["trunk"] * _below(u, float((J["Spine"] - J["Hips"]) @ fr.up) + 0.03, HEM_BLEND)
    shoes = np.zeros(len(v))
    for s in ("Left", "Right"):
        sa, La = _along(v, J[f"{s}Arm"], J[f"{s}Hand"])
        if spec.top != "none":
            top = top + g[f"arm{s}"] * _below(sa, spec.sleeve_length * La, HEM_BLEND)
        sl, Ll = _along(v, J[f"{s}UpLeg"], J[f"{s}Foot"])
        if spec.bottom != "skirt":
            bottom = bottom + g[f"leg{s}"] * _below(sl, spec.bottom_length * Ll, HEM_BLEND)
        shoes = shoes + g[f"leg{s}"] * _below(-sl, -(Ll - 0.03), HEM_BLEND)
    if spec.top == "none":
        top = np.zeros(len(v))
    hz, Lh = _along(v, J["Head"], J["Head_End"])
    c, half = _head_box(body, fr)
    f = ((v - c) @ fr.fwd) / half[0]                  # -1 the back of the head .. 1 the nose
    hairline = 0.38 + 0.3 * np.clip(f, -1.0, 1.0) - (0.15 if spec.hair == "long" else 0.0)
    hair = g["head"] * _smoothstep((hz / Lh - hairline) / 0.08) if spec.hair != "none" else np.zeros(len(v))
    return {k: np.clip(x, 0.0, 1.0) for k, x in (("top", top), ("bottom", bottom), ("shoes", shoes), ("hair", hair))}


def _smooth(values: np.ndarray, faces: np.ndarray, iterations: int) -> np.ndarray:
    """``iterations`` passes of averaging each vertex with its mesh neighbours (half and half)."""
    from scipy.sparse import coo_matrix

    n = len(values)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    deg = np.asarray(A.sum(1)).ravel()
    x = np.asarray(values, float)
    for _ in range(iterations):
        x = 0.5 * x + 0.5 * (A @ x) / np.maximum(deg, 1)
    return x


class GarmentLayer:
    """The garment surfaces of one subject, frame by frame (see the module docstring).

    Built once per subject at rest: the thickness and looseness fields over the body's
    vertices, the skirt's ring slabs, the hair volumes in the head's frame. :meth:`step` is
    stateful (the springs): call it in frame order at ``fps`` and :meth:`reset` between sequences.
    """

    def __init__(self, body: BodyMesh, spec: GarmentSpec, fps: float):
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps!r}")
        self.body, self.spec, self.fps = body, spec, float(fps)
        dt = 1.0 / self.fps
        fr = self._frame = _rest_frame(body)
        cov = coverage(body, spec, fr)
        n_rest = vertex_normals(body.rest_vertices, body.faces)
        t = np.max([spec.top_thickness * cov["top"], spec.bottom_thickness * cov["bottom"],
                    spec.shoe_thickness * cov["shoes"] * (1.0 - 0.8 * np.clip(-(n_rest @ fr.up), 0, 1)),
                    (spec.hair_size if spec.hair == "short" else 0.012) * cov["hair"]], axis=0)
        loose = np.max([spec.top_looseness * cov["top"],
                        (0.0 if spec.bottom == "skirt" else spec.bottom_looseness) * cov["bottom"]], axis=0)
        t, loose = _smooth(t, body.faces, 2), _smooth(loose, body.faces, 2)
        t[t < 1e-5], loose[loose < 1e-3] = 0.0, 0.0
        self.thickness = t
        """``(V,)`` the cloth's offset (m) over each body vertex at rest; 0 on bare skin."""
        sel = np.nonzero((t > 0) | (loose > 0))[0]
        self._sel, self._t, self._loose = sel, t[sel], loose[sel]
        from scipy.sparse import csr_matrix

        self._W = csr_matrix(body.skin_weights[sel])                         # (S, 21), 4 per row
        self._n = np.ascontiguousarray(n_rest[sel].T)                        # (3, S)
        sk = body.skeleton
        self._tc = np.array([sk.index(n) for n in TC_JOINTS])
        # forward kinematics as one product: p = root + Σ_{a ∈ chain(j)} G_parent(a) offset_a
        chain = np.zeros((sk.num_joints, sk.num_joints))
        for j in range(sk.num_joints):
            a = j
            while sk.parents[a] >= 0:
                chain[j, a] = 1.0
                a = sk.parents[a]
        self._chain = chain[self._tc]
        self._offsets = np.asarray(sk.offsets, float)
        self._parent = np.maximum(np.asarray(sk.parents), 0)
        self._cloth = _Spring(len(TC_JOINTS), SPRING_HZ["cloth"], SPRING_DAMPING["cloth"], dt)
        self._accel = _Accel(dt)
        self._skirt = _Skirt(body, spec, fr, dt) if spec.bottom == "skirt" else None
        self._hair = _Hair(body, spec, fr, dt) if spec.hair in ("long", "bun", "ponytail") else None
        self._merged_faces = None

    def reset(self) -> None:
        """Forget the motion: the next :meth:`step` starts a new sequence at rest."""
        self._cloth.reset()
        self._accel.reset()
        for part in (self._skirt, self._hair):
            if part is not None:
                part.reset()

    def step(self, global_quat: np.ndarray, root: np.ndarray, vertices: np.ndarray, *, merge: bool = True
             ) -> list[tuple[np.ndarray, np.ndarray, bool]]:
        """The surfaces of the next frame: ``[(vertices (N, 3), faces (F, 3), two_sided), ...]``.

        ``global_quat (J, 4)``: w x y z global rotations over the skeleton's joints;
        ``root (3,)``: the root joint's position; ``vertices (V, 3)``: the posed naked body
        (e.g. :meth:`BodyMesh.pose` of the same frame). Metres, world frame.

        With ``merge`` (the default) one closed surface holds them all (one rasterization per
        camera; its first ``V`` vertices and the body's faces are the clothed body); otherwise
        the clothed body, then the skirt and the hair where the spec has them. The clothed body
        contains the naked one: render these surfaces instead of the body, not on top of it.
        """
        q = np.asarray(global_quat, float)
        root = np.asarray(root, float)
        verts = np.asarray(vertices, float)
        J, V = self.body.skeleton.num_joints, len(self.body.rest_vertices)
        if q.shape != (J, 4) or root.shape != (3,) or verts.shape != (V, 3):
            raise ValueError(f"expected global_quat ({J}, 4), root (3,), vertices ({V}, 3); "
                             f"got {q.shape}, {root.shape}, {verts.shape}")
        G_all = cv.quat_to_mat(q)                                            # (J, 3, 3)
        G = G_all[self._tc]                                                  # (21, 3, 3)
        bones = np.einsum("jab,jb->ja", G_all[self._parent], self._offsets)
        p = root + self._chain @ bones                                       # (21, 3) joints
        lag = self._cloth.step(self._accel(p))                               # (21, 3)
        M = (self._W @ G.reshape(-1, 9)).T.reshape(3, 3, -1)                 # blended rotations
        n = np.einsum("abs,bs->as", M, self._n)                              # skinned normals (3, S)
        n /= np.maximum(np.sqrt(np.einsum("as,as->s", n, n)), 1e-12)
        D = (self._W @ lag).T                                                # skinned lag (3, S)
        bulge = np.maximum(np.einsum("as,as->s", D, n), 0.0) + 0.25 * np.sqrt(np.einsum("as,as->s", D, D))
        off = self._t + self._loose * np.minimum(LOOSE_MAX, LOOSE_GAIN * bulge)
        out = verts.copy()
        out[self._sel] += (n * off).T
        surfaces = [(out, self.body.faces, False)]
        if self._skirt is not None:
            surfaces.append(self._skirt.step(verts, G[0]))
        if self._hair is not None:
            surfaces.append(self._hair.step(G[TC_JOINTS.index("Head")], p[TC_JOINTS.index("Head")]))
        if not merge or len(surfaces) == 1:
            return surfaces
        if self._merged_faces is None:
            offsets = np.cumsum([0] + [len(v) for v, _, _ in surfaces[:-1]])
            self._merged_faces = np.concatenate([f + o for (_, f, _), o in zip(surfaces, offsets)])
        return [(np.concatenate([v for v, _, _ in surfaces]), self._merged_faces, False)]


class _Skirt:
    """A capped tube of :data:`SKIRT_RINGS` horizontal rings from the hips to the hem.

    At rest each ring gets a slab of body vertices (hips and both legs, no arms or head) at its
    level along hip → ankle. Each frame a ring is centred on its slab's posed centroid and
    shaped as the slab's support function in :data:`RING_POINTS` horizontal directions (turned
    with the hips' heading) plus the cloth thickness and the A-line flare, so it contains the
    thighs and spans the gap between them. The hem's lag (a damped spring driven by the hem
    centre's horizontal acceleration) moves ring ``k`` by ``h_k²`` times the lag (``h`` 0 at
    the top, 1 at the hem) and lifts it as a pendulum; where the moved ring would cut into the
    slab, the slab's hull pushes it out.
    """

    def __init__(self, body: BodyMesh, spec: GarmentSpec, fr: _Frame, dt: float):
        J, v, g = fr.joints, body.rest_vertices, fr.groups
        mid = 0.5 * (J["LeftUpLeg"] + J["RightUpLeg"])
        foot = 0.5 * (J["LeftFoot"] + J["RightFoot"])
        s, L = _along(v, mid, foot)
        top, hem = -0.04, spec.bottom_length * L
        self.length = hem - top
        self.h = np.linspace(0.0, 1.0, SKIRT_RINGS)
        levels = top + self.h * self.length
        half = 0.5 * (levels[1] - levels[0]) + 0.01
        lower = g["trunk"] + g["legLeft"] + g["legRight"] > 0.5
        self.slabs = []
        for lv in levels:
            idx = np.nonzero(lower & (np.abs(s - lv) < half))[0]
            if len(idx) < 8:  # a level the body barely reaches: its nearest lower-body vertices
                cand = np.nonzero(lower)[0]
                idx = np.sort(cand[np.argsort(np.abs(s[cand] - lv), kind="stable")[:8]])
            self.slabs.append(idx[::max(1, len(idx) // 160)])
        self.flare = spec.bottom_thickness + spec.bottom_looseness * 0.10 * self.h ** 2
        self.loose = spec.bottom_looseness
        theta = np.arange(RING_POINTS) * 2.0 * np.pi / RING_POINTS
        self.cs = np.stack([np.cos(theta), np.sin(theta)], -1)
        self.fwd = fr.fwd
        self.faces = _ring_faces(SKIRT_RINGS, RING_POINTS)
        self.spring = _Spring(1, SPRING_HZ["skirt"], SPRING_DAMPING["skirt"], dt)
        self.accel = _Accel(dt)
        self.lag = np.zeros(3)

    def reset(self) -> None:
        self.spring.reset()
        self.accel.reset()
        self.lag = np.zeros(3)

    def step(self, verts: np.ndarray, hips_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        f = hips_rot @ self.fwd
        f = np.array([f[0], f[1], 0.0])
        f = f / np.linalg.norm(f) if np.linalg.norm(f) > 1e-6 else np.array([1.0, 0.0, 0.0])
        dirs = self.cs[:, :1] * f + self.cs[:, 1:] * np.array([-f[1], f[0], 0.0])   # (N, 3)
        slabs = [verts[i] for i in self.slabs]
        cen = np.array([p.mean(0) for p in slabs])
        a = self.accel(cen[-1])
        a[2] = 0.0
        self.lag = self.spring.step(a[None])[0].copy()
        self.lag[2] = 0.0
        widen = self.loose * min(LOOSE_MAX, LOOSE_GAIN * float(np.linalg.norm(self.lag)))
        pts = np.empty((SKIRT_RINGS, RING_POINTS, 3))
        z_prev = np.inf
        for k, (P, c) in enumerate(zip(slabs, cen)):
            t = self.flare[k] + widen * self.h[k]
            r0 = (P - c) @ dirs.T                                          # (m, N)
            r0 = r0.max(0) + t
            d = self.h[k] ** 2 * self.lag
            r = np.maximum(((P - c - d) @ dirs.T).max(0) + t, r0)
            z = min(c[2] + float(d @ d) / (2.0 * self.length), z_prev - 0.005)
            z_prev = z
            pts[k] = c + d + r[:, None] * dirs
            pts[k, :, 2] = z
        caps = np.stack([pts[0].mean(0) + [0, 0, 0.01], pts[-1].mean(0)])
        return np.concatenate([pts.reshape(-1, 3), caps]), self.faces, False


class _Hair:
    """Hair volumes in the head's frame: long hair (an ellipsoid from the crown down the back,
    its lower part swinging), a bun (a sphere behind the crown) or a ponytail (a gather behind
    the head and a tail hanging from it under gravity, swinging)."""

    def __init__(self, body: BodyMesh, spec: GarmentSpec, fr: _Frame, dt: float):
        J = fr.joints
        c, (back, side, top) = _head_box(body, fr)
        R = np.stack([fr.fwd, fr.left, fr.up], 1)            # head frame -> world at rest
        self.c_local = (c - J["Head"]) @ R                    # head centre from the Head joint
        self.R_rest = R
        self.kind, size = spec.hair, spec.hair_size
        self.sphere_v, sphere_f = _icosphere(2)
        parts = []
        if self.kind == "long":
            ax = np.array([0.05, side + 0.012, 0.5 * (top + size)])
            parts.append((np.array([-back + 0.03, 0.0, top + 0.01 - ax[2]]), ax))
        elif self.kind == "bun":
            parts.append((np.array([-back - 0.45 * size, 0.0, 0.45 * top]), np.full(3, size)))
        else:
            parts.append((np.array([-back - 0.005, 0.0, 0.3 * top]), np.full(3, 0.028)))
        self.parts = parts
        self.tail = size if self.kind == "ponytail" else 0.0
        self.faces = np.concatenate([sphere_f + k * len(self.sphere_v) for k in range(len(parts) + bool(self.tail))])
        self.spring = _Spring(1, SPRING_HZ["hair"], SPRING_DAMPING["hair"], dt)
        self.accel = _Accel(dt)

    def reset(self) -> None:
        self.spring.reset()
        self.accel.reset()

    def step(self, head_rot: np.ndarray, head_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        M = head_rot @ self.R_rest                             # head frame -> world now
        base = head_pos + M @ self.c_local
        out = []
        for centre, ax in self.parts:
            out.append(base + (M @ (self.sphere_v * ax + centre).T).T)
        anchor = base + M @ (self.parts[0][0] + np.array([-0.01, 0.0, -0.02]))
        lag = self.spring.step(self.accel(anchor)[None])[0]
        if self.kind == "long":  # the lower part swings with the lag
            w = np.clip((self.parts[0][0][2] + self.parts[0][1][2] - (self.sphere_v[:, 2] * self.parts[0][1][2]
                                                                      + self.parts[0][0][2])) /
                        (2 * self.parts[0][1][2]), 0, 1)
            out[0] = out[0] + (w ** 2)[:, None] * lag
        if self.tail:
            axis = np.array([0.0, 0.0, -self.tail]) + lag
            axis *= self.tail / np.linalg.norm(axis)
            Rt = cv.quat_to_mat(cv.rotation_between(np.array([0.0, 0.0, 1.0]), axis))
            ax = np.array([0.026, 0.026, 0.5 * self.tail])
            out.append(anchor + 0.5 * axis + (Rt @ (self.sphere_v * ax).T).T)
        return np.concatenate(out), self.faces, False
