"""A skinned, shape-varied human mesh (Anny's adult shape space) fitted to a humanoid's skeleton.

The data is ``humanoid_models/body_anny.npz``, derived once from Anny (Apache-2.0 code, CC0
data) by ``scripts/derive_body_model.py``; Anny itself is not imported here. The loader
converts Anny's frame (Z up, facing -Y, left = +X) to the project's (Z up, facing +X,
left = +Y), so everything below is metres, Z up, quaternions w x y z::

    data = load_body_data()
    body = fit_phenotype(BodyShape("default").skeleton(), mass_kg=70.0)
    verts = body.pose(global_quat, root_pos)        # (T, V, 3)

* :func:`rest_shape` blends the shape basis for a phenotype (Anny's parameters in [0, 1]:
  ``gender`` 0 male .. 1 female, ``age`` 0.5 teen, 2/3 young adult, 1 old, ``muscle``,
  ``weight``, ``height``, ``proportions``) into Anny's rest mesh (an A-pose) and its 21
  TotalCapture joints (Anny bone heads; the spine joints blends of two heads).
* :func:`fit_phenotype` chooses the phenotype whose joints best match a skeleton's bone
  lengths and whose volume matches the body mass, then re-poses the rest mesh onto the
  skeleton's T-pose by linear blend skinning (each segment stretched to the skeleton's bone
  length, turned onto its bone direction and moved onto its joint, the soles lifted onto the
  floor; a girth factor closes what volume gap is left): a :class:`BodyMesh`. An optional prior
  phenotype settles what the bones and the volume leave open (the muscle / weight split).
* :meth:`BodyMesh.pose` skins the mesh with a motion's global joint rotations, batched.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from totalcap import humanoid_models as _humanoid_models
from totalcap.sim.core import conventions as cv
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.core.topology import TC_JOINTS, TC_PARENTS

DEFAULT_BODY_DATA = Path(_humanoid_models.DIR) / "body_anny.npz"
"""The derived body data shipped with the package (``scripts/derive_body_model.py`` rebuilds it)."""

ANNY_TO_PROJECT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Rotation taking Anny's frame (facing -Y, left +X, Z up) to the project's (facing +X, left +Y)."""

LITRES_PER_KG = 1.0
"""Target body volume per kilogram of mass (whole-body density about 1.0 kg/L)."""

ADULT_DEFAULT = {"gender": 0.5, "age": 0.7, "muscle": 0.5, "weight": 0.5, "height": 0.5, "proportions": 0.5}
"""A mid-range adult phenotype (Anny's parameters)."""

GIRTH_RANGE = (0.85, 1.2)
"""Bounds of the girth factor :func:`fit_phenotype` applies across the bones to meet the volume."""

_AGE_ANCHORS = np.linspace(-1.0 / 3.0, 1.0, 5)  # newborn, baby, child, young, old

BONE_CHILD: dict[str, str] = {
    "Hips": "Spine", "Spine": "Spine1", "Spine1": "Spine2", "Spine2": "Spine3", "Spine3": "Neck",
    "Neck": "Head", "Head": "Head_End",
    **{f"{s}{a}": f"{s}{b}" for s in ("Left", "Right") for a, b in (
        ("Shoulder", "Arm"), ("Arm", "ForeArm"), ("ForeArm", "Hand"), ("Hand", "Hand_End"),
        ("UpLeg", "Leg"), ("Leg", "Foot"), ("Foot", "Toe_End"))},
}
"""Each TotalCapture joint -> the point its bone points at (a joint or an end site)."""


