"""Retargeting any BVH-like motion onto a target skeleton, resampling and grounding.

Conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, Z up, quaternions w x y z,
column vectors, ``G_child = G_parent ⊗ L_child``. Both the source motion and the
target skeleton have world-aligned rest frames (BVH style): all-identity local
rotations give the skeleton's rest pose. The target's rest pose is a T-pose
facing +X (:func:`totalcap.sim.core.topology.default_skeleton`); the source's may be anything
(T-pose, A-pose, arms down, or the arbitrary rest of exporters that orient every
joint frame).

Joint maps
----------
A joint map is ``{target_joint: source_joint}``. A source name may list
alternatives separated by ``|`` (the first present is used) and may be
``"<Joint>.end"``: the BVH ``End Site`` child of ``<Joint>``, whatever the reader
called it. Source names are matched exactly, then without a namespace prefix
(``mixamorig:Hips`` matches ``Hips``), then case- and separator-insensitively, then
after the skeleton's common prefix (``Bip01 ``); the built-in maps of the common
exporters and the scoring that picks one are in :mod:`totalcap.sim.studio.joint_maps`.

Extra joints: an unmapped source joint on the chain between two mapped ones is not
dropped. Its rotation reaches the mapped joints below it through their source global
rotations; where it lies below a mapped spine, neck or head joint before the chain
branches (Unreal's ``spine_03`` and ``neck_02``), the deepest such joint's global
rotation drives that target joint, so the extra joints' rotations are multiplied into
the target bone. The report lists them in ``composed``.

Rest-pose correction
--------------------
For each mapped target joint ``j`` the rest directions from ``j`` to its nearest
mapped descendants are paired with the source's (a zero-length source bone, such
as CMU's ``lowerback`` or collars, is skipped down its chain; a Left/Right pair of
children counts as one direction, their difference, so that hip or shoulder
joints placed differently forward/down in the two skeletons do not tilt the
pelvis or chest). Then:

* two or more non-parallel directions (pelvis, chest): the target's global
  rotation is, per frame, the best-fit rotation (Kabsch) taking the target's rest
  directions onto the source's current ones;
* one direction (limb bones): a constant ``C_j = R_min(C_root·d_t → d_s) · C_root``,
  the shortest arc from the body-aligned frame, which keeps the bone's twist
  relative to the pelvis (an A-pose arm gets a rotation about the forward axis);
  per frame ``G_t = G_s · C_j``, then a swing-only fix turns the bone onto the
  source bone's current direction (from the source's own FK positions, so source
  joints the target lacks, such as CMU's ``lhand`` or extra spine segments, do not
  bend the target's bones away);
* none (zero-length end sites): ``C_j = C_parent``, ``G_t = G_s · C_j``;

and finally ``L = G_parentᵀ · G``. A T-pose target driven by an A-pose (or
arms-down) source standing in a T-pose gets identity local rotations.

Twist (``twist=``): a rest pose constrains each limb bone's direction but not its
twist about itself.

* ``"rest"``: the shortest arc above, nothing else. Right for an upright rest pose
  (T-pose, A-pose, arms down) whose data has anatomical twists.
* ``"hinges"``: then the thigh (upper arm) is turned about itself so that the shank
  (forearm) swings, over the motion, about the target's knee (elbow) flexion axis
  (from :mod:`totalcap.sim.studio.joint_limits`), as a hinge does; the child's own twist (forearm
  pronation) is kept. This undoes twists that a conversion parked in the upper arm
  (CMU) and rest poses that get a thigh's twist wrong; positions are unchanged.
  Needs about 5° of mean flexion to tell the axis, else the limb keeps its twist.
* ``"data"``: hinges, then every other single-direction bone's twist chosen, in
  closed form by coordinate descent, to make the target's local rotations of the
  bone and of its children smallest over the whole motion (maximum summed trace);
  a bone with no direction at all (a zero-length end site, Bandai's head and hands)
  gets the whole constant rotation that does so. For exporters whose rest pose is
  not a pose at all (Bandai-Namco: every bone along its parent's x axis, the pelvis
  lying on its side), where the shortest arc misses by up to 180° (a knee that
  bends backwards, a reversed hip). A genuine constant twist in such a clip (a head
  turned throughout) is lost.
* ``"auto"`` (default): ``"data"`` when the source's rest pose is not upright (its
  pelvis's up axis more than 30° from up), else ``"hinges"``.

Feet: the source's foot often ends at another landmark than the target's (CMU,
Bandai, Mixamo: the ball of the foot; the target: the toe tip, and a different
ankle height), so matching the ankle->toe directions tilts the target's foot. Each
foot is then turned about its lateral axis by one constant so that, over the
frames it stands (ankle slow and low), it is flat on average: its median
inclination is the target's rest inclination (``flatten_feet``).

Target joints the source lacks: inside a chain between mapped joints (spine
segments, a missing neck) their global rotation is slerped between the mapped
neighbours by rest length along the chain; otherwise (a leaf) they keep their
parent's rotation (identity local). End sites always get identity local
rotations. Source joints without a target are dropped and listed in the report.

Root translation: the source root's world trajectory scaled by the leg-length
ratio (thigh + shank, target over source), so the stride matches the target.

Then :func:`resample` (cubic splines, of the quaternions renormalised) to 60 fps, :func:`ground`
(one vertical shift per sequence, from the humanoid's sole corners, :func:`contact_points`)
and :func:`lift_toes` (the front of a foot longer than the source's ankle-to-ball turned up
out of the floor, no lower than the source's toes, :func:`toe_clearance`: lifted only to the
bare floor, a swinging tip would graze and slide along it); :func:`prepare_motion` does all
of them.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, UserError
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton, local_from_global
from totalcap.sim.studio.joint_maps import JOINT_MAPS, NameLookup, detect_scheme

# Built-in joint maps, name lookup and scheme detection: totalcap.sim.studio.joint_maps


@dataclass
class RetargetReport:
    """What :func:`retarget` did.

    Attributes:
        scheme: the built-in map used ('cmu', 'mixamo', ...) or 'user'.
        mapped: ``{target joint: source joint}`` actually used.
        missing: target joints (end sites included) with no source joint.
        dropped: source joints (end sites excluded) that drive no target joint (leaves the map
            does not name: fingers, props, twist bones).
        scale: root translation scale (target leg length / source leg length).
        composed: ``{source joint: target joint}`` of the unmapped source joints on the chain
            between two mapped ones, whose rotations are composed into that target joint
            (see "Extra joints" in the module docstring).
    """

    scheme: str
    mapped: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    scale: float = 1.0
    composed: dict[str, str] = field(default_factory=dict)

    def summary(self) -> str:
        return (f"scheme {self.scheme}: {len(self.mapped)} joints mapped, missing {self.missing or 'none'}, "
                f"composed {self.composed or 'none'}, dropped {self.dropped or 'none'}, root scale {self.scale:.3f}")


def load_joint_map(path) -> dict[str, str]:
    """Read a user joint map: JSON ``{"TargetJoint": "SourceJoint", ...}`` or a text file of two
    whitespace/comma-separated columns ``TargetJoint SourceJoint`` per line (``#`` starts a comment).

    Raises :class:`~totalcap.sim.core.errors.FormatError` naming the line of a malformed entry.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise UserError(f"cannot read joint map {path}: {e.strerror}") from None
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise FormatError(path, e.lineno, f"invalid JSON: {e.msg}") from None
        out = {}
        for k, v in data.items():
            if not isinstance(v, str) or not v.strip():
                line = next((i + 1 for i, ln in enumerate(text.splitlines()) if f'"{k}"' in ln), None)
                raise FormatError(path, line, f"{k}: source joint must be a non-empty string, got {v!r}")
            out[str(k)] = v.strip()
        return out
    out: dict[str, str] = {}
    for i, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p for p in re.split(r"[\s,]+", line) if p]
        if len(parts) != 2:
            raise FormatError(path, i, f"expected two columns 'TargetJoint SourceJoint', got {len(parts)}: {raw!r}")
        if parts[0] in out:
            raise FormatError(path, i, f"{parts[0]}: target joint mapped twice")
        out[parts[0]] = parts[1]
    if not out:
        raise FormatError(path, None, "empty joint map")
    return out


