"""IMU sites on the mesh skin and segment masses and inertias from the mesh body (issue 24, point 4).

The humanoid's capsule mannequin carries the sensors (:func:`totalcap.sim.studio.humanoid.default_imu_mounts`)
and de Leva's segment masses; this module moves both onto a fitted :class:`~totalcap.sim.studio.body_mesh.BodyMesh`
so that the sensors sit on the skin the cameras see and the physics body weighs what that skin holds::

    body = fit_phenotype(skel, shape.mass, shape.sex)
    hum = compile_humanoid(shape, cameras=rig, skeleton=skel, **humanoid_overrides(body, shape, skel))

Everything is in the rest pose (the skeleton's T-pose): MuJoCo bodies are world-aligned there, so
a bone-frame point is its world point minus the joint's rest position. Metres, kilograms,
quaternions w x y z.

* :func:`skin_imu_mounts`: each capsule mount moved along its own skin normal onto the mesh's
  outermost surface, its z axis the mesh normal there, x still along the segment.
* :func:`voxelize`: interior voxel centres of a closed mesh on a regular lattice, by a vectorized
  rasterizer of the triangles projected on the xy plane (signed crossings along z).
* :func:`segment_inertials`: the voxels assigned to the 21 bodies (:func:`segment_owner`: the
  nearest bone among the joints that skin the nearest vertex), uniform density so that the masses sum to the subject's mass, each body's
  mass, centre of mass and full inertia about it in the body frame.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS
from totalcap.sim.studio.body_mesh import BONE_CHILD
from totalcap.sim.studio.humanoid import ImuMount, default_imu_mounts

MOUNT_STANDOFF = 0.0
"""Distance (m) of a site's centre above the skin along its normal. The capsule mounts put the site
centre on the capsule surface (no offset), and so do the skin mounts."""

VOXEL_SIZE = 0.0075
"""Default lattice spacing (m) of :func:`segment_inertials`: the hands (2-3 cm thick) are 3-4 cells
thick; per-body masses within 4 %, inertias within 7 % of a 4 mm lattice's, at a quarter of the 5 mm cost."""