@dataclass(frozen=True)
class BodyData:
    """The derived shape space, in the project frame (metres, Z up, facing +X).

    Attributes:
        mean: ``(V, 3)`` mean rest mesh; ``basis``: ``(R, V, 3)`` its principal shape directions.
        coef_from_weights, coef_offset: ``(W, R)``, ``(R,)``: basis coefficients from Anny's
            ``W`` phenotype blend weights (``coefficients = weights @ coef_from_weights + coef_offset``).
        joint_template, joint_from_weights: ``(21, 3)``, ``(W, 21, 3)``: the TotalCapture joints
            (Anny bone heads), ``joints = joint_template + weights · joint_from_weights``.
        end_names, end_vertex: the five end sites and the vertex standing for each.
        faces: ``(F, 3)`` triangles (outward normals, closed surface).
        skin_index, skin_weight: ``(V, 4)`` TotalCapture joint indices and weights (sum 1).
        mask: ``(W, C)`` which of the ``C`` phenotype variations each blend weight multiplies;
            column_feature: ``(C,)`` the phenotype each variation belongs to.
        phenotype_labels: the phenotype parameters, in Anny's order.
    """

    mean: np.ndarray
    basis: np.ndarray
    coef_from_weights: np.ndarray
    coef_offset: np.ndarray
    joint_names: tuple[str, ...]
    joint_template: np.ndarray
    joint_from_weights: np.ndarray
    end_names: tuple[str, ...]
    end_vertex: np.ndarray
    faces: np.ndarray
    skin_index: np.ndarray
    skin_weight: np.ndarray
    mask: np.ndarray
    column_feature: tuple[str, ...]
    phenotype_labels: tuple[str, ...]

    @property
    def num_vertices(self) -> int:
        return len(self.mean)

    def dense_skin(self) -> np.ndarray:
        """``(V, 21)`` skinning weights over :attr:`joint_names`."""
        w = np.zeros((self.num_vertices, len(self.joint_names)))
        np.put_along_axis(w, self.skin_index.astype(int), self.skin_weight.astype(float), axis=1)
        return w


_CACHE: dict[Path, BodyData] = {}


def load_body_data(path: str | Path | None = None) -> BodyData:
    """Read the derived body data (cached per path) and convert it to the project frame."""
    p = Path(path or DEFAULT_BODY_DATA).resolve()
    if p in _CACHE:
        return _CACHE[p]
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no derived body data; build it with scripts/derive_body_model.py "
                                "(needs `pip install 'totalcap[body]'`)")
    with np.load(p) as z:
        R = ANNY_TO_PROJECT
        data = BodyData(
            mean=z["mean"].astype(float) @ R.T, basis=z["basis"].astype(float) @ R.T,
            coef_from_weights=z["coef_from_weights"].astype(float), coef_offset=z["coef_offset"].astype(float),
            joint_names=tuple(str(n) for n in z["joint_names"]),
            joint_template=z["joint_template"].astype(float) @ R.T,
            joint_from_weights=z["joint_from_weights"].astype(float) @ R.T,
            end_names=tuple(str(n) for n in z["end_names"]), end_vertex=z["end_vertex"].astype(int),
            faces=z["faces"].astype(np.int64), skin_index=z["skin_index"].astype(np.int64),
            skin_weight=z["skin_weight"].astype(float), mask=z["mask"].astype(float),
            column_feature=tuple(str(c) for c in z["column_feature"]),
            phenotype_labels=tuple(str(n) for n in z["phenotype_labels"]))
    _CACHE[p] = data
    return data