# ---------------------------------------------------------------------------
# Rotation helpers (vectorised)
# ---------------------------------------------------------------------------
def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation matrices R (..., 3, 3) minimising Σ |R a_k - b_k|²; a, b (..., K, 3) unit vectors."""
    H = np.einsum("...ki,...kj->...ij", b, a)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1
    D[..., 1, 1] = 1
    D[..., 2, 2] = d
    return U @ D @ Vt


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n == 0, 1.0, n)


# ---------------------------------------------------------------------------
# Retargeting
# ---------------------------------------------------------------------------
def _mapped_descendants(target: Skeleton, j: int, mapped: dict[int, int]) -> list[int]:
    """For each child of ``j``, the nearest mapped joint down a single-child chain (or the child's subtree)."""
    out = []
    for c in target.children(j):
        k = c
        while k not in mapped:
            kids = target.children(k)
            if len(kids) != 1:
                k = None
                break
            k = kids[0]
        if k is not None:
            out.append(k)
    return out


def _leg_length(skel: Skeleton, idx: dict[str, int | None], rest: np.ndarray) -> float | None:
    tot, n = 0.0, 0
    for side in ("Left", "Right"):
        chain = [idx.get(f"{side}UpLeg"), idx.get(f"{side}Leg"), idx.get(f"{side}Foot")]
        if any(c is None for c in chain):
            continue
        tot += np.linalg.norm(rest[chain[1]] - rest[chain[0]]) + np.linalg.norm(rest[chain[2]] - rest[chain[1]])
        n += 1
    return tot / n if n else None


def _skew(k: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])


def _hinge_axis(joint: str, bone: np.ndarray) -> np.ndarray | None:
    """The local flexion axis (signed, unit) of a hinge-like joint from :mod:`totalcap.sim.studio.joint_limits`: apart
    from the axis along the ``bone`` (its twist, e.g. forearm pronation), one axis with a range over
    1.5 rad and the other under 0.7 rad (knees, elbows); None otherwise."""
    from totalcap.sim.studio.joint_limits import JOINT_LIMITS, LIMIT_EULER_ORDER, limits_array

    if joint not in JOINT_LIMITS:
        return None
    b = limits_array(joint)
    rng = b[:, 1] - b[:, 0]
    along = "xyz"[int(np.argmax(np.abs(bone)))]
    rng[LIMIT_EULER_ORDER.index(along)] = 0.0
    k = int(np.argmax(rng))
    if rng[k] < 1.5 or np.any(np.delete(rng, [k, LIMIT_EULER_ORDER.index(along)]) > 0.7):
        return None
    h = np.zeros(3)
    h["xyz".index(LIMIT_EULER_ORDER[k])] = np.sign(b[k].sum()) or 1.0
    return h