# ---------------------------------------------------------------------------
# Mesh geometry
# ---------------------------------------------------------------------------
def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(V, 3)`` unit vertex normals: the area-weighted sum of the adjacent faces' outward normals."""
    v = np.asarray(vertices, float)
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])   # 2 x area x normal
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def ray_hits(vertices: np.ndarray, faces: np.ndarray, origin, direction,
             edge: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the ray ``origin + t direction`` (t > 0) crosses the mesh (Möller-Trumbore, all faces).

    Returns ``t (H,)`` (in units of ``|direction|``), the hit faces ``(H,)`` and their barycentric
    coordinates ``(H, 3)``, sorted by ``t``. ``edge`` > 0 also counts hits up to that far outside a
    face in barycentric terms: a ray exactly along a seam of edges (a mirror-symmetric mesh's
    midline) can slip between the two faces by rounding."""
    v = np.asarray(vertices, float)
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    a, e1, e2 = v[faces[:, 0]], v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]
    p = np.cross(d, e2)
    det = np.einsum("fc,fc->f", e1, p)
    ok = np.abs(det) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = np.einsum("fc,fc->f", s, p) * inv
    q = np.cross(s, e1)
    w = (q @ d) * inv
    t = np.einsum("fc,fc->f", e2, q) * inv
    hit = ok & (u >= -edge) & (w >= -edge) & (u + w <= 1 + edge) & (t > 0)
    idx = np.flatnonzero(hit)
    order = np.argsort(t[idx])
    idx = idx[order]
    bary = np.stack([1.0 - u[idx] - w[idx], u[idx], w[idx]], axis=1)
    return t[idx], idx, bary


def _frame(normal: np.ndarray, along: np.ndarray) -> np.ndarray:
    """Quaternion (w x y z) of the frame with z = ``normal`` and x = ``along`` made orthogonal to it."""
    z = normal / np.linalg.norm(normal)
    x = along - z * (along @ z)
    x /= np.linalg.norm(x)
    return cv.mat_to_quat(np.stack([x, np.cross(z, x), z], axis=1))


def _closest_on_segment(p: np.ndarray, n: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The point of the line ``p + s n`` nearest to the segment ``a b``."""
    u = b - a
    if u @ u < 1e-12:
        return p + ((a - p) @ n) * n
    # minimise |p + s n - a - r u|² over s (free) and r in [0, 1]
    A = np.array([[n @ n, -(n @ u)], [-(n @ u), u @ u]])
    rhs = np.array([(a - p) @ n, -((a - p) @ u)])
    s, r = np.linalg.lstsq(A, rhs, rcond=None)[0]
    r = float(np.clip(r, 0.0, 1.0))
    s = ((a + r * u - p) @ n) / (n @ n)
    return p + s * n


SEAM_EDGE = 1e-7
"""Barycentric tolerance of the second casts of :func:`skin_imu_mounts` (a ray along a seam)."""


def _nearest_on_segment(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The point of the segment ``a b`` nearest to ``x``."""
    u = b - a
    r = 0.0 if u @ u < 1e-12 else float(np.clip(((x - a) @ u) / (u @ u), 0.0, 1.0))
    return a + r * u


# ---------------------------------------------------------------------------
# Sensors on the skin
# ---------------------------------------------------------------------------
def _check_body(body, skeleton: Skeleton) -> dict[str, np.ndarray]:
    """The skeleton's rest positions by name, checked against the mesh's joints (1 mm)."""
    rest = skeleton.rest_positions()
    pts = {n: rest[i] for i, n in enumerate(skeleton.names)}
    mine = np.array([pts[n] for n in TC_JOINTS])
    err = float(np.max(np.linalg.norm(mine - body.rest_joints, axis=1)))
    if err > 1e-3:
        raise ValueError(f"the body mesh is fitted to another skeleton (joints {err * 1e3:.1f} mm apart)")
    return pts


def skin_imu_mounts(body, shape=None, skeleton: Skeleton | None = None) -> dict:
    """The 13 IMU mounts (:class:`~totalcap.sim.studio.humanoid.ImuMount`, bone frames) on ``body``'s skin.

    Each default capsule mount (:func:`~totalcap.sim.studio.humanoid.default_imu_mounts` for ``shape``
    and ``skeleton``) is moved along its outward normal (its z axis): the ray along that normal
    through the site, started where it passes nearest to the bone's axis (joint -> child), meets
    the rest mesh; the outermost hit is the new site (plus :data:`MOUNT_STANDOFF`), its z axis the
    mesh normal there (barycentric blend of the area-weighted vertex normals) and its x axis the
    old x (along the segment) made orthogonal to it. Where that start lies outside the body (the
    normal's line runs through a crease, such as the gluteal cleft of a heavy body) and the ray
    meets nothing, the ray starts on the bone's axis instead (the segment point nearest to it);
    where a ray along the mesh's midline slips through a seam of edges by rounding, both are cast
    again counting hits within :data:`SEAM_EDGE` of a face.
    """
    skel = skeleton or body.skeleton
    pts = _check_body(body, skel)
    verts, faces = np.asarray(body.rest_vertices, float), np.asarray(body.faces)
    vn = vertex_normals(verts, faces)
    out = {}
    for sensor, m in default_imu_mounts(shape, skel).items():
        bone = SENSOR_BONE[sensor]
        R = cv.quat_to_mat(m.quat)
        p, n = pts[bone] + m.pos, R[:, 2]
        far = pts.get(BONE_CHILD[bone], pts[bone])
        o = _closest_on_segment(p, n, pts[bone], far)
        axis = _nearest_on_segment(o, pts[bone], far)
        for start, edge in ((o, 0.0), (axis, 0.0), (o, SEAM_EDGE), (axis, SEAM_EDGE)):
            t, f, bary = ray_hits(verts, faces, start, n, edge)
            if len(t):
                o = start
                break
        else:
            raise ValueError(f"sensor {sensor}: its normal from the {bone} axis does not meet the mesh")
        hit = o + t[-1] * n
        normal = bary[-1] @ vn[faces[f[-1]]]
        normal /= np.linalg.norm(normal)
        out[sensor] = ImuMount(hit + MOUNT_STANDOFF * normal - pts[bone], _frame(normal, R[:, 0]))
    return out


# ---------------------------------------------------------------------------
# Interior voxels
# ---------------------------------------------------------------------------
def _perturbed_sign(e: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Sign of an edge function ``e`` at a point moved by (ε, ε²): ties go by ``-dy`` then ``dx``,
    so a lattice point on an edge shared by two triangles counts in exactly one of them."""
    s = np.sign(e)
    tie = s == 0
    s[tie] = np.where(dy[tie] != 0, np.sign(-dy[tie]), np.sign(dx[tie]))
    return s


def _column_crossings(v: np.ndarray, faces: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every crossing of a lattice column ``((i + ½) h, (j + ½) h)`` with a triangle, vectorized:
    ``(ij (K, 2) int, z (K,), sign (K,))`` with sign +1 where the column enters the body going up
    (a face whose outward normal points down), -1 where it leaves."""
    tri = v[faces]                                                # (F, 3, 3)
    xy = tri[..., :2] / h - 0.5                                   # lattice units: columns at integers
    e1, e2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    keep = area != 0
    tri, xy, area = tri[keep], xy[keep], area[keep]
    lo = np.ceil(xy.min(axis=1)).astype(np.int64)
    hi = np.floor(xy.max(axis=1)).astype(np.int64)
    size = np.maximum(hi - lo + 1, 0)
    count = size[:, 0] * size[:, 1]
    t = np.repeat(np.arange(len(tri)), count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    ij = lo[t] + np.stack([k // size[t, 1], k % size[t, 1]], axis=1)
    p = ij.astype(float)
    inside = np.ones(len(t), bool)
    lam = []
    orient = np.sign(area[t])
    for a, b in ((1, 2), (2, 0), (0, 1)):                         # edge opposite vertex 0, 1, 2
        A, B = xy[t, a], xy[t, b]
        d = B - A
        e = d[:, 0] * (p[:, 1] - A[:, 1]) - d[:, 1] * (p[:, 0] - A[:, 0])
        inside &= _perturbed_sign(e, d[:, 0], d[:, 1]) == orient
        lam.append(e / area[t])
    lam = np.stack(lam, axis=1)[inside]
    t = t[inside]
    z = np.einsum("kc,kc->k", lam, tri[t, :, 2])
    return ij[inside], z, -orient[inside]


def voxelize(vertices: np.ndarray, faces: np.ndarray, h: float = VOXEL_SIZE) -> np.ndarray:
    """``(N, 3)`` centres of the lattice cells ``((i, j, k) + ½) h`` inside a closed, outward-oriented
    mesh: a centre is inside where the signed crossings of its column below it sum to ≥ 1 (the
    winding number along z; the same as the parity of the crossings for a surface that does not
    intersect itself, and a union where LBS folds make it overlap)."""
    v = np.asarray(vertices, float)
    ij, z, sign = _column_crossings(v, np.asarray(faces), h)
    if len(z) == 0:
        return np.zeros((0, 3))
    cols, col = np.unique(ij, axis=0, return_inverse=True)
    col = col.ravel()
    k0 = int(np.floor(z.min() / h - 0.5))
    nz = int(np.floor(z.max() / h - 0.5)) - k0 + 2
    first = np.floor(z / h - 0.5).astype(np.int64) + 1 - k0      # first cell centre above the crossing
    hist = np.zeros((len(cols), nz), np.int32)
    np.add.at(hist, (col, first), sign.astype(np.int32))
    c, kk = np.nonzero(np.cumsum(hist, axis=1) >= 1)
    return (np.concatenate([cols[c], (kk + k0)[:, None]], axis=1) + 0.5) * h


def point_inertial(points: np.ndarray, mass: float, h: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass ``(3,)`` and full inertia about it ``(6,)`` (Ixx Iyy Izz Ixy Ixz Iyz, MuJoCo's
    ``fullinertia`` order) of ``mass`` spread evenly over the cubes of side ``h`` centred at ``points``."""
    p = np.asarray(points, float)
    com = p.mean(axis=0)
    r = p - com
    m = mass / len(p)
    I = m * (np.eye(3) * np.einsum("nc,nc->", r, r) - r.T @ r) + np.eye(3) * mass * h * h / 6.0
    return com, np.array([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


_LIMB_ROOTS = ("LeftArm", "RightArm", "LeftUpLeg", "RightUpLeg")
"""Limb segments that start at a plane through their proximal joint, normal to the bone (de Leva's
upper arm and thigh start at the shoulder and hip joint centres)."""


def _bone_distance(points: np.ndarray, skeleton: Skeleton, name: str) -> np.ndarray:
    """``(N,)`` distance of each point to joint ``name``'s bones (the segments from it to its children,
    joints or end sites; the joint itself where it has none); infinite on the trunk's side of a
    :data:`_LIMB_ROOTS` joint."""
    rest = skeleton.rest_positions()
    i = skeleton.index(name)
    a = rest[i]
    ends = [rest[c] for c in range(skeleton.num_joints) if skeleton.parents[c] == i] or [a]
    d = np.full(len(points), np.inf)
    for b in ends:
        u = b - a
        along = (points - a) @ u / max(float(u @ u), 1e-12)
        r = np.clip(along, 0.0, 1.0)
        dist = np.linalg.norm(points - a - r[:, None] * u, axis=1)
        d = np.minimum(d, np.where(along < 0, np.inf, dist) if name in _LIMB_ROOTS else dist)
    return d


def segment_owner(body, points: np.ndarray) -> np.ndarray:
    """``(N,)`` index into :data:`TC_JOINTS` of the body each interior point belongs to: among the
    joints that skin the point's nearest mesh vertex (weight > 0), the one whose bone is nearest,
    the upper arms and thighs only beyond their proximal joint's plane (:data:`_LIMB_ROOTS`).

    The nearest-bone split puts the boundary between two segments at the joint between them (where
    de Leva's segments end, at the joint centres); the skin weights keep a point in a body that
    moves the skin around it (the thigh's bone is near the pelvis's side, but not its skin).
    A point no candidate may take goes to its nearest vertex's dominant joint."""
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(np.asarray(body.rest_vertices, float)).query(points)
    w = np.asarray(body.skin_weights)[nearest]
    d = np.full(w.shape, np.inf)
    for j, name in enumerate(TC_JOINTS):
        m = w[:, j] > 0
        d[m, j] = _bone_distance(points[m], body.skeleton, name)
    return np.where(np.isfinite(d.min(axis=1)), np.argmin(d, axis=1), np.argmax(w, axis=1))


def segment_inertials(body, mass_kg: float, h: float = VOXEL_SIZE) -> dict[str, tuple[float, np.ndarray, np.ndarray]]:
    """``{joint: (mass kg, com (3,) in the body frame, fullinertia (6,) about the com)}`` for the 21
    TotalCapture bodies, from ``body``'s rest mesh.

    The interior (:func:`voxelize`, cells of side ``h``) is split among the joints by
    :func:`segment_owner`. Density is uniform, ``mass_kg`` over the voxel volume. Body frames are
    the rest pose's: origin at the joint, axes world-aligned (the humanoid's).
    """
    cells = voxelize(body.rest_vertices, body.faces, h)
    owner = segment_owner(body, cells)
    per_cell = float(mass_kg) / len(cells)
    out = {}
    for j, name in enumerate(TC_JOINTS):
        sel = cells[owner == j]
        if len(sel) == 0:
            raise ValueError(f"no interior voxel of the mesh belongs to {name} (voxel {h} m)")
        com, inertia = point_inertial(sel, per_cell * len(sel), h)
        out[name] = (per_cell * len(sel), com - body.rest_joints[j], inertia)
    return out


def humanoid_overrides(body, shape, skeleton: Skeleton | None = None, *, inertials: bool = True) -> dict:
    """Keyword arguments for :func:`~totalcap.sim.studio.humanoid.compile_humanoid` that put the IMUs on
    ``body``'s skin and give the bodies the mesh's masses and inertias (``shape.mass`` kg in all).

    ``inertials=False`` leaves the masses out (:func:`segment_inertials` costs seconds per subject;
    a kinematic playback's sensors do not depend on the masses)."""
    skel = skeleton or body.skeleton
    out = {"imu_mounts": skin_imu_mounts(body, shape, skel)}
    if inertials:
        out["inertials"] = segment_inertials(body, shape.mass)
    return out