def _hat(value: float, anchors: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation coefficients of ``value`` on ``anchors`` (clamped)."""
    v = float(np.clip(value, anchors[0], anchors[-1]))
    i = int(np.clip(np.searchsorted(anchors, v, side="left"), 1, len(anchors) - 1))
    a = (v - anchors[i - 1]) / (anchors[i] - anchors[i - 1])
    out = np.zeros(len(anchors))
    out[i - 1], out[i] = 1.0 - a, a
    return out


def phenotype_blend_weights(data: BodyData, phenotype: dict[str, float]) -> np.ndarray:
    """Anny's ``(W,)`` phenotype blend weights for ``phenotype`` (missing parameters 0.5).

    Each variation (e.g. ``maxweight``) gets its interpolation coefficient; each blend weight is
    the product of the variations its mask row selects; the three race variations are 1/3 each.
    """
    unknown = set(phenotype) - set(data.phenotype_labels)
    if unknown:
        raise KeyError(f"unknown phenotype parameters {sorted(unknown)}; known: {list(data.phenotype_labels)}")
    cols = np.asarray(data.column_feature)
    coeff = np.empty(len(cols))
    for feature in dict.fromkeys(cols):
        sel = cols == feature
        if feature == "race":
            coeff[sel] = 1.0 / 3.0
            continue
        anchors = _AGE_ANCHORS if feature == "age" else np.linspace(0.0, 1.0, int(sel.sum()))
        coeff[sel] = _hat(phenotype.get(feature, 0.5), anchors)
    m = data.mask
    return np.prod(coeff[None, :] * m + (1.0 - m), axis=1)


def rest_shape(data: BodyData, phenotype: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """Anny's rest mesh ``(V, 3)`` and its 21 TotalCapture joints ``(21, 3)`` for ``phenotype``
    (project frame, Anny's A-pose, metres)."""
    w = phenotype_blend_weights(data, phenotype)
    c = w @ data.coef_from_weights + data.coef_offset
    verts = data.mean + np.einsum("r,rvc->vc", c, data.basis)
    joints = data.joint_template + np.einsum("w,wjc->jc", w, data.joint_from_weights)
    return verts, joints


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Enclosed volume (m³) of a closed, outward-oriented triangle mesh by the divergence theorem;
    ``vertices (..., V, 3)`` gives ``(...)``."""
    v = np.asarray(vertices, float)
    a, b, c = v[..., faces[:, 0], :], v[..., faces[:, 1], :], v[..., faces[:, 2], :]
    return np.einsum("...fc,...fc->...", a, np.cross(b, c)) / 6.0


def _points(data: BodyData, verts: np.ndarray, joints: np.ndarray) -> dict[str, np.ndarray]:
    """Joint and end-site positions by name."""
    pts = dict(zip(data.joint_names, joints))
    pts.update({n: verts[i] for n, i in zip(data.end_names, data.end_vertex)})
    return pts


def _skeleton_points(skeleton: Skeleton) -> dict[str, np.ndarray]:
    rest = skeleton.rest_positions()
    return {n: rest[i] for i, n in enumerate(skeleton.names)}


def _bones(points: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    """The (joint, child point) pairs present in ``points``."""
    return [(j, c) for j, c in BONE_CHILD.items() if j in points and c in points]


@dataclass(frozen=True)
class BodyMesh:
    """A subject's skinned mesh in its skeleton's rest pose (a T-pose, project frame).

    Attributes:
        rest_vertices: ``(V, 3)`` metres, the mesh in the skeleton's rest pose.
        faces: ``(F, 3)`` triangles.
        skin_weights: ``(V, 21)`` weights over :data:`TC_JOINTS` (top 4 per vertex, sum 1).
        skeleton: the skeleton the mesh is fitted to (its rest positions are the mesh's joints).
        phenotype: the Anny parameters of the shape.
        anny_joints: ``(21, 3)`` the shape's own joints in Anny's rest pose (before re-posing).
        girth: the factor applied across the bones when re-posing (1 = Anny's shape).
    """

    rest_vertices: np.ndarray
    faces: np.ndarray
    skin_weights: np.ndarray
    skeleton: Skeleton
    phenotype: dict = field(hash=False)
    anny_joints: np.ndarray
    girth: float = 1.0

    @property
    def rest_joints(self) -> np.ndarray:
        """``(21, 3)`` the skeleton's rest positions of :data:`TC_JOINTS`."""
        rest = self.skeleton.rest_positions()
        return np.array([rest[self.skeleton.index(n)] for n in TC_JOINTS])

    def volume_l(self) -> float:
        """Volume of the rest mesh, litres."""
        return float(mesh_volume(self.rest_vertices, self.faces)) * 1e3

    def joint_positions(self, global_quat: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
        """``(T, 21, 3)`` world positions of :data:`TC_JOINTS` from global rotations ``(T, J, 4)``
        (w x y z, over the skeleton's joints) and the root joint's position ``(T, 3)``."""
        q, root = self._check(global_quat, root_pos)
        sk = self.skeleton
        pos = np.empty((len(q), sk.num_joints, 3))
        for j, p in enumerate(sk.parents):
            pos[:, j] = root if p < 0 else pos[:, p] + cv.quat_rotate(q[:, p], sk.offsets[j])
        return pos[:, [sk.index(n) for n in TC_JOINTS]]

    def pose(self, global_quat: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
        """Skinned vertices ``(T, V, 3)`` by linear blend skinning.

        ``v = Σ_j w_vj (G_j (v_rest - r_j) + p_j)`` with ``G_j`` the global rotation of joint
        ``j`` (``global_quat (T, J, 4)`` w x y z over the skeleton's joints), ``r_j`` its rest
        position and ``p_j`` its posed position (forward kinematics from ``root_pos (T, 3)``).
        """
        q, _ = self._check(global_quat, root_pos)
        idx = [self.skeleton.index(n) for n in TC_JOINTS]
        G = cv.quat_to_mat(q[:, idx])                                   # (T, 21, 3, 3)
        p = self.joint_positions(global_quat, root_pos)                  # (T, 21, 3)
        t = p - np.einsum("tjab,jb->tja", G, self.rest_joints)
        A = np.concatenate([G, t[..., None]], axis=-1)                   # (T, 21, 3, 4)
        M = np.einsum("vj,tjab->tvab", self.skin_weights, A)             # (T, V, 3, 4)
        return np.einsum("tvab,vb->tva", M[..., :3], self.rest_vertices) + M[..., 3]

    def _check(self, global_quat, root_pos) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(global_quat, float)
        root = np.asarray(root_pos, float)
        J = self.skeleton.num_joints
        if q.ndim != 3 or q.shape[1:] != (J, 4) or root.shape != (len(q), 3):
            raise ValueError(f"expected global_quat (T, {J}, 4) and root_pos (T, 3); got {q.shape} and {root.shape}")
        return q, root


def repose(data: BodyData, verts: np.ndarray, joints: np.ndarray, skeleton: Skeleton,
           girth: float = 1.0) -> np.ndarray:
    """Anny's rest mesh re-posed onto ``skeleton``'s rest pose by linear blend skinning.

    Each joint's transform stretches its segment along the bone to the skeleton's bone length
    (``s_j``) and across it by ``girth``, turns the bone (smallest rotation) onto the skeleton's
    bone direction and moves the joint onto the skeleton's:
    ``A_j = R_j (girth (I - d_j d_jᵀ) + s_j d_j d_jᵀ)``. A joint whose child point the skeleton
    lacks keeps its parent's turn and its own length. The soles are then lifted onto the
    skeleton's sole plane (:func:`_flatten_soles`).
    """
    src, dst = _points(data, verts, joints), _skeleton_points(skeleton)
    A = {}
    for j in TC_JOINTS:
        c = BONE_CHILD[j]
        if c not in dst:
            A[j] = girth * cv.quat_to_mat(cv.rotation_between(*_parent_dirs(j, src, dst)))
            continue
        a, b = src[c] - src[j], dst[c] - dst[j]
        D = np.outer(a, a) / np.dot(a, a)
        S = girth * (np.eye(3) - D) + np.linalg.norm(b) / np.linalg.norm(a) * D
        A[j] = cv.quat_to_mat(cv.rotation_between(a, b)) @ S
    G = np.stack([A[j] for j in TC_JOINTS])
    r = np.stack([dst[j] for j in TC_JOINTS])
    t = r - np.einsum("jab,jb->ja", G, joints)
    W = data.dense_skin()
    M = np.einsum("vj,jab->vab", W, G)
    return _flatten_soles(np.einsum("vab,vb->va", M, verts) + W @ t, W, dst)


def _flatten_soles(verts: np.ndarray, W: np.ndarray, dst: dict[str, np.ndarray]) -> np.ndarray:
    """The re-posed mesh with each foot's soles lifted onto the sole plane: the height of the
    skeleton's toe end site (the floor, z = 0, for the project's skeletons).

    Anny's heel and ball lie 13-19 mm below that plane once the ankle is on the skeleton's. The
    vertices of a foot below its ankle's height ``z_a`` (those skinned more to that side's foot
    and shank than to the other's) are compressed vertically, ``z' = z_a - (z_a - z) s`` with
    ``s = (z_a - z_sole) / (z_a - z_min)``: the lowest goes onto the plane, the ankle ring stays,
    the map is continuous and monotone (the toe tip, on the plane before, rises by about 1 cm).
    A foot already above its plane, or a skeleton without toe end sites, is left as it is.
    """
    out = verts
    side_w = {s: W[:, TC_JOINTS.index(f"{s}Foot")] + W[:, TC_JOINTS.index(f"{s}Leg")] for s in ("Left", "Right")}
    for s, o in (("Left", "Right"), ("Right", "Left")):
        if f"{s}Toe_End" not in dst:
            continue
        za, z_sole = float(dst[f"{s}Foot"][2]), float(dst[f"{s}Toe_End"][2])
        sel = (side_w[s] > side_w[o]) & (verts[:, 2] < za)
        if not sel.any() or za <= z_sole:
            continue
        z_min = float(verts[sel, 2].min())
        if z_min >= z_sole:
            continue
        if out is verts:
            out = verts.copy()
        out[sel, 2] = za - (za - verts[sel, 2]) * ((za - z_sole) / (za - z_min))
    return out


def _parent_dirs(j: str, src: dict, dst: dict) -> tuple[np.ndarray, np.ndarray]:
    """The bone directions (Anny's, the skeleton's) of joint ``j``'s parent."""
    p = TC_PARENTS[j]
    return src[j] - src[p], dst[j] - dst[p]


def _fit_residuals(data: BodyData, phenotype: dict, skeleton: Skeleton, target_l: float,
                   prior: dict | None = None, prior_weight: dict | None = None) -> np.ndarray:
    """Bone-length and width differences (m), the relative error of the re-posed mesh's volume
    (1 % weighs as 1 cm) and a weak pull of the age towards :data:`ADULT_DEFAULT`; with a
    ``prior``, instead of that pull, ``prior_weight[p] · (p - prior[p])`` for each of its parameters."""
    skeleton_pts = _skeleton_points(skeleton)
    verts, joints = rest_shape(data, phenotype)
    pts = _points(data, verts, joints)
    res = [np.linalg.norm(pts[c] - pts[j]) - np.linalg.norm(skeleton_pts[c] - skeleton_pts[j])
           for j, c in _bones(skeleton_pts)]
    for a, b in (("LeftArm", "RightArm"), ("LeftUpLeg", "RightUpLeg")):
        res.append(np.linalg.norm(pts[a] - pts[b]) - np.linalg.norm(skeleton_pts[a] - skeleton_pts[b]))
    vol = float(mesh_volume(repose(data, verts, joints, skeleton), data.faces)) * 1e3
    res.append(1.0 * (vol / target_l - 1.0))
    if prior is None:
        res.append(0.05 * (phenotype["age"] - ADULT_DEFAULT["age"]))
    else:
        res += [prior_weight[k] * (phenotype[k] - v) for k, v in sorted(prior.items())]
    return np.array(res)


PRIOR_WEIGHTS = {"muscle": 0.3, "age": 0.1, "gender": 0.1, "weight": 0.02, "proportions": 0.02, "height": 0.02}
"""Default weights of :func:`fit_phenotype`'s prior per parameter (residual units: metres of bone
length per unit of the parameter). The bones and the volume leave the muscle / weight split
nearly free (fitted with the muscle held at 0.1 ... 0.9 the bone rms changes by 0.3 mm and the
volume is met throughout), so the muscle follows the prior closely, the age too; the weight is
then set by the volume and the height and proportions by the bones, the prior only breaking ties."""


def fit_phenotype(skeleton: Skeleton, mass_kg: float, sex: str | None = None,
                  data: BodyData | None = None, litres_per_kg: float = LITRES_PER_KG,
                  prior: dict[str, float] | None = None, prior_weight: float | dict | None = None) -> BodyMesh:
    """The adult phenotype whose joints match ``skeleton``'s bone lengths (and shoulder and hip
    widths) and whose volume is ``mass_kg · litres_per_kg``, re-posed onto the skeleton's rest pose.

    ``sex`` ('male' or 'female') fixes Anny's gender at 0 or 1; ``None`` fits it too. Height,
    weight, muscle, proportions and age (0.62-1.0, adult) are fitted by bounded least squares
    from :data:`ADULT_DEFAULT`; then a girth factor across the bones (within :data:`GIRTH_RANGE`)
    meets the volume where the phenotype alone does not. The result is deterministic, and
    :attr:`BodyMesh.rest_joints` are the skeleton's rest positions. The skeleton must hold the 21
    TotalCapture joints; its end sites, where present, size the head, hands and feet.

    ``prior`` (Anny parameters in [0, 1], e.g. a seeded draw) is the start of the fit and a
    regularizer on each parameter it names, of weight ``prior_weight`` (a number, or one per
    parameter; None = :data:`PRIOR_WEIGHTS`), replacing the pull of the age to
    :data:`ADULT_DEFAULT`, so that what the bones and the volume determine only weakly follows it. A ``gender`` in the prior with ``sex`` given fixes Anny's gender at that value,
    which must lie on the sex's side (< 0.5 male, > 0.5 female).
    """
    from scipy.optimize import least_squares

    data = data or load_body_data()
    missing = [n for n in TC_JOINTS if n not in skeleton.names]
    if missing:
        raise ValueError(f"skeleton lacks the TotalCapture joints {missing}")
    if sex not in (None, "male", "female"):
        raise ValueError(f"sex must be 'male', 'female' or None, got {sex!r}")
    prior = None if prior is None else {k: float(v) for k, v in prior.items()}
    fixed = {} if sex is None else {"gender": 0.0 if sex == "male" else 1.0}
    if prior is not None:
        unknown = set(prior) - set(ADULT_DEFAULT)
        if unknown or not all(0.0 <= v <= 1.0 for v in prior.values()):
            raise ValueError(f"prior: parameters of {sorted(ADULT_DEFAULT)} in [0, 1], got {prior}")
        if sex is not None and "gender" in prior:
            if (prior["gender"] < 0.5) != (sex == "male") or prior["gender"] == 0.5:
                raise ValueError(f"prior gender {prior['gender']} is not on the side of sex {sex!r}")
            fixed = {"gender": prior.pop("gender")}
        pw = prior_weight if prior_weight is not None else PRIOR_WEIGHTS
        prior_weight = {k: float(pw[k] if isinstance(pw, dict) else pw) for k in prior}
    free = ["height", "weight", "muscle", "proportions", "age"] + (["gender"] if sex is None else [])
    lower = [0.62 if k == "age" else 0.0 for k in free]
    target = float(mass_kg) * litres_per_kg

    def phen(x):
        return {**ADULT_DEFAULT, **fixed, **dict(zip(free, x))}

    x0 = np.clip([(prior or ADULT_DEFAULT).get(k, ADULT_DEFAULT[k]) for k in free], lower, 1.0)
    sol = least_squares(lambda x: _fit_residuals(data, phen(x), skeleton, target, prior, prior_weight), x0,
                        bounds=(lower, [1.0] * len(free)),
                        diff_step=1e-3, xtol=1e-6, ftol=1e-8)
    ph = {k: float(v) for k, v in phen(sol.x).items()}
    verts, joints = rest_shape(data, ph)
    girth = 1.0
    for _ in range(4):  # the volume scales about as girth²
        rest = repose(data, verts, joints, skeleton, girth)
        girth = float(np.clip(girth * np.sqrt(target / (mesh_volume(rest, data.faces) * 1e3)), *GIRTH_RANGE))
    rest = repose(data, verts, joints, skeleton, girth)
    return BodyMesh(rest, data.faces, data.dense_skin(), skeleton, ph, joints, girth)