def _fix_hinges(target: Skeleton, pairs: dict, G_t: np.ndarray, have: np.ndarray) -> set[int]:
    """Twist the bone above each hinge (thigh above the knee, upper arm above the elbow) about its own
    rest axis, in place, so that the child bone swings about the target's flexion axis: the child's
    direction in the parent's frame, ``u(t)``, turns about ``a ∝ Σ k × u(t)``, which is made the
    flexion axis (:func:`_hinge_axis`). The child's own twist (forearm pronation) is untouched.
    Returns the bones so turned."""
    done = set()
    for h in range(target.num_joints):
        p = target.parents[h]
        if p <= 0 or not (have[h] and have[p]) or len(pairs.get(p, [])) != 1 or len(pairs.get(h, [])) != 1:
            continue
        k, kh = pairs[p][0][0], pairs[h][0][0]
        axis = _hinge_axis(target.names[h], kh)
        if axis is None or abs(k @ kh) < 0.99:               # not a hinge, or the limb is bent at rest
            continue
        kh = kh * np.sign(k @ kh)
        u = np.einsum("tji,tj->ti", G_t[:, p], np.einsum("tij,j->ti", G_t[:, h], kh))   # child dir, parent frame
        a = np.cross(k, u).mean(0)
        if np.linalg.norm(a) < np.sin(np.deg2rad(5.0)):      # too little flexion to tell the axis
            continue
        a /= np.linalg.norm(a)
        hp = axis - (axis @ k) * k
        if np.linalg.norm(hp) < 1e-6:
            continue
        hp /= np.linalg.norm(hp)
        th = np.arctan2(np.cross(hp, a) @ k, hp @ a)          # a = R(k, th) hp
        G_t[:, p] = G_t[:, p] @ cv.quat_to_mat(cv.axis_angle_to_quat(k, np.array(th)))
        done.add(p)
    return done


def _fix_twists(target: Skeleton, mapped: dict[int, int], pairs: dict, G_t: np.ndarray, have: np.ndarray,
                passes: int = 4) -> None:
    """Turn single-direction bones about their own axis (in place, ``G_t (T, J, 3, 3)``): first the
    bones above hinges (:func:`_fix_hinges`), then the others by coordinate descent to make the
    target's local rotations smallest; see the module docstring."""
    hinged = _fix_hinges(target, pairs, G_t, have)
    free = [j for j in sorted(mapped) if have[j] and len(pairs[j]) <= 1 and j != 0 and j not in hinged]

    def anc(j):
        a = target.parents[j]
        while a >= 0 and not have[a]:
            a = target.parents[a]
        return a

    kids = {j: [] for j in range(target.num_joints)}
    for j in range(target.num_joints):
        if have[j] and j != 0:
            a = anc(j)
            if a >= 0:
                kids[a].append(j)
    base = {j: G_t[:, j].copy() for j in free}
    for _ in range(passes):
        for j in free:
            G0 = base[j]
            X = np.zeros((3, 3))
            a = anc(j)
            if a >= 0:
                X += np.einsum("tji,tjk->ik", G_t[:, a], G0)          # Σ G_aᵀ G0
            for c in kids[j]:
                X += np.einsum("tji,tjk->ik", G_t[:, c], G0)          # Σ G_cᵀ G0
            if pairs[j]:      # turn about the bone: max of A sinθ − B cosθ
                k = pairs[j][0][0]
                K = _skew(k)
                th = float(np.arctan2(np.trace(X @ K), -np.trace(X @ K @ K)))
                R = cv.quat_to_mat(cv.axis_angle_to_quat(k, np.array(th)))
            else:             # no direction at all (zero-length end site): any rotation, max tr(X R)
                U, _, Vt = np.linalg.svd(X)
                D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
                R = Vt.T @ D @ U.T
            G_t[:, j] = G0 @ R


_FEET = ("LeftFoot", "RightFoot")


def _foot_rest_differs(target: Skeleton, mapped: dict[int, int], pairs: dict, C: dict, tol_deg: float = 2.0) -> bool:
    """Whether a foot's rest direction (ankle -> toe) is inclined differently (in the body frame) in the
    source than in the target."""
    for n in _FEET:
        if n not in target.names:
            continue
        j = target.index(n)
        if j in mapped and len(pairs.get(j, [])) == 1:
            dt, ds, _ = pairs[j][0]
            e_t = np.arcsin(np.clip(dt[2], -1, 1))
            e_s = np.arcsin(np.clip((C[0].T @ ds)[2], -1, 1))
            if abs(e_t - e_s) > np.deg2rad(tol_deg):
                return True
    return False


def _flatten_feet(target: Skeleton, Gq: np.ndarray, root: np.ndarray, fps: float, mapped: dict) -> dict:
    """Turn each foot (in place, ``Gq (T, J, 4)``) about its lateral axis so that, over the frames it
    stands (ankle slow, < 0.2 m/s, and low, within 3 cm of its 20th height percentile), its median
    inclination (ankle -> toe end site) is the target's rest inclination. Returns {foot: degrees}."""
    T = Gq.shape[0]
    pos = np.empty((T, target.num_joints, 3))
    for j, p in enumerate(target.parents):
        pos[:, j] = root if p < 0 else pos[:, p] + cv.quat_rotate(Gq[:, p], target.offsets[j])
    out = {}
    for n in _FEET:
        if n not in target.names or target.index(n) not in mapped:
            continue
        f = target.index(n)
        toes = [c for c in target.children(f) if target.names[c] in target.end_sites]
        if len(toes) != 1:
            continue
        d = _unit(target.offsets[toes[0]])
        lat = np.cross([0.0, 0.0, 1.0], d)
        if np.linalg.norm(lat) < 1e-6:
            continue
        lat /= np.linalg.norm(lat)
        a = pos[:, f]
        speed = np.linalg.norm(np.gradient(a, axis=0), axis=-1) * fps if T > 1 else np.zeros(T)
        z = a[:, 2]
        stand = (speed < 0.2) & (z < np.percentile(z, 20) + 0.03)
        if stand.sum() < max(5, 0.05 * T):
            continue
        v = cv.quat_rotate(Gq[:, f], d)
        e = np.arcsin(np.clip(v[:, 2] / np.linalg.norm(v, axis=-1), -1, 1))
        delta = float(np.median(e[stand]) - np.arcsin(np.clip(d[2], -1, 1)))
        Gq[:, f] = cv.quat_mul(Gq[:, f], cv.axis_angle_to_quat(lat, np.array(delta)))
        out[n] = float(np.degrees(delta))
    return out


