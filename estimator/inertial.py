"""The inertial branch: IMU calibration, bone orientations and forward kinematics.

Frames and conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, radians, Z-up
internal world, quaternions **w x y z**, rotation matrices on column vectors.

Calibration relation (FORMATS.md), in the files' Vicon Y-up frame::

    R_bone_vicon = R_ref · R_imu · R_ibᵀ

``R_imu`` takes sensor-frame vectors to the Xsens global frame (Z up, its own
heading), ``R_ref`` takes the Xsens global frame to the Vicon world, ``R_ib`` is
the sensor's mounting on its bone. ``R_bone_vicon`` is the bone's global rotation
in the Vicon frame with the rest pose (T-pose) as identity, so the internal-frame
bone rotation is the conjugation ``G = YUP_TO_ZUP · R_bone_vicon · ZUP_TO_YUP``.
This module works with the **internal** calibration, as ``load_sequence`` returns
it (:func:`calibration_from_vicon`): ``G = R_ref_int · R_imu · R_ib_intᵀ`` with
``R_ref_int = YUP_TO_ZUP · R_ref = R_z(ψ)`` (both frames are vertical: one heading
ψ) and ``R_ib_int = YUP_TO_ZUP · R_ib`` (``R_b``: sensor -> bone frame, internal axes).

Calibration without files (:func:`calibrate_from_pose`)
-------------------------------------------------------
One static pose of known bone orientations ``G_c`` gives, per sensor, one
equation ``G_c = R_z(ψ) M_c R_bᵀ``: for *any* heading ψ there is a mount
``R_b = G_cᵀ R_z(ψ) M_c`` that fits exactly, so ψ is not observable from a static
pose (the ambiguity). A wrong ψ is not a harmless gauge: it turns each bone's
motion about the vertical (a forward bend becomes a side bend). ψ is therefore
found, in this order:

1. ``heading=`` given by the caller (radians);
2. ground-truth bone orientations of calibration frames, when given and the
   bones move during them: joint least squares over ψ and the 13 mounts;
3. the sensors themselves: the **knee hinge**. The knee flexes about the thigh's
   lateral axis, swinging the shank backward (towards the thigh's −X, both legs;
   see :mod:`totalcap.sim.studio.joint_limits`), and tibial twist does not move the shank's long
   axis; so ψ is the heading that makes the summed shank direction seen from the
   thigh point backward (:func:`knee_headings`, per leg, over the frames where that knee
   is bent ≥ 10°). Any motion with some knee flexion (walking, acting, range of motion)
   fixes ψ, the flexion sign resolving the 180° ambiguity; it is taken when a leg was
   bent for 0.5 s with a consistent direction and the two legs agree within 25°;
4. otherwise the documented assumption that the subject faced the Xsens global
   +X axis at calibration (ψ = ``facing``), with a warning, and
   ``info['heading_observable']`` False.

Then each thigh and shank sensor's own heading (a few degrees of magnetic
disturbance) is refined so that the knees move as hinges
(:func:`refine_hinge_headings`), the other sensors following the legs' mean
correction; then, with accelerations, every sensor's heading is refined on the kinematic chain
(:func:`refine_chain_headings`: adjacent segments' accelerations at their shared joint agree in
the world). The pose's bones come from the ground-truth orientations of the
calibration frames, else from their ground-truth positions (:func:`pose_from_positions`:
facing from hips and shoulders, limbs as they are), else the nominal pose. This relies
on the internal rest-identity frames facing +X (the reader's conversion of the real
files' bone frames, :func:`totalcap.sim.formats.totalcapture.gt_ori_to_internal`): read
with another bone frame, "backward" is the wrong axis and ψ comes out ~90° off.

Without ground truth the world's heading itself is the subject's: the pose's bones
are ``R_z(facing) · pose`` with ``facing`` (default 0: the subject faced +X during
the pose) given by the caller; the IMUs cannot see it.

Bones without a sensor (:func:`solve_pose`)
-------------------------------------------
Global rotations (rest = identity) of bones without a usable sensor follow
:data:`INTERPOLATED_CHAINS`: the joints strictly between the two ends of a chain
are slerped between the ends' rotations at ``t = k / n`` (Spine, Spine1, Spine2 at
1/4, 2/4, 3/4 from pelvis to sternum; Neck halfway between sternum and head).
Every other bone without a sensor (shoulders, hands, end sites, and a sensored
bone whose sensor is absent) takes its parent's rotation (local = identity).
A root without a sensor takes the first available of :data:`ROOT_FALLBACK`
(the sternum: a straight spine), else the identity.

With a learned bones model (``bones=``, :mod:`totalcap.estimator.bone_model`, the optional
``bones`` component of a :class:`~totalcap.estimator.model.TotalCaptureModel`) the bones
without a sensor take its correction of these rules, from all 13 sensored bones; the rules
stay the fallback (a sensor absent for the whole sequence, a frame without input) and the
baseline (``joints_rules``).

When the sequence has ground-truth orientations, the subject's posture of those bones is
measured on its calibration frames, as its bone lengths are (:func:`bone_posture`,
``estimate_sequence(bone_posture=)``): a constant offset per bone from what the rules (or the
bones model) give, which no sensor shows: where this body bends its spine, carries its shoulders
and holds its neck.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import ModalityUnavailable
from totalcap.sim.core.interpolation import slerp_at
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics, local_from_global
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_PARENTS, TC_SENSORS
from totalcap.sim.formats.totalcapture import (bone_calibration_from_internal, bone_calibration_to_internal,
                                               imu_calibration_to_internal, imu_calibration_to_vicon)

INTERPOLATED_CHAINS: tuple[tuple[str, str], ...] = (("Hips", "Spine3"), ("Spine3", "Head"))
"""(ancestor, descendant) bone pairs: joints strictly between them are slerped."""

ROOT_FALLBACK: tuple[str, ...] = ("Spine3",)
"""Bones whose rotation the root takes when it has no sensor, first available wins."""



def calibration_from_vicon(q_ref: np.ndarray, q_ib: np.ndarray, convention: str = "rest-identity",
                           sensors: tuple[str, ...] = TC_SENSORS) -> tuple[np.ndarray, np.ndarray]:
    """File-form calibration (Vicon Y-up, ``R_bone_vicon = R_ref R_imu R_ibᵀ``, w x y z, the bones in
    the frames of ``convention``: ``'rest-identity'``, the form ``ImuSimulator.calibration()``
    returns, or ``'tc-solved'``, the real files' and the generator's) -> the internal one:
    ``R_ref_int = YUP_TO_ZUP R_ref``, ``R_ib_int = C_b R_ib``
    (:func:`totalcap.sim.formats.totalcapture.bone_calibration_to_internal`), so that
    ``G = R_ref_int R_imu R_ib_intᵀ`` is the bone rotation in the Z-up frame (what
    ``load_sequence`` returns as ``calib_ref`` / ``calib_bone``)."""
    return imu_calibration_to_internal(q_ref), bone_calibration_to_internal(q_ib, sensors, convention)


def calibration_to_vicon(q_ref: np.ndarray, q_ib: np.ndarray, convention: str = "rest-identity",
                         sensors: tuple[str, ...] = TC_SENSORS) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`calibration_from_vicon` (for writing calib_imu_ref / calib_imu_bone files:
    ``convention='tc-solved'`` beside an orientation file in the real convention)."""
    return imu_calibration_to_vicon(q_ref), bone_calibration_from_internal(q_ib, sensors, convention)


def _qz(psi) -> np.ndarray:
    """Quaternion (w x y z) of a rotation by ``psi`` radians about Z."""
    psi = np.asarray(psi, float)
    return np.stack([np.cos(psi / 2), 0 * psi, 0 * psi, np.sin(psi / 2)], -1)