def retarget(src: Motion, target: Skeleton | None = None, joint_map: dict | None = None, *,
             twist: str = "auto", flatten_feet: bool | None = None) -> tuple[Motion, RetargetReport]:
    """Retarget ``src`` onto ``target`` (default ``totalcap.sim.core.topology.default_skeleton(1.75)``).

    Args:
        src: source motion (metres, Z up, any rest pose, any fps).
        target: target skeleton (world-aligned rest frames; T-pose for the default).
        joint_map: ``{target joint: source joint}``; None detects a built-in scheme
            from the source names (:func:`detect_scheme`).
        twist: 'auto', 'rest', 'hinges' or 'data': where bone twists come from (see "Twist" in
            the module docstring).
        flatten_feet: turn each foot about its lateral axis by the constant that makes it flat,
            on average, while it stands (see "Feet" in the module docstring); None (default): when
            the rest pose is not upright or the source's rest foot (ankle to its toe joint) is
            inclined differently from the target's (another landmark: ball vs toe tip).

    Returns:
        ``(motion, report)``: the motion on ``target`` at the source's fps, root
        translation scaled by the leg-length ratio (not yet grounded), and a
        :class:`RetargetReport`. See the module docstring for the method.
    """
    if target is None:
        from totalcap.sim.core.topology import default_skeleton

        target = default_skeleton(1.75)
    scheme, joint_map = _resolve_map(src, target, joint_map)
    mapped = _map_joints(src, target, joint_map)
    rest_t = target.rest_positions()
    rest_s = src.skeleton.rest_positions()
    P_s, G_s = src.fk()
    eps = 1e-6 * max(src.skeleton.height(), 1e-9)
    pairs = _rest_pairs(target, mapped, rest_t, rest_s, eps)
    C = _rest_corrections(target, mapped, pairs)
    composed, drive = _composed(src.skeleton, target, mapped)
    G_t, have = _mapped_globals(target, mapped, pairs, C, P_s, cv.quat_to_mat(G_s), eps, drive)
    if twist not in ("auto", "rest", "hinges", "data"):
        raise ValueError(f"twist must be 'auto', 'rest', 'hinges' or 'data', got {twist!r}")
    upright = bool((C[0] @ np.array([0.0, 0.0, 1.0]))[2] >= np.cos(np.deg2rad(30.0)))
    if twist == "auto":
        twist = "hinges" if upright else "data"
    if twist == "hinges":
        _fix_hinges(target, pairs, G_t, have)
    elif twist == "data":
        _fix_twists(target, mapped, pairs, G_t, have)
    Gq = cv.mat_to_quat(G_t)
    _fill_missing(target, Gq, have, rest_t)
    scale = _root_scale(src, target, mapped, rest_t, rest_s)
    root = scale * P_s[:, mapped[0]]
    if flatten_feet is None:
        flatten_feet = not upright or _foot_rest_differs(target, mapped, pairs, C)
    flattened = _flatten_feet(target, Gq, root, src.fps, mapped) if flatten_feet else {}
    for j in range(target.num_joints):              # end sites: identity local -> parent's global
        if target.names[j] in target.end_sites:
            Gq[:, j] = Gq[:, target.parents[j]]
    local = cv.quat_fix_sign(cv.quat_normalize(local_from_global(target, Gq)), axis=0)
    report = _report(scheme, src, target, mapped, scale, composed)
    meta = dict(src.meta)
    meta["retarget"] = {"scheme": scheme, "scale": float(scale), "missing": report.missing, "dropped": report.dropped,
                        "composed": report.composed, "foot_pitch_deg": flattened, "twist": twist}
    return Motion(target, root, local, src.fps, name=src.name, meta=meta), report


def _report(scheme: str, src: Motion, target: Skeleton, mapped: dict[int, int], scale: float,
            composed: dict[str, str] | None = None) -> RetargetReport:
    """The :class:`RetargetReport` of a mapping: the joints mapped, the target's missing, the
    source's composed and dropped ones (end sites aside), the root scale."""
    used = set(mapped.values())
    composed = dict(composed or {})
    return RetargetReport(
        scheme=scheme,
        mapped={target.names[j]: src.skeleton.names[s] for j, s in sorted(mapped.items())},
        missing=[n for j, n in enumerate(target.names) if j not in mapped],
        dropped=[n for i, n in enumerate(src.skeleton.names)
                 if i not in used and n not in src.skeleton.end_sites and n not in composed],
        scale=float(scale),
        composed=composed,
    )


_COMPOSE_INTO = ("Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head")
"""Target joints whose rotation is taken from the deepest source joint composed into them."""


def _source_path(parents, m: int, s: int) -> list[int] | None:
    """The source joints strictly between ``s`` and its descendant ``m``, top-down; None when ``m``
    is not below ``s``."""
    out, k = [], int(parents[m])
    while k >= 0 and k != s:
        out.append(k)
        k = int(parents[k])
    return out[::-1] if k == s else None


def _composed(src_sk: Skeleton, target: Skeleton, mapped: dict[int, int]) -> tuple[dict[str, str], dict[int, int]]:
    """``({source joint: target joint}, {target joint index: source joint index})``: the unmapped
    source joints on the chains from each mapped joint ``j`` to its mapped descendants. Those on
    every such chain (the segment below ``j`` before it branches: Unreal's ``spine_03``,
    ``neck_02``, CMU's ``lhand``) are composed into ``j``; for a spine, neck or head joint the
    deepest of them then drives ``j``'s rotation (second dict). Those on one chain only (CMU's
    ``LHipJoint``, ``lowerneck``) are composed into that chain's mapped joint, whose source global
    rotation includes theirs."""
    used = set(mapped.values())
    into: dict[str, str] = {}
    drive: dict[int, int] = {}
    for j, s in sorted(mapped.items()):
        kids = _mapped_descendants(target, j, mapped)
        paths = [(m, p) for m in kids if (p := _source_path(src_sk.parents, mapped[m], s)) is not None]
        if not paths:
            continue
        common = []
        for nodes in zip(*(p for _, p in paths)):
            if len(set(nodes)) != 1 or nodes[0] in used:
                break
            common.append(nodes[0])
        for m, p in paths:
            for k in p:
                if k not in used and src_sk.names[k] not in src_sk.end_sites:
                    into.setdefault(src_sk.names[k], target.names[j] if k in common else target.names[m])
        if common and target.names[j] in _COMPOSE_INTO:
            drive[j] = common[-1]
    return into, drive


def _resolve_map(src: Motion, target: Skeleton, joint_map: dict | None) -> tuple[str, dict]:
    """``(scheme, joint_map)``: the built-in map detected from the source names when ``joint_map``
    is None, else the given one (its scheme's name if it is a built-in map, 'user' otherwise;
    UserError when it names joints the target lacks)."""
    if joint_map is None:
        scheme = detect_scheme(src.skeleton)
        return scheme, JOINT_MAPS[scheme]
    scheme = next((k for k, v in JOINT_MAPS.items() if v is joint_map), "user")
    unknown = sorted(set(joint_map) - set(target.names))
    if unknown:
        raise UserError(f"joint map names target joints {unknown} that the target skeleton lacks "
                        f"(it has {list(target.names)})")
    return scheme, joint_map


def _map_joints(src: Motion, target: Skeleton, joint_map: dict) -> dict[int, int]:
    """``{target joint index: source joint index}`` of the map's joints found in the source
    (:class:`~totalcap.sim.studio.joint_maps.NameLookup`); UserError when the target root maps to none."""
    look = NameLookup(src.skeleton)
    mapped: dict[int, int] = {}
    for tname, spec in joint_map.items():
        if tname not in target.names:
            continue
        s = look.find(spec)
        if s is not None:
            mapped[target.index(tname)] = s
    if 0 not in mapped:
        raise UserError(f"the target root {target.names[0]!r} maps to no source joint "
                        f"(map says {joint_map.get(target.names[0])!r}; source has {list(src.skeleton.names)[:10]}...)")
    return mapped


def _rest_ends(target: Skeleton, j: int, mapped: dict[int, int], rest_t: np.ndarray, rest_s: np.ndarray,
               eps: float) -> list[int]:
    """The mapped descendants of target joint ``j`` its rest directions point to: a zero-length
    source bone (CMU's lowerback, collars) is skipped down its chain."""
    ends = []
    for m in _mapped_descendants(target, j, mapped):
        while np.linalg.norm(rest_s[mapped[m]] - rest_s[mapped[j]]) <= eps:
            nxt = _mapped_descendants(target, m, mapped)
            if len(nxt) != 1:
                m = None
                break
            m = nxt[0]
        if m is not None and np.linalg.norm(rest_t[m] - rest_t[j]) > 1e-9:
            ends.append(m)
    return ends


def _rest_pairs(target: Skeleton, mapped: dict[int, int], rest_t: np.ndarray, rest_s: np.ndarray,
                eps: float) -> dict[int, list[tuple[np.ndarray, np.ndarray, tuple[int, int | None]]]]:
    """Per mapped joint, its rest directions ``(target unit vector, source unit vector, (a, b))``
    to its mapped descendants (:func:`_rest_ends`): from the joint to ``a``, or, for a Left/Right
    pair of children, from ``b`` to ``a`` (the lateral axis), so landmarks placed differently
    forward/down in the two skeletons (CMU's hip joints) do not tilt the pelvis or chest."""
    pairs = {}
    for j in mapped:
        ends = _rest_ends(target, j, mapped, rest_t, rest_s, eps)
        vecs = []
        used = set()
        for m in ends:
            nm = target.names[m]
            mate = nm.replace("Left", "Right", 1) if nm.startswith("Left") else None
            mi = next((e for e in ends if mate and target.names[e] == mate), None)
            if mi is not None:
                vecs.append((m, mi))
                used |= {m, mi}
        vecs += [(m, None) for m in ends if m not in used]
        lst = []
        for a, b in vecs:
            dt = rest_t[a] - (rest_t[b] if b is not None else rest_t[j])
            ds = rest_s[mapped[a]] - (rest_s[mapped[b]] if b is not None else rest_s[mapped[j]])
            if np.linalg.norm(dt) > 1e-9 and np.linalg.norm(ds) > eps:
                lst.append((_unit(dt), _unit(ds), (a, b)))
        pairs[j] = lst
    return pairs


def _spans_plane(lst) -> bool:
    """Whether rest directions ``lst`` (of :func:`_rest_pairs`) fix a rotation (two independent ones)."""
    if len(lst) < 2:
        return False
    A = np.array([p[0] for p in lst])
    return np.linalg.matrix_rank(A, tol=1e-3) >= 2