def _quat_mean(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Rotation average (Markley's eigenvector method) of unit quaternions along ``axis``; NaN rows ignored."""
    q = np.moveaxis(np.asarray(q, float), axis, -2)          # (..., N, 4)
    ok = np.all(np.isfinite(q), axis=-1, keepdims=True)
    q = np.where(ok, q, 0.0)
    M = np.einsum("...ni,...nj->...ij", q, q)
    _, v = np.linalg.eigh(M)
    return cv.quat_canonical(v[..., :, -1])


# ---------------------------------------------------------------------------
# Bone orientations
# ---------------------------------------------------------------------------
def bone_rotations(imu_quat: np.ndarray, q_ref: np.ndarray, q_ib: np.ndarray) -> np.ndarray:
    """Bone global rotations in the internal frame from IMU orientations and a calibration.

    Args:
        imu_quat: ``(T, S, 4)`` w x y z, sensor -> Xsens global (Z up). NaN propagates.
        q_ref: ``(S, 4)`` or ``(4,)`` w x y z, Xsens global -> internal world (internal
            convention, as ``Sequence.calib_ref``; see :func:`calibration_from_vicon`).
        q_ib: ``(S, 4)`` w x y z, sensor -> bone frame (internal convention, ``Sequence.calib_bone``).

    Returns:
        ``(T, S, 4)`` w x y z ``q_ref ⊗ q_imu ⊗ conj(q_ib)``: the bone's global rotation in the Z-up
        internal frame with the rest pose as identity (= ``YUP_TO_ZUP R_ref R_imu R_ibᵀ ZUP_TO_YUP``
        with the file-convention calibration).
    """
    imu_quat = np.asarray(imu_quat, float)
    if imu_quat.ndim != 3 or imu_quat.shape[-1] != 4:
        raise ValueError(f"imu_quat must be (T, S, 4), got {imu_quat.shape}")
    return cv.quat_mul(cv.quat_mul(np.asarray(q_ref, float), imu_quat), cv.quat_conj(np.asarray(q_ib, float)))


def fill_gaps(quat: np.ndarray, valid: np.ndarray | None = None, acc: np.ndarray | None = None,
              drop_repeats: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Fill lost IMU samples by slerp between the nearest valid samples of the same sensor.

    Args:
        quat: ``(T, S, 4)`` w x y z. A sample is lost where ``valid`` is False, where it has a
            non-finite or zero-norm quaternion, or (``drop_repeats``) where quaternion and
            ``acc (T, S, 3)`` repeat the previous sample exactly (a frozen packet).
        valid: optional ``(T, S)`` bool.

    Returns:
        ``(filled (T, S, 4), lost (T, S) bool)``. Leading/trailing gaps hold the nearest valid
        sample; a sensor with no valid sample stays NaN (its bone follows the rule for
        unsensored bones in :func:`solve_pose`).
    """
    q = np.array(quat, dtype=float, copy=True)
    T, S = q.shape[:2]
    norm = np.linalg.norm(q, axis=-1)
    lost = ~np.isfinite(norm) | (norm < 1e-9)
    if valid is not None:
        lost |= ~np.asarray(valid, bool)
    if drop_repeats and T > 1:
        rep = np.all(q[1:] == q[:-1], axis=-1)
        if acc is not None:
            rep &= np.all(np.asarray(acc)[1:] == np.asarray(acc)[:-1], axis=-1)
        lost[1:] |= rep
    q[lost] = np.nan
    good = ~lost
    q[good] = cv.quat_normalize(q[good])
    for s in range(S):
        idx = np.nonzero(good[:, s])[0]
        if 0 < len(idx) < T:
            # one continuous sign along the kept samples, so the filled ones follow it
            miss = np.nonzero(lost[:, s])[0]
            q[miss, s] = slerp_at(idx, cv.quat_fix_sign(q[idx, s]), miss)
    return q, lost


# ---------------------------------------------------------------------------
# Pose from bone orientations
# ---------------------------------------------------------------------------
def _chain_table(skel: Skeleton) -> dict[int, tuple[int, int, float]]:
    """joint -> (ancestor, descendant, t) for the joints strictly inside :data:`INTERPOLATED_CHAINS`."""
    out = {}
    for a_name, d_name in INTERPOLATED_CHAINS:
        if a_name not in skel.names or d_name not in skel.names:
            continue
        a, d = skel.index(a_name), skel.index(d_name)
        path = [d]
        while path[-1] != a and path[-1] >= 0:
            path.append(int(skel.parents[path[-1]]))
        if path[-1] != a:
            continue
        path = path[::-1]                                   # a ... d
        n = len(path) - 1
        for k, j in enumerate(path[1:-1], start=1):
            out[j] = (a, d, k / n)
    return out


def global_rotations(bone_quat: dict[str, np.ndarray], skeleton: Skeleton, bones=None,
                     posture: np.ndarray | None = None) -> np.ndarray:
    """Global rotations ``(T, J, 4)`` (w x y z, internal frame, rest = I) for every skeleton joint.

    ``bone_quat`` maps bone (joint) names to ``(T, 4)`` global rotations of the bones that have
    a usable sensor; every other joint follows the module's rule (see the module docstring).
    ``bones``: a learned model of the bones without a sensor
    (:class:`totalcap.estimator.bone_model.BoneModel`): when every one of its input bones has a
    sensor and the skeleton has its output bones, those take the model's answer (the rules'
    rotations corrected, in the frames whose inputs are finite) and the joints below them that
    follow a parent follow these; otherwise, and without ``bones``, the rules alone.
    ``posture``: optional ``(J, 4)`` per-joint offsets (:func:`bone_posture`), each joint's
    rotation turned by its own (``G_j · P_j``; identity for the bones with a sensor).
    """
    if not bone_quat:
        raise ValueError("no bone has a sensor")
    T = next(iter(bone_quat.values())).shape[0]
    known = {skeleton.index(b): np.asarray(q, float) for b, q in bone_quat.items()}
    G = _rule_rotations(known, skeleton, T)
    cfg = None if bones is None else bones.cfg
    if cfg is not None and set(cfg.sensor_bones) <= set(bone_quat) and set(cfg.free_bones) <= set(skeleton.names):
        free = [skeleton.index(b) for b in cfg.free_bones]
        learned = bones.refine(np.stack([known[skeleton.index(b)] for b in cfg.sensor_bones], 1), G[:, free])
        known.update({j: learned[:, k] for k, j in enumerate(free) if j not in known})
        G = _rule_rotations(known, skeleton, T)
    if posture is not None:
        G = cv.quat_mul(G, np.broadcast_to(np.asarray(posture, float), G.shape))
    return G


def bone_posture(gt_ori: np.ndarray, skeleton: Skeleton, bones=None) -> np.ndarray | None:
    """The subject's posture of the bones without a sensor: ``(J, 4)`` w x y z offsets (skeleton
    order; identity for the root and the bones with a sensor), or None without a usable frame.

    ``gt_ori (N, 21, 4)``: true global rotations (TC_JOINTS order, internal frame, rest = I) of
    calibration frames. Each free bone's offset is the mean (Markley) over those frames of
    ``G_jᵀ G_true_j``, with ``G_j`` what :func:`global_rotations` (with ``bones``) gives from the
    true rotations of the bones with a sensor; :func:`global_rotations` with ``posture=`` turns
    each free bone by it. It carries what no sensor shows and stays with a subject: how this
    body's spine bends between pelvis and sternum, where its shoulders sit on the chest, how
    its neck and hands are held (in mocap these differ between actors by up to 20°)."""
    q = np.asarray(gt_ori, float)
    q = q[np.isfinite(q).all(axis=(1, 2))]
    if q.shape[0] == 0:
        return None
    known = {SENSOR_BONE[s]: q[:, TC_JOINTS.index(SENSOR_BONE[s])] for s in TC_SENSORS
             if SENSOR_BONE[s] in skeleton.names}
    G = global_rotations(known, skeleton, bones)
    out = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (skeleton.num_joints, 1))
    for j, name in enumerate(skeleton.names):
        if name in known or name not in TC_JOINTS or skeleton.parents[j] < 0:
            continue
        d = cv.quat_mul(cv.quat_conj(G[:, j]), q[:, TC_JOINTS.index(name)])
        out[j] = np.linalg.eigh(np.einsum("ni,nj->ij", d, d))[1][:, -1]
    return cv.quat_normalize(out)


def _rule_rotations(known: dict[int, np.ndarray], skeleton: Skeleton, T: int) -> np.ndarray:
    """:func:`global_rotations` by the rules: ``known`` joint index -> ``(T, 4)`` given rotations."""
    J = skeleton.num_joints
    chains = _chain_table(skeleton)
    G = np.empty((T, J, 4))
    for j, p in enumerate(skeleton.parents):
        if j in known:
            G[:, j] = known[j]
        elif p < 0:
            fb = [skeleton.index(b) for b in ROOT_FALLBACK if b in skeleton.names and skeleton.index(b) in known]
            G[:, j] = known[fb[0]] if fb else np.array([1.0, 0, 0, 0])
        elif j in chains and chains[j][1] in known:
            a, d, t = chains[j]
            G[:, j] = cv.quat_slerp(G[:, a], known[d], np.full(T, t))
        else:
            G[:, j] = G[:, p]
    return G


def solve_pose(bone_quat_by_sensor, skeleton: Skeleton, root_pos: np.ndarray,
               sensors: tuple[str, ...] = TC_SENSORS, sensor_bone: dict[str, str] = SENSOR_BONE,
               offsets: np.ndarray | None = None, bones=None,
               posture: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions from bone orientations by the project's forward kinematics.

    Args:
        bone_quat_by_sensor: ``(T, S, 4)`` w x y z bone global rotations (internal frame,
            rest = I) in ``sensors`` order, or a dict ``{sensor: (T, 4)}``. A sensor that is
            absent, or all NaN, leaves its bone to the rule for unsensored bones.
        skeleton: the subject's joint tree (offsets in metres in the parent's bone frame).
        root_pos: ``(T, 3)`` root (Hips) world position, metres, Z up.
        offsets: optional ``(J, 3)`` override of ``skeleton.offsets``.
        bones: optional learned model of the bones without a sensor (:func:`global_rotations`).
        posture: optional ``(J, 4)`` posture offsets of those bones (:func:`bone_posture`).

    Returns:
        ``positions (T, J, 3)`` metres and ``global_quat (T, J, 4)`` w x y z for every joint of
        ``skeleton`` (local rotations ``G_parentᵀ G_child`` fed to
        :func:`totalcap.sim.core.skeleton.forward_kinematics`).
    """
    if isinstance(bone_quat_by_sensor, dict):
        items = bone_quat_by_sensor.items()
    else:
        arr = np.asarray(bone_quat_by_sensor, float)
        if arr.ndim != 3 or arr.shape[1:] != (len(sensors), 4):
            raise ValueError(f"bone quaternions must be (T, {len(sensors)}, 4), got {arr.shape}")
        items = ((s, arr[:, i]) for i, s in enumerate(sensors))
    known = {}
    for s, q in items:
        q = np.asarray(q, float)
        if not np.isfinite(q).all(-1).any():               # absent for the whole sequence
            continue
        known[sensor_bone[s]] = q
    G = global_rotations(known, skeleton, bones, posture)
    local = local_from_global(skeleton, G)
    return forward_kinematics(skeleton, np.asarray(root_pos, float), local, offsets)


# ---------------------------------------------------------------------------
# Skeletons for the subject
# ---------------------------------------------------------------------------
def skeleton_from_frames(gt_pos: np.ndarray, gt_ori: np.ndarray, names: tuple[str, ...] = TC_JOINTS,
                         parents: dict[str, str | None] = TC_PARENTS) -> Skeleton:
    """The subject's skeleton measured on ground-truth frames.

    ``offsets[j] = mean_t G_parent(t)ᵀ (p_j(t) − p_parent(t))``: the child's position in its
    parent's *bone* frame, so FK is right whatever the bone frames' rest alignment.

    Args:
        gt_pos: ``(N, J, 3)`` metres, internal frame; gt_ori: ``(N, J, 4)`` w x y z; joints in
            ``names`` order. Frames with NaN are skipped.
    """
    gt_pos = np.asarray(gt_pos, float)
    gt_ori = np.asarray(gt_ori, float)
    ok = np.isfinite(gt_pos).all((1, 2)) & np.isfinite(gt_ori).all((1, 2))
    if not ok.any():
        raise ValueError("no finite ground-truth frame to measure the skeleton on")
    P, G = gt_pos[ok], gt_ori[ok]
    par = np.array([-1 if parents[n] is None else names.index(parents[n]) for n in names])
    off = np.zeros((len(names), 3))
    off[0] = P[:, 0].mean(0)
    for j in range(1, len(names)):
        p = par[j]
        off[j] = cv.quat_rotate(cv.quat_conj(G[:, p]), P[:, j] - P[:, p]).mean(0)
    return Skeleton(tuple(names), par, off)


# ---------------------------------------------------------------------------
# Calibration from a pose
# ---------------------------------------------------------------------------
def calibration_pose(pose: str = "tpose", sensors: tuple[str, ...] = TC_SENSORS,
                     sensor_bone: dict[str, str] = SENSOR_BONE) -> np.ndarray:
    """Bone global rotations ``(S, 4)`` w x y z (internal frame, rest = I) of a calibration pose.

    ``'tpose'``: the rest pose, all identity (facing +X, arms along ±Y).
    ``'npose'``: arms hanging down: upper arms, forearms (and hands) rotated 90° about the
    forward axis X so that they point along −Z, everything else identity.
    """
    out = np.tile([1.0, 0, 0, 0], (len(sensors), 1))
    if pose == "tpose":
        return out
    if pose != "npose":
        raise ValueError(f"unknown calibration pose {pose!r}; expected 'tpose' or 'npose'")
    for i, s in enumerate(sensors):
        b = sensor_bone[s]
        if b.endswith(("Arm", "ForeArm", "Hand")) and b.startswith(("Left", "Right")):
            sign = -1.0 if b.startswith("Left") else 1.0
            out[i] = cv.axis_angle_to_quat(np.array([1.0, 0, 0]), np.array(sign * np.pi / 2))
    return out


def heading_from_gt(imu_quat: np.ndarray, bone_quat: np.ndarray, grid: int = 3600):
    """Heading ψ (radians) and mounts from ground-truth bone rotations over N frames.

    Solves ``min_{ψ, R_b} Σ_{t,s} ‖G_ts R_bs − R_z(ψ) M_ts‖²`` (both ``(N, S, 4)`` w x y z,
    bones internal frame rest = I, IMUs sensor -> Xsens global; NaN frames ignored).
    ``S(ψ) = Σ_t G_tᵀ R_z(ψ) M_t`` is linear in (cos ψ, sin ψ, 1); the objective is the sum of
    the projections of ``S`` onto SO(3), maximised on a grid then refined.

    Returns:
        ``(psi, contrast)``: ``contrast = 1 − f_min / f_max`` of the objective over ψ; about 0
        when the frames are static (ψ not observable), ~0.01 and more when bones turn ≳10°.
    """
    M = cv.quat_to_mat(np.asarray(imu_quat, float))
    G = cv.quat_to_mat(np.asarray(bone_quat, float))
    ok = np.isfinite(M).all((-1, -2)) & np.isfinite(G).all((-1, -2))
    M = np.where(ok[..., None, None], M, 0.0)
    G = np.where(ok[..., None, None], G, 0.0)
    A = np.diag([1.0, 1.0, 0.0])
    B = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    C = np.diag([0.0, 0.0, 1.0])
    terms = [np.einsum("tsji,jk,tskl->sil", G, X, M) for X in (A, B, C)]   # (S, 3, 3) each

    def f(psis):
        Sm = (np.cos(psis)[:, None, None, None] * terms[0] + np.sin(psis)[:, None, None, None] * terms[1]
              + terms[2][None])
        u, sv, vt = np.linalg.svd(Sm)
        d = np.sign(np.linalg.det(u @ vt))
        sv[..., -1] *= d
        return sv.sum((-1, -2))

    psis = np.linspace(-np.pi, np.pi, grid, endpoint=False)
    vals = f(psis)
    best = psis[np.argmax(vals)]
    step = 2 * np.pi / grid
    for _ in range(3):
        fine = best + np.linspace(-step, step, 41)
        best = fine[np.argmax(f(fine))]
        step /= 20
    contrast = float(1.0 - vals.min() / vals.max()) if vals.max() > 0 else 0.0
    return float(cv.quat_to_rotvec(_qz(best))[2]), contrast


def _knee_swing(imu_quat, imu_calib, pose_quat, sensors, side: str):
    """One leg's horizontal shank swing in the thigh's frame per frame, as complex numbers
    ``x + iy`` (NaN frames dropped), and the pose's backward direction of the thigh ``x + iy``."""
    th, sh = sensors.index(f"{side}_UpLeg"), sensors.index(f"{side}_LowLeg")
    Hth = cv.quat_mul(imu_quat[:, th], cv.quat_conj(imu_calib[th]))
    Hsh = cv.quat_mul(imu_quat[:, sh], cv.quat_conj(imu_calib[sh]))
    u = cv.quat_rotate(cv.quat_mul(cv.quat_conj(Hth), Hsh), np.array([0.0, 0.0, -1.0]))
    u = u[np.isfinite(u).all(-1)]
    a = -cv.quat_rotate(pose_quat[th], np.array([1.0, 0.0, 0.0]))
    return u[:, 0] + 1j * u[:, 1], a[0] + 1j * a[1]


def heading_from_knees(imu_quat: np.ndarray, imu_calib: np.ndarray, pose_quat: np.ndarray,
                       sensors: tuple[str, ...] = TC_SENSORS) -> tuple[float, float, float]:
    """Heading ψ (radians) from the knee hinge, using the sensors only.

    With the calibration pose ``pose_quat (S, 4)`` (bone rotations, internal frame) and mean
    calibration IMU orientations ``imu_calib (S, 4)``, ``G(t) = R_z(ψ) H(t) R_z(−ψ) G_c`` with
    ``H = M(t) M_cᵀ``. The shank's long axis seen from the thigh is
    ``d = G_thighᵀ G_shank ℓ = G_cᵀ R_z(ψ) K ℓ`` with ``K = H_thighᵀ H_shank`` and ``ℓ = −e_z``, the
    legs hanging straight down in the pose (T- and N-pose; thigh and shank share ``G_c``). Knee
    flexion swings ``d`` backward (towards the thigh's −X, both legs) whatever the tibial
    twist, which leaves ``d`` unchanged. So ψ maximises ``Σ_t (−G_c e_x) · R_z(ψ) K_t ℓ`` over both
    knees: a closed form in the horizontal plane.

    Args:
        imu_quat: ``(T, S, 4)`` w x y z IMU orientations over the motion (NaN frames skipped).

    Returns:
        ``(psi, mean_swing, coherence)``: the mean horizontal shank swing per frame (≈ sin of the
        knee flexion: how much the knees bent) and ``|Σ u| / Σ |u|`` in [0, 1] (how consistently
        the swing points one way).
    """
    z = 0j
    total = 0.0
    n = 0
    for side in ("L", "R"):
        uc, a = _knee_swing(imu_quat, imu_calib, pose_quat, sensors, side)
        z += np.conj(a) * uc.sum()
        total += np.abs(uc).sum()
        n += len(uc)
    if n == 0 or total == 0:
        return 0.0, 0.0, 0.0
    return float(-np.angle(z)), total / n, float(abs(z) / total)


def knee_headings(imu_quat: np.ndarray, imu_calib: np.ndarray, pose_quat: np.ndarray,
                  sensors: tuple[str, ...] = TC_SENSORS, min_bend_deg: float = 10.0) -> dict:
    """The knee-hinge heading of each leg, from the frames where that knee is bent.

    As :func:`heading_from_knees` (the shank swings backward in the thigh's frame when the knee
    flexes), per leg and only over the frames where the horizontal swing is at least
    ``sin(min_bend_deg)``: the window where the subject moves is found by the knee itself, and a
    still or straight-legged stretch adds nothing.

    Returns:
        ``{'L': {...}, 'R': {...}}`` with ``psi`` (radians), ``frames`` (bent frames), ``swing``
        (their mean horizontal swing) and ``coherence`` (``|Σ u| / Σ |u|`` over them).
    """
    out = {}
    lim = np.sin(np.radians(min_bend_deg))
    for side in ("L", "R"):
        uc, a = _knee_swing(imu_quat, imu_calib, pose_quat, sensors, side)
        uc = uc[np.abs(uc) >= lim]
        z = np.conj(a) * uc.sum()
        tot = float(np.abs(uc).sum())
        out[side] = dict(psi=float(-np.angle(z)) if tot else 0.0, frames=int(len(uc)),
                         swing=float(np.abs(uc).mean()) if len(uc) else 0.0,
                         coherence=float(abs(z) / tot) if tot else 0.0)
    return out


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _knee_heading(imu_motion, m_calib, pose_quat, sensors, fps: float, info: dict,
                  min_seconds: float = 0.5, min_coherence: float = 0.7, max_disagree_deg: float = 25.0):
    """ψ from :func:`knee_headings` when it is observable, else None (``info`` says why).

    A leg counts when its knee was bent ≥ 10° for ``min_seconds`` with a swing direction
    ``min_coherence`` consistent; with both legs counting they must agree within
    ``max_disagree_deg`` (their half difference is reported as ``heading_uncertainty_deg``).
    """
    legs = knee_headings(imu_motion, m_calib, pose_quat, sensors)
    info["knee_legs"] = {s: {k: (round(v, 4) if isinstance(v, float) else v) for k, v in d.items()}
                         for s, d in legs.items()}
    ok = {s: d for s, d in legs.items() if d["frames"] >= min_seconds * fps and d["coherence"] >= min_coherence}
    if not ok:
        info["heading_unobservable"] = (f"no knee was bent ≥ 10° for {min_seconds:g} s with a consistent swing "
                                        f"direction (coherence ≥ {min_coherence:g})")
        return None
    if len(ok) == 2:
        diff = float(np.degrees(abs(_wrap(ok["L"]["psi"] - ok["R"]["psi"]))))
        info["knee_legs_disagree_deg"] = round(diff, 2)
        if diff > max_disagree_deg:
            info["heading_unobservable"] = f"the two knees disagree on the heading by {diff:.0f}°"
            return None
        info["heading_uncertainty_deg"] = round(diff / 2, 2)
    w = np.array([d["swing"] * d["frames"] * d["coherence"] for d in ok.values()])
    z = (w * np.exp(1j * np.array([d["psi"] for d in ok.values()]))).sum()
    return float(np.angle(z))


HINGES: tuple[tuple[str, str, tuple[float, float, float], tuple[float, float, float]], ...] = (
    ("L_UpLeg", "L_LowLeg", (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    ("R_UpLeg", "R_LowLeg", (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
)
"""(parent sensor, child sensor, the child bone's long axis, the hinge axis) of the joints
:func:`refine_hinge_headings` uses, in the parent's bone frame (internal, rest = I: the frame the
calibration pose gives, facing +X): the knee flexes about the thigh's lateral axis Y, tibial
rotation (about the shank's long axis) free. The elbow is not used: its axis in the upper arm's
frame depends on the arm's twist in the calibration pose, and measured on the simulated set
(acting, freestyle) it did not behave as a hinge about any fixed axis; the shoulders and hips are
ball joints."""


def _swing_vectors(L: np.ndarray, long_axis: np.ndarray) -> np.ndarray:
    """Rotation vectors of the swing part of ``L = swing ⊗ twist`` (twist about ``long_axis``)."""
    p = (L[..., 1:] @ long_axis)[..., None] * long_axis
    twist = cv.quat_normalize(np.concatenate([L[..., :1], p], -1))
    return cv.quat_to_rotvec(cv.quat_mul(L, cv.quat_conj(twist)))


def _hinge_cost(M, m_calib, pose_quat, psi, ip: int, ic: int, axis, hinge, e_p: np.ndarray,
                e_c: np.ndarray) -> np.ndarray:
    """``(len(e_p), len(e_c))`` RMS swing (radians) off the ``hinge`` axis of the joint between sensors
    ``ip`` and ``ic`` over the frames of ``M (N, S, 4)``, their headings turned by ``e_p`` / ``e_c``."""
    a, off = np.array(axis), np.cross(axis, hinge)

    def bones(i, e):                                    # (E, N, 4): G_i for every candidate offset
        qz = _qz(psi[i] + e)[:, None]
        H = cv.quat_mul(M[:, i], cv.quat_conj(m_calib[i]))
        return cv.quat_mul(cv.quat_mul(cv.quat_mul(qz, H[None]), cv.quat_conj(qz)), pose_quat[i])

    Gp, Gc = bones(ip, e_p), bones(ic, e_c)
    r = np.stack([(_swing_vectors(cv.quat_mul(cv.quat_conj(g)[None], Gc), a) @ off) for g in Gp])
    return np.sqrt(np.mean(r ** 2, axis=-1))


def refine_hinge_headings(imu_motion: np.ndarray, m_calib: np.ndarray, pose_quat: np.ndarray, psi: np.ndarray,
                          sensors: tuple[str, ...] = TC_SENSORS, span_deg: float = 10.0, step_deg: float = 0.5,
                          max_frames: int = 3000, max_residual_deg: float = 3.0,
                          min_gain: float = 0.12) -> tuple[np.ndarray, dict]:
    """Per-sensor headings ``psi (S,)`` refined on the knees (magnetic disturbance turns each
    sensor's global frame by a few degrees).

    With ``G_s(t) = R_z(ψ_s) M_s(t) M_c,sᵀ R_z(−ψ_s) G_c,s`` (the mount fitted to the calibration
    pose), a heading error of one sensor of a hinge joint mixes the joint's flexion into a swing
    about another axis: both sensors' headings are searched within ``±span_deg`` for the smallest
    RMS swing off the hinge axis (:data:`HINGES`; a grid of ``step_deg``, then a tenth of it). The
    change is taken (``used``) only where the joint then moves as a hinge (best residual at most
    ``max_residual_deg``) and markedly more so than before (down by ``min_gain``): a joint whose
    off-hinge swing is its own (a knee that is not quite a hinge) leaves its sensors as they were.
    Returns the refined ``psi`` and per joint ``{'parent_deg', 'child_deg', 'residual_deg',
    'residual_at_start_deg', 'used'}`` (RMS off-hinge swing, degrees).
    """
    psi = np.array(psi, float)
    step = max(1, len(imu_motion) // max_frames)
    M = np.asarray(imu_motion, float)[::step]
    M = M[np.isfinite(M).all((1, 2))]
    report = {}
    for par, chi, axis, hinge in HINGES:
        ip, ic = sensors.index(par), sensors.index(chi)
        c0 = _hinge_cost(M, m_calib, pose_quat, psi, ip, ic, axis, hinge, np.zeros(1), np.zeros(1))[0, 0]
        e_p = e_c = 0.0
        for span, stp in ((span_deg, step_deg), (step_deg, step_deg / 10)):   # a grid, then a finer one
            gp = e_p + np.radians(np.arange(-span, span + 1e-9, stp))
            gc = e_c + np.radians(np.arange(-span, span + 1e-9, stp))
            cost = _hinge_cost(M, m_calib, pose_quat, psi, ip, ic, axis, hinge, gp, gc)
            k = np.unravel_index(np.argmin(cost), cost.shape)
            e_p, e_c, best = gp[k[0]], gc[k[1]], cost[k]
        used = bool(np.degrees(best) <= max_residual_deg and best <= (1.0 - min_gain) * c0)
        report[f"{par}-{chi}"] = dict(parent_deg=round(float(np.degrees(e_p)), 2),
                                      child_deg=round(float(np.degrees(e_c)), 2),
                                      residual_deg=round(float(np.degrees(best)), 3),
                                      residual_at_start_deg=round(float(np.degrees(c0)), 3), used=used)
        if used:
            psi[ip] += e_p
            psi[ic] += e_c
    return psi, report


ACCEL_JOINTS: tuple[tuple[str, str], ...] = (
    ("Pelvis", "L_UpLeg"), ("Pelvis", "R_UpLeg"), ("L_UpLeg", "L_LowLeg"), ("R_UpLeg", "R_LowLeg"),
    ("L_LowLeg", "L_Foot"), ("R_LowLeg", "R_Foot"), ("Pelvis", "Sternum"), ("Sternum", "Head"),
    ("Sternum", "L_UpArm"), ("Sternum", "R_UpArm"), ("L_UpArm", "L_LowArm"), ("R_UpArm", "R_LowArm"))
"""(parent sensor, child sensor) pairs on adjacent segments (or, pelvis–sternum, sternum–head and
sternum–upper arm, segments joined by a short chain taken as one joint) whose relative heading
:func:`refine_chain_headings` measures from the accelerations at their shared joint."""


def _skew(w: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` cross-product matrices of ``w (..., 3)``."""
    z = np.zeros(w.shape[:-1])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1), np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average of ``n`` samples along axis 0 of the finite samples (the ends average
    what they have; NaN where a window has none)."""
    ok = np.isfinite(x)
    pad = np.zeros((1,) + x.shape[1:])
    c = np.cumsum(np.concatenate([pad, np.where(ok, x, 0.0)]), axis=0)
    k = np.cumsum(np.concatenate([pad, ok.astype(float)]), axis=0)
    T = len(x)
    lo = np.clip(np.arange(T) - n // 2, 0, T)
    hi = np.clip(np.arange(T) + n - n // 2, 0, T)
    cnt = k[hi] - k[lo]
    return np.where(cnt > 0, (c[hi] - c[lo]) / np.maximum(cnt, 1), np.nan)


def _joint_terms(imu_quat: np.ndarray, acc: np.ndarray, fps: float, smooth: int):
    """World-frame terms of the specific force at a point fixed to each sensor: ``A − B r`` at the
    point the sensor sits at ``r`` from (``r`` in the sensor's frame), with ``A = M f`` (the
    sensor's specific force) and ``B = M ([ω̇]× + [ω]×²)``, the angular rate ``ω`` from the
    orientations' differences (no gyroscope needed); both smoothed over ``smooth`` samples.
    ``(T, S, 3)`` and ``(T, S, 3, 3)``."""
    q = cv.quat_fix_sign(np.asarray(imu_quat, float), axis=0)
    d = cv.quat_to_rotvec(cv.quat_mul(cv.quat_conj(q[:-1]), q[1:])) * fps          # body rate at t + ½
    w = np.concatenate([d[:1], 0.5 * (d[1:] + d[:-1]), d[-1:]])
    K = _skew(np.gradient(w, 1.0 / fps, axis=0)) + _skew(w) @ _skew(w)
    M = cv.quat_to_mat(q)
    return (_moving_average(np.einsum("tsij,tsj->tsi", M, np.asarray(acc, float)), smooth),
            _moving_average(M @ K, smooth))


def joint_heading(A1, B1, A2, B2, iters: int = 8, huber: float = 2.0) -> tuple[float, dict]:
    """The heading δ (radians) that turns sensor 1's global frame onto sensor 2's, from one joint
    they share: ``R_z(δ)(A1 − B1 r1) = A2 − B2 r2`` every frame (:func:`_joint_terms`), the sensors'
    positions relative to the joint, ``r1`` and ``r2`` in each sensor's frame, unknown. Alternates the lever arms (linear least
    squares) and δ (closed form in the horizontal plane), with Huber weights on the frames'
    residuals. Returns δ (NaN with fewer than 10 finite frames) and ``{'coherence', 'residual_ms2',
    'r1_m', 'r2_m'}``."""
    ok = (np.isfinite(A1).all(-1) & np.isfinite(A2).all(-1) & np.isfinite(B1).all((-1, -2))
          & np.isfinite(B2).all((-1, -2)))
    A1, B1, A2, B2 = A1[ok], B1[ok], A2[ok], B2[ok]
    T = len(A1)
    if T < 10:
        return float("nan"), dict(coherence=0.0, residual_ms2=float("nan"), r1_m=[0.0] * 3, r2_m=[0.0] * 3)
    delta, w = 0.0, np.ones(T)
    for _ in range(iters):
        R = cv.quat_to_mat(_qz(delta))
        X = np.concatenate([np.einsum("ij,tjk->tik", R, B1), -B2], -1)          # (T, 3, 6)
        sw = np.sqrt(w)[:, None]
        Xw, yw = (X * sw[..., None]).reshape(-1, 6), ((A1 @ R.T - A2) * sw).reshape(-1)
        r = np.linalg.solve(Xw.T @ Xw + 1e-3 * T * np.eye(6), Xw.T @ yw)
        u, v = A1 - B1 @ r[:3], A2 - B2 @ r[3:]
        uc, vc = u[:, 0] + 1j * u[:, 1], v[:, 0] + 1j * v[:, 1]
        z = (w * np.conj(uc) * vc).sum()
        delta = float(np.angle(z))
        res = np.linalg.norm(u @ cv.quat_to_mat(_qz(delta)).T - v, axis=-1)
        w = np.minimum(1.0, huber * (1.4826 * np.median(res) + 1e-9) / np.maximum(res, 1e-12))
    coh = float(abs(z) / max((w * np.abs(uc) * np.abs(vc)).sum(), 1e-12))
    return delta, dict(coherence=round(coh, 4), residual_ms2=round(float(np.median(res)), 4),
                       r1_m=np.round(r[:3], 4).tolist(), r2_m=np.round(r[3:], 4).tolist())


def refine_chain_headings(imu_motion: np.ndarray, acc: np.ndarray, psi: np.ndarray, fps: float = 60.0,
                          sensors: tuple[str, ...] = TC_SENSORS, hinged: tuple[str, ...] = (),
                          prior_deg: float = 3.5, hinged_deg: float = 2.0, floor_deg: float = 2.0,
                          smooth: int = 9) -> tuple[np.ndarray, dict]:
    """Per-sensor headings ``psi (S,)`` refined on the kinematic chain's consistency over the motion.

    Two sensors on segments joined by a joint share the joint's position, so their accelerations
    at the joint centre, in the world, agree: each pair of :data:`ACCEL_JOINTS` gives its relative
    heading (:func:`joint_heading`, lever arms fitted, seen whenever the joint accelerates
    horizontally), with a standard deviation from the disagreement of the sequence's two halves
    (at least ``floor_deg``). The headings are then the weighted least squares of these relative
    headings, the incoming ``psi`` as a prior (``prior_deg`` about their circular mean; the
    ``hinged`` sensors, already refined on a hinge, ``hinged_deg``). Returns the refined ``psi`` and
    per pair ``{'relative_deg', 'sd_deg', 'coherence', ...}``. ``acc (T, S, 3)``: sensor-frame
    acceleration (m/s², gravity included; NaN frames dropped)."""
    psi = np.asarray(psi, float)
    base = float(np.angle(np.exp(1j * psi).mean()))
    qb = _qz(np.full(len(sensors), base))[None]
    T = len(imu_motion)
    parts = [_joint_terms(cv.quat_mul(qb, imu_motion[sl]), acc[sl], fps, smooth)
             for sl in (slice(0, T), slice(0, T // 2), slice(T // 2, T))]
    rows, y, w = list(np.eye(len(sensors))), list(_wrap(psi - base)), []
    w += [1.0 / np.radians(hinged_deg if s in hinged else prior_deg) ** 2 for s in sensors]
    report = {}
    for par, chi in ACCEL_JOINTS:
        if par not in sensors or chi not in sensors:
            continue
        ip, ic = sensors.index(par), sensors.index(chi)
        (d, rep), (d1, _), (d2, _) = [joint_heading(A[:, ic], B[:, ic], A[:, ip], B[:, ip]) for A, B in parts]
        if not np.isfinite([d, d1, d2]).all():                # a sensor without enough data: no constraint
            continue
        sd = float(np.hypot(_wrap(d1 - d2) / 2, np.radians(floor_deg)))
        e = np.zeros(len(sensors))
        e[ic], e[ip] = 1.0, -1.0
        rows.append(e)
        y.append(d)
        w.append(1.0 / sd ** 2)
        report[f"{par}-{chi}"] = dict(relative_deg=round(float(np.degrees(d)), 2),
                                      sd_deg=round(float(np.degrees(sd)), 2), **rep)
    A, y, w = np.array(rows), np.array(y), np.array(w)
    x = np.linalg.solve(A.T @ (A * w[:, None]), A.T @ (w * y))
    return base + x, report


_POSE_SEGMENTS: dict[str, tuple[str, str]] = {
    "Head": ("Neck", "Head"), "Spine3": ("Spine3", "Neck"),
    **{f"{side}{b}": (f"{side}{j0}", f"{side}{j1}") for side in ("Left", "Right") for b, j0, j1 in (
        ("Arm", "Arm", "ForeArm"), ("ForeArm", "ForeArm", "Hand"), ("UpLeg", "UpLeg", "Leg"), ("Leg", "Leg", "Foot"),
        ("Foot", "Leg", "Foot"))},
}
"""bone -> the two joints whose direction :func:`pose_from_positions` measures it by (a foot: its shank)."""


def pose_from_positions(gt_pos: np.ndarray, sensors: tuple[str, ...] = TC_SENSORS,
                        sensor_bone: dict[str, str] = SENSOR_BONE) -> tuple[np.ndarray, float]:
    """Bone rotations ``(S, 4)`` (internal, rest = I) of a calibration pose seen only as joint
    positions ``gt_pos (N, 21, 3)`` (the mean over the frames), turned back to face +X, and the
    facing (radians about Z): the pose is ``R_z(facing) · returned``, as :func:`calibrate_from_pose`'s
    ``pose`` and ``facing``.

    The facing is the horizontal direction perpendicular to the hips (RightUpLeg → LeftUpLeg)
    and shoulders (RightArm → LeftArm); each bone is the facing turn followed by the shortest
    rotation taking its rest direction (:func:`totalcap.sim.core.topology.tc_skeleton`) onto its
    measured one (its twist about its own axis is the facing's). Feet follow their shank, the
    pelvis the facing alone.
    """
    from totalcap.sim.core.topology import tc_skeleton

    P = np.nanmean(np.asarray(gt_pos, float), axis=0)
    J = {n: i for i, n in enumerate(TC_JOINTS)}
    left = P[J["LeftUpLeg"]] - P[J["RightUpLeg"]] + P[J["LeftArm"]] - P[J["RightArm"]]
    facing = float(np.arctan2(-left[0], left[1]))
    qf = _qz(facing)
    rest = tc_skeleton().rest_positions()
    out = np.tile(qf, (len(sensors), 1))
    for i, s in enumerate(sensors):
        seg = _POSE_SEGMENTS.get(sensor_bone[s])
        if seg is None:                                   # the pelvis: the facing alone
            continue
        d0 = cv.quat_rotate(qf, rest[J[seg[1]]] - rest[J[seg[0]]])
        out[i] = cv.quat_mul(_shortest_arc(d0, P[J[seg[1]]] - P[J[seg[0]]]), qf)
    return cv.quat_canonical(cv.quat_mul(cv.quat_conj(qf), out)), facing


def _shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (w x y z) taking direction ``a`` onto direction ``b``."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.array([1.0, 0, 0, 0])
    return cv.axis_angle_to_quat(axis / s, np.array(np.arctan2(s, float(a @ b))))


def _calibrate(imu_calib: np.ndarray, bone_calib: np.ndarray | None = None, pose="tpose", heading=None,
               imu_motion: np.ndarray | None = None, sensors: tuple[str, ...] = TC_SENSORS, facing: float = 0.0,
               min_contrast: float = 0.005, fps: float = 60.0, refine: bool = True,
               acc_motion: np.ndarray | None = None) -> dict:
    """:func:`calibrate_from_pose` returning a dict with the heading method and diagnostics.

    ``refine`` (with ``imu_motion`` and an observed heading): the thigh and shank sensors' headings
    refined on the knees (:func:`refine_hinge_headings`), the other sensors turned by their mean
    correction; with ``acc_motion`` (``(T, S, 3)`` sensor-frame accelerations over ``imu_motion``'s
    frames) every sensor's heading is then refined on the kinematic chain
    (:func:`refine_chain_headings`, ``info['chain_refinement']``). ``info['heading_observable']`` is
    False when nothing fixed ψ (``'assumed'``); the residual (how still the hold was, or the fit to
    static ground truth) cannot see a heading error (``info['residual_sees_heading']``: False), the
    hinges' off-axis swing can (``info['hinge_refinement']``)."""
    imu_calib = np.asarray(imu_calib, float)
    S = len(sensors)
    if imu_calib.ndim != 3 or imu_calib.shape[1:] != (S, 4):
        raise ValueError(f"imu_quat_calib must be (N, {S}, 4), got {imu_calib.shape}")
    info: dict = {}
    pose_quat = _calibration_pose_quat(bone_calib, imu_calib, pose, facing, sensors, info)
    m_calib = _quat_mean(imu_calib)                                     # (S, 4)
    psi = _find_heading(imu_calib, bone_calib, pose_quat, m_calib, heading, imu_motion, sensors, facing,
                              min_contrast, fps, info)
    psis = np.full(S, psi)
    if refine and imu_motion is not None and not info["heading_method"].startswith("assumed") \
            and all(x in sensors for h in HINGES for x in h[:2]):
        psis, info["hinge_refinement"] = refine_hinge_headings(imu_motion, m_calib, pose_quat, psis, sensors)
        legs = [sensors.index(x) for h in HINGES for x in h[:2]]
        others = [i for i in range(S) if i not in legs]
        psis[others] += float(np.mean(psis[legs] - psi))
        if acc_motion is not None:
            psis, info["chain_refinement"] = refine_chain_headings(
                imu_motion, np.asarray(acc_motion, float), psis, fps, sensors, hinged=tuple(sensors[i] for i in legs))
        info["sensor_heading_deg"] = {s_: round(float(np.degrees(_wrap(p_ - psi))), 2) for s_, p_ in zip(sensors, psis)}
    qz = _qz(psis)                                                      # (S, 4)
    if bone_calib is not None:
        # mount per sensor: rotation average over the frames of G_tᵀ R_z(ψ_s) M_t
        q_b = _quat_mean(cv.quat_mul(cv.quat_conj(bone_calib), cv.quat_mul(qz, imu_calib)))
        pred = cv.quat_mul(cv.quat_mul(qz, imu_calib), cv.quat_conj(q_b))
        res = cv.quat_angle(pred, bone_calib)
    else:
        q_b = cv.quat_mul(cv.quat_conj(pose_quat), cv.quat_mul(qz, m_calib))
        res = cv.quat_angle(imu_calib, np.broadcast_to(m_calib, imu_calib.shape))   # how static the hold was
    ok = np.isfinite(res)
    residual = np.degrees(np.sqrt((np.where(ok, res, 0.0) ** 2).sum(0) / np.maximum(ok.sum(0), 1)))
    residual[~ok.any(0)] = np.nan                                          # a sensor without data
    info["heading_rad"] = psi
    info["heading_observable"] = not info["heading_method"].startswith("assumed")
    info["residual_sees_heading"] = False
    return dict(q_ref=qz, q_ib=cv.quat_canonical(q_b), residual_deg=residual, info=info)


def _calibration_pose_quat(bone_calib, imu_calib, pose, facing: float, sensors, info: dict) -> np.ndarray:
    """``(S, 4)`` bone rotations of the calibration pose for :func:`_calibrate` (``info['pose']`` says whence)."""
    if bone_calib is not None:
        bone_calib = np.asarray(bone_calib, float)
        if bone_calib.shape != imu_calib.shape:
            raise ValueError(f"bone_quat_calib {bone_calib.shape} must match imu_quat_calib {imu_calib.shape}")
        info["pose"] = "ground truth"
        return _quat_mean(bone_calib)
    if isinstance(pose, str):
        pose_quat = calibration_pose(pose, sensors)
        info["pose"] = pose
    else:
        pose_quat = cv.quat_normalize(np.asarray(pose, float))
        info["pose"] = "given"
    info["facing_rad"] = float(facing)
    return cv.quat_mul(_qz(facing), pose_quat)


def _find_heading(imu_calib, bone_calib, pose_quat, m_calib, heading, imu_motion, sensors, facing: float,
                  min_contrast: float, fps: float, info: dict) -> float:
    """ψ by the module's order: given, ground truth of moving calibration frames, the knees, assumed."""
    if heading is not None:
        info["heading_method"] = "given"
        return float(heading)
    if bone_calib is not None:
        p, contrast = heading_from_gt(imu_calib, bone_calib)
        info["gt_contrast"] = contrast
        if contrast >= min_contrast:
            info["heading_method"] = "ground truth of the calibration frames"
            return p
    if imu_motion is not None:
        imu_motion = np.asarray(imu_motion, float)
        _, info["knee_swing"], info["knee_coherence"] = heading_from_knees(imu_motion, m_calib, pose_quat, sensors)
        p = _knee_heading(imu_motion, m_calib, pose_quat, sensors, fps, info)
        if p is not None:
            info["heading_method"] = "knee hinge axis"
            return p
    info["heading_method"] = "assumed: subject faced Xsens global +X at calibration"
    warnings.warn("IMU calibration: the heading between the Xsens global frame and the world is not observable "
                  "from a static pose and no motion/ground truth fixed it; assuming the subject faced the "
                  "Xsens global +X axis during calibration", stacklevel=4)
    return float(facing)


def calibrate_from_pose(imu_quat_calib: np.ndarray, bone_quat_calib: np.ndarray | None = None,
                        pose: str | np.ndarray = "tpose", *, heading: float | None = None,
                        imu_quat_motion: np.ndarray | None = None, facing: float = 0.0,
                        sensors: tuple[str, ...] = TC_SENSORS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Estimate the IMU calibration (``R_ref`` shared, ``R_ib`` per sensor) from a calibration pose.

    Args:
        imu_quat_calib: ``(N, S, 4)`` w x y z IMU orientations (sensor -> Xsens global) over the
            calibration frames (e.g. the first second's T-pose hold).
        bone_quat_calib: optional ``(N, S, 4)`` w x y z ground-truth bone rotations of those
            frames (internal frame, rest = I); otherwise the bones are those of ``pose``.
        pose: ``'tpose'``, ``'npose'`` or ``(S, 4)`` bone rotations (see :func:`calibration_pose`).
        heading: ψ in radians if known (``R_ref = ZUP_TO_YUP · R_z(ψ)``).
        imu_quat_motion: ``(T, S, 4)`` IMU orientations over the motion, used to find ψ from the
            knee hinge when it is not given and the ground truth does not fix it.
        facing: without ground truth, the subject's heading during the pose (radians about Z in
            the internal world; 0 = facing +X): the pose's bones are ``R_z(facing) · pose``. The
            IMUs cannot see it; it defines where the estimate faces.

    Returns:
        ``q_ref (S, 4)`` (the same heading ``R_z(ψ)`` for all sensors), ``q_ib (S, 4)`` w x y z in
        the internal convention (``G = R_ref R_imu R_ibᵀ``; :func:`calibration_to_vicon` gives the
        files' form), and ``residual_deg (S,)``: RMS angle
        between the fitted relation and the ground-truth bones, or (pose only) the RMS deviation
        of each sensor from its mean over the calibration frames (how still the hold was).
    """
    r = _calibrate(imu_quat_calib, bone_quat_calib, pose, heading, imu_quat_motion, sensors, facing)
    return r["q_ref"], r["q_ib"], r["residual_deg"]


# ---------------------------------------------------------------------------
# The estimator
# ---------------------------------------------------------------------------
class InertialEstimator:
    """IMU orientations -> 3D joints with a fixed calibration and the subject's skeleton.

    Args:
        skeleton: the subject's joint tree containing the 21 Vicon joints (metres; offsets in the
            parent's bone frame, world-aligned at rest for the default skeletons).
        q_ref, q_ib: ``(S, 4)`` w x y z calibration in the internal convention
            (:func:`bone_rotations`).
        bones: optional learned model of the bones without a sensor
            (:class:`totalcap.estimator.bone_model.BoneModel`; None: the rules).
        posture, posture_rules: optional ``(J, 4)`` posture offsets of the bones without a sensor
            (:func:`bone_posture`) relative to ``bones``' answer and to the rules'.
    """

    def __init__(self, skeleton: Skeleton, q_ref: np.ndarray, q_ib: np.ndarray,
                 sensors: tuple[str, ...] = TC_SENSORS, bones=None, posture: np.ndarray | None = None,
                 posture_rules: np.ndarray | None = None):
        self.skeleton = skeleton
        self.bones = bones
        self.posture = posture
        self.posture_rules = posture if bones is None else posture_rules
        self.q_ref = np.asarray(q_ref, float)
        self.q_ib = np.asarray(q_ib, float)
        self.sensors = tuple(sensors)
        self._tc_idx = [skeleton.index(n) for n in TC_JOINTS]

    def solve(self, imu_quat: np.ndarray, root_pos: np.ndarray, valid: np.ndarray | None = None) -> dict:
        """Everything: ``joints (T, 21, 3)`` (TC_JOINTS order), ``bone_quat (T, 21, 4)`` internal
        frame, ``lost (T, S)`` filled samples, ``missing`` sensors (a warning is issued for each);
        with a bones model also ``joints_rules (T, 21, 3)``, the joints with the rule bones."""
        q, lost = fill_gaps(imu_quat, valid)
        missing = [s for i, s in enumerate(self.sensors) if lost[:, i].all()]
        for s in missing:
            warnings.warn(f"IMU sensor {s!r} has no valid sample in this sequence: bone {SENSOR_BONE[s]!r} "
                          "follows the rule for bones without a sensor", stacklevel=2)
        bq = bone_rotations(q, self.q_ref, self.q_ib)
        pos, gq = solve_pose(bq, self.skeleton, root_pos, self.sensors, bones=self.bones, posture=self.posture)
        out = dict(joints=pos[:, self._tc_idx], bone_quat=gq[:, self._tc_idx], lost=lost, missing=missing)
        if self.bones is not None:
            out["joints_rules"] = solve_pose(bq, self.skeleton, root_pos, self.sensors,
                                             posture=self.posture_rules)[0][:, self._tc_idx]
        return out

    def estimate(self, imu_quat: np.ndarray, root_pos: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Joint positions ``(T, 21, 3)`` metres, Z up, TC_JOINTS order.

        ``imu_quat (T, S, 4)`` w x y z sensor -> Xsens global; ``root_pos (T, 3)`` the external
        root (Hips) trajectory; ``valid (T, S)`` optional packet flags (lost samples are slerped).
        """
        return self.solve(imu_quat, root_pos, valid)["joints"]


@dataclass
class InertialResult:
    """Output of :func:`estimate_sequence` (metres, Z-up internal frame, w x y z).

    Attributes:
        joints: ``(T, 21, 3)`` in TC_JOINTS order, placed at the external root.
        bone_quat: ``(T, 21, 4)`` global bone rotations (rest = I).
        root_pos: ``(T, 3)`` the root trajectory used.
        lost: ``(T, 13)`` samples that were lost and filled by slerp.
        missing: sensors absent for the whole sequence.
        q_ref, q_ib: ``(13, 4)`` the calibration used (internal convention).
        calib_residual_deg: ``(13,)`` when estimated from a pose, else None.
        info: where calibration, bone lengths and root came from, and diagnostics.
        errors: when the sequence has ground truth: ``mpjpe_abs_mm``, ``mpjpe_rel_mm`` (root
            subtracted from both) and ``per_joint_rel_mm {joint: mm}``.
        skeleton: the subject's skeleton the joints were solved with.
        joints_rules: with a bones model, ``(T, 21, 3)`` the joints with the rule bones (the
            baseline); else None.
        posture: ``(J, 4)`` the subject's posture offsets of the bones without a sensor that
            ``joints`` used (:func:`bone_posture`, skeleton order), or None.
    """

    joints: np.ndarray
    bone_quat: np.ndarray
    root_pos: np.ndarray
    lost: np.ndarray
    missing: list
    q_ref: np.ndarray
    q_ib: np.ndarray
    calib_residual_deg: np.ndarray | None
    info: dict = field(default_factory=dict)
    errors: dict | None = None
    skeleton: Skeleton | None = None
    joints_rules: np.ndarray | None = None
    posture: np.ndarray | None = None


def joint_errors(pred: np.ndarray, gt: np.ndarray, root: str = "Hips") -> dict:
    """MPJPE in mm of ``pred`` vs ``gt`` ``(T, 21, 3)`` metres: absolute and root-relative (NaN skipped)."""
    r = TC_JOINTS.index(root)
    d_abs = np.linalg.norm(pred - gt, axis=-1) * 1000
    d_rel = np.linalg.norm((pred - pred[:, r:r + 1]) - (gt - gt[:, r:r + 1]), axis=-1) * 1000
    return dict(mpjpe_abs_mm=float(np.nanmean(d_abs)), mpjpe_rel_mm=float(np.nanmean(d_rel)),
                per_joint_rel_mm={n: float(v) for n, v in zip(TC_JOINTS, np.nanmean(d_rel, axis=0))})


def _subject_skeleton(seq, calib: slice, bone_lengths: str, height: float):
    """(skeleton, source) by ``bone_lengths``: 'auto' | 'gt' | 'bvh' | 'default'."""
    from totalcap.sim.core.topology import default_skeleton

    has_gt = getattr(seq, "gt_pos", None) is not None and getattr(seq, "gt_ori", None) is not None
    if bone_lengths in ("auto", "gt") and has_gt:
        return skeleton_from_frames(seq.gt_pos[calib], seq.gt_ori[calib]), "ground truth of the calibration frames"
    if bone_lengths == "gt":
        raise ValueError("bone_lengths='gt' but the sequence has no ground truth")
    bvh = getattr(seq, "bvh_path", None)
    if bone_lengths in ("auto", "bvh") and bvh:
        from totalcap.sim.formats.bvh import read_bvh

        sk = read_bvh(bvh).skeleton
        return sk.subset([n for n in TC_JOINTS]), f"skeleton BVH {bvh}"
    if bone_lengths == "bvh":
        raise ValueError("bone_lengths='bvh' but the sequence has no BVH")
    return default_skeleton(height).subset(list(TC_JOINTS)), f"default skeleton scaled to {height:.2f} m"


def _subject_posture(seq, calib: slice, skel: Skeleton, bones, how: str):
    """``(posture, posture_rules, source)`` by ``how``: 'auto' | 'gt' | 'none' (:func:`bone_posture`
    on the ground truth of the calibration frames; 'auto': when the sequence has it)."""
    if how not in ("auto", "gt", "none"):
        raise ValueError(f"bone_posture must be 'auto', 'gt' or 'none', got {how!r}")
    gt_ori = getattr(seq, "gt_ori", None)
    if how == "none" or (how == "auto" and gt_ori is None):
        return None, None, "none (the posture of the rules or the bones model)"
    if gt_ori is None:
        raise ValueError("bone_posture='gt' but the sequence has no ground-truth orientations")
    q = np.asarray(gt_ori, float)[calib]
    posture = bone_posture(q, skel, bones)
    if posture is None:
        if how == "gt":
            raise ValueError("bone_posture='gt' but no calibration frame has finite ground-truth orientations")
        return None, None, "none (no calibration frame with finite ground-truth orientations)"
    rules = posture if bones is None else bone_posture(q, skel)
    return posture, rules, "ground truth of the calibration frames"


def _imu_streams(seq) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``quat (T, 13, 4)``, ``acc (T, 13, 3)`` or None and ``valid (T, 13)`` or None of
    ``seq.imu``, in :data:`TC_SENSORS` order, cut to the ground truth's length when shorter."""
    imu = seq.imu
    quat = np.asarray(imu.quat, float)
    T = quat.shape[0]
    gt_pos = getattr(seq, "gt_pos", None)
    if gt_pos is not None:
        T = min(T, len(gt_pos))
    quat = quat[:T]
    acc = None if getattr(imu, "acc", None) is None else np.asarray(imu.acc)[:T]
    valid = None
    if getattr(imu, "valid", None) is not None:
        # a sample with a finite quaternion but a NaN in another channel is a sample without that
        # channel (an export lacking gyro/mag), not a lost one; lost samples are the flagged rest
        others = [np.asarray(x)[:T] for x in (imu.acc, imu.gyro, imu.mag) if x is not None]
        partial = np.isfinite(quat).all(-1) & ~np.all([np.isfinite(x).all(-1) for x in others], axis=0) \
            if others else np.zeros(quat.shape[:2], bool)
        valid = np.asarray(imu.valid)[:T] | partial
    sensors = tuple(getattr(imu, "names", TC_SENSORS))
    if set(sensors) != set(TC_SENSORS):
        raise ModalityUnavailable(f"sequence IMU names {sensors} are not the 13 TotalCapture sensors")
    order = [sensors.index(s) for s in TC_SENSORS]
    quat = quat[:, order]
    valid = None if valid is None else valid[:, order]
    acc = None if acc is None else acc[:, order]
    return quat, acc, valid


def _sequence_calibration(seq, filled: np.ndarray, calib: slice, calibration: str, pose, heading, facing,
                          info: dict, acc: np.ndarray | None = None, fps: float = 60.0):
    """``(q_ref, q_ib, residual_deg or None)`` for :func:`estimate_sequence`'s ``calibration``
    rule, from the files (checked against the ground truth of the ``calib`` frames when there is
    one) or estimated from the pose; what was done goes into ``info``."""
    gt_ori = getattr(seq, "gt_ori", None)
    have_files = getattr(seq, "calib_ref", None) is not None and getattr(seq, "calib_bone", None) is not None
    bones = [TC_JOINTS.index(SENSOR_BONE[s]) for s in TC_SENSORS]
    if calibration == "files" or (calibration == "auto" and have_files):
        if not have_files:
            raise ValueError("calibration='files' but the sequence has no calibration files")
        q_ref, q_ib = np.asarray(seq.calib_ref, float), np.asarray(seq.calib_bone, float)
        info["calibration"] = "files (calib_imu_ref, calib_imu_bone)"
        if gt_ori is not None:
            # check the files against the ground truth of the calibration frames
            gt_b = np.asarray(gt_ori, float)[calib][:, bones]
            ang = cv.quat_angle(bone_rotations(filled[calib], q_ref, q_ib), gt_b)
            res_files = np.degrees(np.sqrt(np.nanmean(ang**2, axis=0)))
            info["calib_files_residual_deg"] = {s: round(float(v), 3) for s, v in zip(TC_SENSORS, res_files)}
            if np.nanmax(res_files) > 10.0:
                warnings.warn(f"the calibration files disagree with the ground truth of the first {calib.stop} "
                              f"frames by up to {np.nanmax(res_files):.1f}° (calibration='pose' estimates it from "
                              "the ground truth instead)", stacklevel=3)
        return q_ref, q_ib, None
    if calibration in ("pose", "auto"):
        gt_calib = None if gt_ori is None else np.asarray(gt_ori, float)[calib][:, bones]
        gt_pos = getattr(seq, "gt_pos", None)
        if gt_calib is None and gt_pos is not None and np.isfinite(np.asarray(gt_pos, float)[calib]).any():
            pose, facing = pose_from_positions(np.asarray(gt_pos, float)[calib])    # (a): facing and limbs
            info["calib_pose_from"] = "ground-truth positions of the calibration frames"
        r = _calibrate(filled[calib], gt_calib, pose, heading, imu_motion=filled, facing=facing, fps=fps,
                       acc_motion=acc)
        info["calibration"] = f"estimated from the first {calib.stop} frames"
        info.update({f"calib_{k}": v for k, v in r["info"].items()})
        return r["q_ref"], r["q_ib"], r["residual_deg"]
    raise ValueError(f"calibration must be 'auto', 'files' or 'pose', got {calibration!r}")


def _root_trajectory(root, gt_pos, T: int, info: dict) -> np.ndarray:
    """``(T, 3)`` metres, Z up, for :func:`estimate_sequence`'s ``root`` rule; its source goes into ``info``."""
    if isinstance(root, str) and root == "auto":
        root = "gt" if gt_pos is not None else None
    if isinstance(root, str) and root == "gt":
        if gt_pos is None:
            raise ValueError("root='gt' but the sequence has no ground truth")
        root_pos, info["root"] = np.asarray(gt_pos, float)[:T, TC_JOINTS.index("Hips")], "ground truth"
    elif root is None:
        root_pos, info["root"] = np.zeros((T, 3)), "origin (root-relative only)"
    else:
        root_pos = np.asarray(root, float)[:T]
        if root_pos.shape != (T, 3):
            raise ValueError(f"root trajectory must be ({T}, 3), got {root_pos.shape}")
        info["root"] = "external trajectory"
    return root_pos


def estimate_sequence(seq, root="auto", *, calibration: str = "auto", pose: str = "tpose",
                      calib_seconds: float = 1.0, bone_lengths: str = "auto", height: float = 1.75,
                      heading: float | None = None, facing: float = 0.0, skeleton: Skeleton | None = None,
                      drop_repeats: bool = False, bones=None, bone_posture: str = "auto") -> InertialResult:
    """Run the inertial branch on a dataset :class:`Sequence` (synthetic or real, same code).

    Args:
        seq: from ``totalcap.sim.formats.totalcapture.load_sequence`` (reads ``imu.quat/valid/acc``,
            ``calib_ref``, ``calib_bone``, ``gt_pos``, ``gt_ori``, ``bvh_path``, ``fps``).
        root: ``'gt'`` (ground-truth Hips, for root-relative evaluation), ``None`` (origin), a
            ``(T, 3)`` external trajectory in metres, Z up (e.g. the visual branch's PVH root), or
            ``'auto'``: the ground truth when the sequence has it, else the origin.
        calibration: ``'files'`` (the sequence's calib_imu_ref / calib_imu_bone), ``'pose'``
            (estimated from the first ``calib_seconds``; ground-truth bones of those frames are used
            when the sequence has them, else ``pose``) or ``'auto'`` (files when present).
        bone_lengths: ``'gt'`` (measured on the calibration frames), ``'bvh'``, ``'default'``
            (``totalcap.sim.core.topology.default_skeleton(height)``) or ``'auto'`` (the first available of these).
        heading: ψ (radians) if known, for pose calibration.
        facing: for pose calibration without ground truth, the subject's heading during the pose
            (radians about Z, 0 = facing +X; see :func:`calibrate_from_pose`).
        skeleton: the subject's skeleton, overriding ``bone_lengths``.
        drop_repeats: treat a sample repeating the previous one exactly (quaternion and acc) as
            lost: for real streams that hold lost packets without flagging them (off by default:
            noise-free simulated data repeat exactly while a bone is still).
        bones: optional learned model of the bones without a sensor
            (:class:`totalcap.estimator.bone_model.BoneModel`): ``joints`` use it and
            ``joints_rules`` holds the rules' answer; None: the rules.
        bone_posture: ``'gt'`` (the subject's posture of the bones without a sensor, measured on
            the ground truth of the calibration frames like the bone lengths: :func:`bone_posture`),
            ``'none'`` (the rules' or the bones model's posture) or ``'auto'`` (``'gt'`` when the
            sequence has ground-truth orientations).

    Returns:
        :class:`InertialResult`, with ``errors`` when the sequence has ground-truth positions.
    """
    gt_pos = getattr(seq, "gt_pos", None)
    quat, acc, valid = _imu_streams(seq)
    T = quat.shape[0]
    fps = float(getattr(seq, "fps", 60.0) or 60.0)
    calib = slice(0, max(1, int(round(calib_seconds * fps))))
    info: dict = {}
    if getattr(seq, "streams", None) is not None:
        info["streams"] = seq.streams.to_dict()
    filled, lost = fill_gaps(quat, valid, acc, drop_repeats=drop_repeats)
    acc_kept = None if acc is None else np.where(lost[..., None], np.nan, np.asarray(acc, float))
    q_ref, q_ib, residual = _sequence_calibration(seq, filled, calib, calibration, pose, heading, facing, info,
                                                  acc_kept, fps)
    if skeleton is not None:
        skel, info["bone_lengths"] = skeleton, "given"
    else:
        skel, info["bone_lengths"] = _subject_skeleton(seq, calib, bone_lengths, height)
    posture, posture_rules, info["bone_posture"] = _subject_posture(seq, calib, skel, bones, bone_posture)
    root_pos = _root_trajectory(root, gt_pos, T, info)

    est = InertialEstimator(skel, q_ref, q_ib, bones=bones, posture=posture, posture_rules=posture_rules)
    out = est.solve(filled, root_pos, valid=~lost)
    info["lost_fraction"] = float(lost.mean())
    if bones is not None:
        info["bones"] = "learned (the bones model), the rules where it cannot run"
    errors = None
    if gt_pos is not None:
        errors = joint_errors(out["joints"], np.asarray(gt_pos, float)[:T])
    return InertialResult(joints=out["joints"], bone_quat=out["bone_quat"], root_pos=root_pos, lost=lost,
                          missing=out["missing"], q_ref=q_ref, q_ib=q_ib, calib_residual_deg=residual,
                          info=info, errors=errors, skeleton=skel, joints_rules=out.get("joints_rules"),
                          posture=posture)