def _rest_corrections(target: Skeleton, mapped: dict[int, int], pairs: dict) -> dict[int, np.ndarray]:
    """The constant rest-pose corrections ``C_j (3, 3)`` of the mapped joints (the source's rest
    directions onto the target's: Kabsch with two or more, the least rotation with one, the
    nearest corrected ancestor's with none; the root's first)."""
    C: dict[int, np.ndarray] = {}
    root_pairs = pairs[0]
    if _spans_plane(root_pairs):
        C[0] = _kabsch(np.array([p[0] for p in root_pairs]), np.array([p[1] for p in root_pairs]))
    elif root_pairs:
        C[0] = cv.quat_to_mat(cv.rotation_between(root_pairs[0][0], root_pairs[0][1]))
    else:
        C[0] = np.eye(3)
    for j in range(1, target.num_joints):
        if j not in mapped:
            continue
        lst = pairs[j]
        if _spans_plane(lst):
            C[j] = _kabsch(np.array([p[0] for p in lst]), np.array([p[1] for p in lst]))
        elif lst:
            C[j] = cv.quat_to_mat(cv.rotation_between(C[0] @ lst[0][0], lst[0][1])) @ C[0]
        else:
            a = target.parents[j]
            while a >= 0 and a not in C:
                a = target.parents[a]
            C[j] = C[a] if a >= 0 else C[0]
    return C


def _mapped_globals(target: Skeleton, mapped: dict[int, int], pairs: dict, C: dict, P_s: np.ndarray,
                    Gs_m: np.ndarray, eps: float, drive: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(G_t (T, Jt, 3, 3), have (Jt,))``: per-frame global rotations of the mapped joints (end
    sites aside) and which joints have one. Two or more rest directions: Kabsch of the source's
    per-frame directions; otherwise the source's global (of ``drive[j]``, the deepest composed
    joint, where given) times ``C_j``, turned so the one direction points where the source's bone
    does."""
    T, Jt = len(P_s), target.num_joints
    G_t = np.tile(np.eye(3), (T, Jt, 1, 1))
    have = np.zeros(Jt, bool)
    for j in sorted(mapped):
        if target.names[j] in target.end_sites:
            continue
        s = mapped[j]
        lst = pairs[j]
        if _spans_plane(lst):
            dirs_s = np.stack([_unit(P_s[:, mapped[a]] - (P_s[:, mapped[b]] if b is not None else P_s[:, s]))
                               for _, _, (a, b) in lst], axis=1)                                    # (T, K, 3)
            dirs_t = np.broadcast_to(np.array([p[0] for p in lst]), dirs_s.shape)
            G = _kabsch(dirs_t, dirs_s)
        else:
            G = Gs_m[:, (drive or {}).get(j, s)] @ C[j]
            if lst:
                dt, _, (m, mb) = lst[0]
                cur = G @ dt
                want = P_s[:, mapped[m]] - (P_s[:, mapped[mb]] if mb is not None else P_s[:, s])
                ok = np.linalg.norm(want, axis=-1) > eps
                fix = cv.quat_to_mat(cv.rotation_between(cur, np.where(ok[:, None], want, cur)))
                G = fix @ G
        G_t[:, j] = G
        have[j] = True
    return G_t, have


def _fill_missing(target: Skeleton, Gq: np.ndarray, have: np.ndarray, rest_t: np.ndarray) -> None:
    """Global quaternions ``Gq (T, Jt, 4)`` (in place) of the joints without one (end sites
    aside): slerped inside a chain between the nearest ancestor and the single-child descendant
    that have one, by rest length along it; else the ancestor's. Sets ``have``."""
    T = len(Gq)
    for j in range(target.num_joints):
        if have[j] or target.names[j] in target.end_sites:
            continue
        a = target.parents[j]
        while a >= 0 and not have[a]:
            a = target.parents[a]
        d = j
        chain_len_to_j = np.linalg.norm(rest_t[j] - rest_t[a]) if a >= 0 else 0.0
        while not have[d]:
            kids = [c for c in target.children(d) if target.names[c] not in target.end_sites]
            if len(kids) != 1:
                d = None
                break
            d = kids[0]
        if a >= 0 and d is not None:
            # fraction by rest length along the chain a -> ... -> d
            seg = []
            k = d
            while k != a:
                seg.append(np.linalg.norm(target.offsets[k]))
                k = target.parents[k]
            total = sum(seg)
            w = chain_len_to_j / total if total > 0 else 0.5
            Gq[:, j] = cv.quat_slerp(Gq[:, a], Gq[:, d], np.full(T, w))
        elif a >= 0:
            Gq[:, j] = Gq[:, a]
        have[j] = True


def _root_scale(src: Motion, target: Skeleton, mapped: dict[int, int], rest_t: np.ndarray,
                rest_s: np.ndarray) -> float:
    """The root translation's scale: the leg-length ratio target / source, or without mapped legs
    the ratio of the summed mapped bone lengths (1 when the source has none)."""
    tnames = {n: i for i, n in enumerate(target.names)}
    src_idx = {target.names[j]: s for j, s in mapped.items()}
    lt = _leg_length(target, tnames, rest_t)
    ls = _leg_length(src.skeleton, src_idx, rest_s)
    if lt and ls:
        return lt / ls
    num = den = 0.0
    for j, s in mapped.items():
        p = target.parents[j]
        if p in mapped:
            num += np.linalg.norm(rest_t[j] - rest_t[p])
            den += np.linalg.norm(rest_s[s] - rest_s[mapped[p]])
    return num / den if den > 0 else 1.0


def resample(motion: Motion, fps: float = 60.0) -> Motion:
    """Resample ``motion`` to ``fps`` frames per second over the same duration.

    Rotations ``(T, J, 4)`` w x y z: a cubic spline through the source frames of each
    quaternion component (signs aligned along time), renormalised; root ``(T, 3)``
    metres: a cubic spline (with fewer than 4 source frames: slerp and linear). Both are
    exact at the source frames and have continuous first and second derivatives, so the
    simulated accelerometers and gyros see no artefact of the source's frame rate (slerp between
    the two nearest source frames keeps the angular velocity constant between source frames
    and jumps it at each, which the accelerometers read as peaks).
    Output frame ``i`` is at time ``i / fps`` from the first source frame; the last
    output frame is the last one not after the source's end.
    """
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    T = motion.num_frames
    if T < 2 or abs(motion.fps - fps) < 1e-9:
        return replace(motion, fps=float(fps))
    n = int(np.floor(motion.duration * fps + 1e-6)) + 1
    t = np.arange(n) / fps
    q = cv.quat_fix_sign(motion.local_quat, axis=0)
    ts = np.arange(T) / motion.fps
    if T >= 4:
        from scipy.interpolate import CubicSpline

        tc = np.minimum(t, ts[-1])
        root = CubicSpline(ts, motion.root_pos, axis=0)(tc)
        lq = cv.quat_normalize(CubicSpline(ts, q, axis=0)(tc))
    else:
        x = t * motion.fps
        i0 = np.clip(np.floor(x + 1e-9).astype(int), 0, T - 2)
        w = np.clip(x - i0, 0.0, 1.0)
        root = np.stack([np.interp(t, ts, motion.root_pos[:, k]) for k in range(3)], -1)
        lq = cv.quat_slerp(q[i0], q[i0 + 1], np.broadcast_to(w[:, None], (n, q.shape[1])))
    meta = dict(motion.meta)
    meta.setdefault("fps_source", motion.fps)
    return replace(motion, root_pos=root, local_quat=cv.quat_fix_sign(lq, axis=0), fps=float(fps), meta=meta)


def foot_sole(skel: Skeleton, foot: str) -> np.ndarray:
    """The sole corners ``(K, 3)`` (metres, in the rest frame of joint ``foot``, ankle at the origin) of
    the humanoid's foot mesh on ``skel`` (:mod:`totalcap.sim.studio.humanoid`: heel behind the ankle, toe tip at the
    ``<Side>Toe_End`` end site, sole at its height; standing height = the rest pose's vertical extent):
    the points that touch the floor first, whatever the foot's pitch and roll."""
    from totalcap.sim.studio.humanoid import _foot_geom, _toe_offset

    rest = skel.rest_positions()
    H = float(rest[:, 2].max() - rest[:, 2].min())
    side = foot[:-len("Foot")]
    v = _foot_geom(_toe_offset(skel, side, H), H).vert
    return v[v[:, 2] <= v[:, 2].min() + 1e-9]


def contact_points(motion: Motion) -> np.ndarray:
    """Foot contact points ``(T, K, 3)`` metres: the sole corners of the humanoid's feet.

    On a skeleton with ``LeftFoot``/``RightFoot`` joints: the toe end sites below each foot
    and the corners of the sole of the humanoid's foot mesh (:func:`foot_sole`: heel corners
    behind the ankle, toe corners at the tip, at the toe end site's height; without a toe
    end site the humanoid's default foot proportions), moved with the foot. These are the
    body's lowest geometry in stance, so a rule that keeps them at or above the floor keeps
    the humanoid's feet out of it. Other skeletons: every joint.
    """
    pos, gq = motion.fk()
    sk = motion.skeleton
    pts = []
    for n in _FEET:
        if n not in sk.names:
            continue
        f = sk.index(n)
        pts += [pos[:, c] for c in range(sk.num_joints) if sk.names[c] in sk.end_sites and _descends(sk, c, f)]
        sole = foot_sole(sk, n)
        pts += list(np.moveaxis(pos[:, f, None] + cv.quat_rotate(gq[:, f, None], sole[None]), 1, 0))
    return np.stack(pts, 1) if pts else pos


def _descends(sk: Skeleton, c: int, a: int) -> bool:
    while c >= 0:
        if c == a:
            return True
        c = sk.parents[c]
    return False


def ground(motion: Motion, percentile: float = 2.0, still_speed: float = 0.15, stance_percentile: float = 20.0
           ) -> Motion:
    """Shift the whole sequence vertically (one constant, never per frame, so jumps stay
    jumps) so the feet stand on z = 0, not in it.

    Per frame, the lowest foot contact point (:func:`contact_points`: the toe tips and the
    corners of the humanoid's soles, heels behind the ankle included) and its speed are
    found. The floor is the ``stance_percentile``-th percentile of that point's height over
    the frames where it is still (slower than ``still_speed`` m/s: a foot standing), so the
    body's lowest geometry is at or above the floor in most stance frames, heel strikes
    included (the toe-offs' fronts are :func:`lift_toes`'s), and the rest are at most the
    stance height's spread below it; a low percentile rather than the minimum, because a
    recording's floor drifts (CMU 131_01: about 4 cm over the clip) and a few frames are
    bad, and not the median, which leaves half the stance frames in the floor. Flight phases
    are not still and do not count. With fewer
    than 5 % still frames (or 5 frames) the ``percentile``-th percentile of the lowest point
    over all frames is used instead. The shift is in ``meta['ground_shift_m']``.
    """
    cp = contact_points(motion)
    T = cp.shape[0]
    k = np.argmin(cp[..., 2], axis=1)
    low = cp[np.arange(T), k, 2]
    if T > 1:
        vel = np.gradient(cp, axis=0) * motion.fps                  # (T, K, 3)
        speed = np.linalg.norm(vel[np.arange(T), k], axis=-1)
        still = speed < still_speed
    else:
        still = np.ones(T, bool)
    if still.sum() >= max(5, 0.05 * T):
        floor = float(np.percentile(low[still], stance_percentile))
    else:
        floor = float(np.percentile(low, percentile))
    meta = dict(motion.meta)
    meta["ground_shift_m"] = -floor
    return replace(motion, root_pos=motion.root_pos - np.array([0.0, 0.0, floor]), meta=meta)


def lift_toes(motion: Motion, floor: float = 0.0, clearance: np.ndarray | None = None) -> Motion:
    """Turn each foot up about its lateral axis in the frames where its front (the toe end site
    and the humanoid's sole corners ahead of the ankle, :func:`foot_sole`) would be below
    ``floor`` (z, metres) plus ``clearance``, just enough to put its lowest point there.

    A target foot longer than the source's ankle-to-ball (every BVH foot with a toe joint)
    otherwise pushes its tip through the floor whenever the source rolls onto the ball (toe-off,
    crouches). ``clearance`` ``(T, 2)`` metres (>= 0, for ``LeftFoot``, ``RightFoot``; default 0)
    is how high above the floor the source's own toe landmark is in each frame: a tip lifted to
    the bare floor in swing would graze it, sliding, where the source's foot clears it. The foot
    is never turned past the pitch that would make that lowest point as high as the ankle allows
    (a flat foot), so the requirement is capped there. Only ``LeftFoot``/``RightFoot`` with a toe
    end site are touched.
    """
    sk = motion.skeleton
    pos, gq = motion.fk()
    lq = motion.local_quat.copy()
    T = motion.num_frames
    changed = False
    for side, n in enumerate(_FEET):
        if n not in sk.names:
            continue
        f = sk.index(n)
        toes = [c for c in sk.children(f) if sk.names[c] in sk.end_sites]
        if len(toes) != 1:
            continue
        d = sk.offsets[toes[0]]
        lat = np.cross([0.0, 0.0, 1.0], d)
        if np.linalg.norm(lat) < 1e-9:
            continue
        lat /= np.linalg.norm(lat)
        front = np.vstack([d, [v for v in foot_sole(sk, n) if v @ d > 0]])      # (K, 3) foot frame
        need = np.full(T, float(floor))
        if clearance is not None:
            flat = pos[:, f, 2] + front[:, 2].min()         # the lowest front point of a flat foot
            need = np.maximum(need, np.minimum(floor + np.asarray(clearance, float)[:, side], flat))
        v = cv.quat_rotate(gq[:, f, None], front[None])
        bad = pos[:, f, 2] + v[..., 2].min(1) < need - 1e-12
        if not np.any(bad):
            continue
        idx = np.flatnonzero(bad)
        g = gq[idx, f]

        def low_z(beta):     # foot turned toe-up by beta about its own lateral axis
            q = cv.quat_mul(g, cv.axis_angle_to_quat(np.broadcast_to(lat, (idx.size, 3)), -beta))
            return pos[idx, f, 2] + cv.quat_rotate(q[:, None], front[None])[..., 2].min(1), q

        lo, hi = np.zeros(idx.size), np.full(idx.size, np.pi / 2)
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            z, _ = low_z(mid)
            lo = np.where(z < need[idx], mid, lo)
            hi = np.where(z < need[idx], hi, mid)
        _, q = low_z(hi)
        parent = gq[idx, sk.parents[f]]
        lq[idx, f] = cv.quat_mul(cv.quat_conj(parent), q)
        changed = True
    if not changed:
        return motion
    return replace(motion, local_quat=cv.quat_fix_sign(lq, axis=0))


def toe_clearance(src: Motion, report: RetargetReport, fps: float, num_frames: int) -> np.ndarray | None:
    """How high ``(num_frames, 2)`` metres (Left, Right) the source's toe landmarks (the source joints
    mapped to ``<Side>Toe_End`` in ``report``) are above the source's floor, scaled by
    ``report.scale`` and resampled to ``fps`` (frame ``i`` at ``i / fps`` s), for :func:`lift_toes`.
    The floor is the lower of the two landmarks' 5th height percentiles; a foot without a landmark
    gets 0; None when neither has one."""
    pos, _ = src.fk()
    names = list(src.skeleton.names)
    z = [pos[:, names.index(report.mapped[f"{s}Toe_End"]), 2] if f"{s}Toe_End" in report.mapped else None
         for s in ("Left", "Right")]
    if all(v is None for v in z):
        return None
    floor = min(np.percentile(v, 5.0) for v in z if v is not None)
    ts = np.arange(src.num_frames) / src.fps
    t = np.arange(num_frames) / fps
    return np.stack([np.zeros(num_frames) if v is None else
                     report.scale * np.maximum(np.interp(t, ts, v) - floor, 0.0) for v in z], -1)


def prepare_motion(src: Motion, target: Skeleton, joint_map: dict | None = None, fps: float = 60.0,
                   clean: bool = True) -> tuple[Motion, RetargetReport]:
    """Clean the source (``clean``: :func:`totalcap.sim.studio.source_cleaning.clean_source`, its report
    in the result's ``meta['source_cleaning']``), retarget (:func:`retarget`), resample to ``fps``
    (:func:`resample`), ground (:func:`ground`) and keep the feet's fronts above the floor, no lower
    than the source's toes (:func:`lift_toes` with :func:`toe_clearance`)."""
    found = None
    if clean:
        from totalcap.sim.studio.source_cleaning import clean_source

        src, found = clean_source(src)
    m, rep = retarget(src, target, joint_map)
    g = ground(resample(m, fps))
    out = lift_toes(g, clearance=toe_clearance(src, rep, g.fps, g.num_frames))
    if found is not None:
        out = replace(out, meta={**out.meta, "source_cleaning": found.to_dict()})
    return out, rep
