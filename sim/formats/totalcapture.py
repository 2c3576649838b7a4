"""TotalCapture files: readers, streaming writers, discovery and one-call loading.

The file conventions (FORMATS.md) are converted **here and nowhere else**:

* ``gt_skel_gbl_pos.txt``: inches, Vicon **Y up**  <->  metres, Z up (``YUP_TO_ZUP``).
* ``gt_skel_gbl_ori.txt``: each joint's global rotation in the Vicon Y-up frame, quaternion
  order ``'xyzw'`` (default) or ``'wxyz'`` (a reader option; FORMATS.md marks it unconfirmed),
  bone frames of one of :data:`GT_ORI_CONVENTIONS`  <->  w x y z in the internal Z-up frame
  with rest = identity, ``R_int = YUP_TO_ZUP @ R_file @ C_bᵀ`` (:func:`gt_ori_to_internal`).
  ``'tc-solved'`` (the real files, and what the generator writes): ``C_b`` is the bone's frame in
  the solved skeleton's rest pose (:func:`gt_rest_frames`: X to the subject's right, Y backward,
  Z down for straight bones); ``'rest-identity'``: ``C_b = YUP_TO_ZUP``. The reader detects the
  convention from the file's first second (:func:`detect_gt_ori_convention`), checks it against
  ``manifest.json`` (``gt_ori_convention``; a manifest without it means ``'rest-identity'``) and
  warns naming the file when they differ. The default order comes from ``manifest.json``
  (``gt_ori_quat_order``) when present, else ``'xyzw'`` (what the simulator writes, and what a
  check of a real recording against its IMUs found right).
* ``*.sensors``: quaternion w x y z (sensor -> Xsens global, Z up), acceleration m/s²
  in the sensor frame with gravity, gyro rad/s, magnetometer normalised; no conversion.
* ``*_calib_imu_ref.txt`` / ``*_calib_imu_bone.txt``: ``Name x y z w`` (scalar last) in
  the Vicon frame: ``R_bone_vicon = R_ref @ R_imu @ R_ib.T``. :func:`read_imu_calibration`
  returns the file's rotations (w x y z, Vicon frame); :func:`load_sequence` converts them to
  the internal frame (``R_ref_int = YUP_TO_ZUP @ R_ref`` by :func:`imu_calibration_to_internal`,
  ``R_ib_int = C_b @ R_ib`` by :func:`bone_calibration_to_internal`, the bone frames of the
  orientation file's convention; ``*_from_internal`` / :func:`imu_calibration_to_vicon` are the
  inverses) so that ``R_bone_int = R_ref_int @ R_imu @ R_ib_int.T`` gives :attr:`Sequence.gt_ori`.
* ``calibration.cal``: :func:`totalcap.sim.formats.calibration.read_calibration` (cameras in the
  internal frame; a sequence's own file before the dataset's, :func:`discover`). Matte videos: :mod:`totalcap.sim.formats.mattes`. File names:
  :mod:`totalcap.sim.formats.layout`.

Every text file is read through :mod:`totalcap.sim.formats.text` (UTF-8, a byte-order mark
dropped; numbers finite and in range): a problem is a :class:`FormatError` naming the file,
line and field. Positions are accepted up to ``±MAX_POSITION_M`` (10 km), sensor values up to
``±MAX_SENSOR_VALUE``; a ground-truth file needs at least one frame.

Writers stream (one frame at a time, memory flat), write under a temporary name and rename
onto the final name when closed; leaving a ``with`` block by an exception removes the
temporary file.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import Camera
from totalcap.sim.core.errors import FormatError, atomic_path
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_PARENTS, TC_SENSORS
from totalcap.sim.formats import layout
from totalcap.sim.formats import text as tx
from totalcap.sim.formats.alignment import Alignment, align_streams
from totalcap.sim.formats.calibration import read_calibration
from totalcap.sim.formats.mattes import MatteReader, StreamWriter

QUAT_ORDERS = ("xyzw", "wxyz")
DEFAULT_QUAT_ORDER = "xyzw"
MANIFEST_QUAT_KEY = "gt_ori_quat_order"
"""Key of ``manifest.json`` naming the quaternion order of ``gt_skel_gbl_ori.txt``."""

POS_DECIMALS = 8
"""Decimals of inches written in ``gt_skel_gbl_pos.txt`` (5e-9 in = 1.3e-10 m)."""
QUAT_DECIMALS = 10
IMU_DECIMALS = 8
MAX_SENSOR_VALUE = 1e6
"""Largest accepted ``|value|`` in a ``.sensors`` file (m/s², rad/s, a.u., quaternion components)."""

_Q_Y2Z = cv.mat_to_quat(cv.YUP_TO_ZUP)  # w x y z of the Y-up -> Z-up rotation


# ---------------------------------------------------------------------------
# Frame conversions of the ground truth
# ---------------------------------------------------------------------------
def vicon_to_internal_quat(q: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 4)`` w x y z in the Vicon Y-up frame -> the internal Z-up frame
    (conjugation by :data:`~totalcap.sim.core.conventions.YUP_TO_ZUP`; rest = identity in both)."""
    return cv.quat_mul(cv.quat_mul(_Q_Y2Z, q), cv.quat_conj(_Q_Y2Z))


def internal_to_vicon_quat(q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`vicon_to_internal_quat`."""
    return cv.quat_mul(cv.quat_mul(cv.quat_conj(_Q_Y2Z), q), _Q_Y2Z)


def imu_calibration_to_internal(q: np.ndarray) -> np.ndarray:
    """An IMU calibration rotation ``(..., 4)`` w x y z as the files hold it (``R_ref`` or ``R_ib``
    of ``R_bone_vicon = R_ref R_imu R_ibᵀ``, Vicon Y-up frame) -> the internal one,
    ``YUP_TO_ZUP · R``, so that ``R_ref_int R_imu R_ib_intᵀ`` is the bone rotation in the Z-up frame."""
    return cv.quat_mul(_Q_Y2Z, q)


def imu_calibration_to_vicon(q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`imu_calibration_to_internal` (``ZUP_TO_YUP · R``)."""
    return cv.quat_mul(cv.quat_conj(_Q_Y2Z), q)


# ---------------------------------------------------------------------------
# Bone-frame convention of gt_skel_gbl_ori.txt
# ---------------------------------------------------------------------------
GT_ORI_CONVENTIONS = ("tc-solved", "rest-identity")
"""Bone-frame conventions of ``gt_skel_gbl_ori.txt``: ``'tc-solved'`` (the real files: each bone's
rotation maps its solved-skeleton rest frame, :func:`gt_rest_frames`, to the Vicon world) and
``'rest-identity'`` (the bone frame is the Vicon world's axes in the rest pose)."""
DEFAULT_GT_ORI_CONVENTION = "tc-solved"
MANIFEST_CONVENTION_KEY = "gt_ori_convention"
"""Key of ``manifest.json`` naming the bone-frame convention of ``gt_skel_gbl_ori.txt``; a manifest
without it (an older generator) means ``'rest-identity'``."""

# bone -> (the axis, in the bone's own frame, that points to its child joint, that child or None).
# Without a child among the 21 joints the direction is the one from the parent to the joint.
_REST_CHILD_AXIS: dict[str, tuple[tuple[float, float, float], str | None]] = {
    **{b: ((0.0, 0.0, -1.0), c) for b, c in (("Hips", "Spine"), ("Spine", "Spine1"), ("Spine1", "Spine2"),
                                             ("Spine2", "Spine3"), ("Spine3", "Neck"), ("Neck", "Head"),
                                             ("Head", None))},
    **{f"{s}{b}": ((0.0, 0.0, 1.0), f"{s}{c}") for s in ("Right", "Left")
       for b, c in (("UpLeg", "Leg"), ("Leg", "Foot"))},
    **{f"Right{b}": ((1.0, 0.0, 0.0), c and f"Right{c}") for b, c in
       (("Shoulder", "Arm"), ("Arm", "ForeArm"), ("ForeArm", "Hand"), ("Hand", None))},
    **{f"Left{b}": ((-1.0, 0.0, 0.0), c and f"Left{c}") for b, c in
       (("Shoulder", "Arm"), ("Arm", "ForeArm"), ("ForeArm", "Hand"), ("Hand", None))},
}
_FORWARD = np.array([1.0, 0.0, 0.0])   # the rest pose faces +X (internal frame; topology.default_skeleton)
_DEFAULT_REST: list[np.ndarray] = []   # gt_rest_frames() of the default skeleton, computed once
_UPRIGHT_BONES = ("Hips", "Spine", "Spine1", "Spine2", "Spine3", "RightUpLeg", "RightLeg", "LeftUpLeg", "LeftLeg")


def _check_convention(convention: str, allow_auto: bool = False) -> str:
    c = str(convention).lower()
    ok = GT_ORI_CONVENTIONS + (("auto",) if allow_auto else ())
    if c not in ok:
        raise ValueError(f"gt_skel_gbl_ori convention must be one of {ok}, got {convention!r}")
    return c


def gt_rest_frames(skeleton=None) -> np.ndarray:
    """Each bone's own frame in the rest pose of the solved skeleton: ``(21, 4)`` w x y z, bone frame
    -> internal world, :data:`TC_JOINTS` order (the ``'tc-solved'`` convention).

    Derived from ``skeleton``'s rest pose (a :class:`~totalcap.sim.core.skeleton.Skeleton` holding the
    21 joints, rest facing +X; default :func:`totalcap.sim.core.topology.tc_skeleton`): the bone
    axis of :data:`_REST_CHILD_AXIS` (−Z for the spine bones, neck and head, +Z for the legs, +X for
    the right arm bones, −X for the left ones; FORMATS.md) points to the child joint, and the bone's
    −Y axis points forward, made orthogonal to that direction. The feet take their shank's frame.
    For a rest pose with straight, axis-aligned bones (the default skeletons) every bone gets the
    same frame: X to the subject's right, Y backward, Z down (the solved BVH's axes)."""
    from totalcap.sim.core.topology import tc_skeleton

    if skeleton is None:
        if _DEFAULT_REST:
            return _DEFAULT_REST[0].copy()
        _DEFAULT_REST.append(gt_rest_frames(tc_skeleton()))
        return _DEFAULT_REST[0].copy()
    sk = skeleton
    rest = sk.rest_positions()
    out = np.empty((len(TC_JOINTS), 4))
    for i, b in enumerate(TC_JOINTS):
        if b not in _REST_CHILD_AXIS:                       # the feet: their parent's (the shank's) frame
            out[i] = out[TC_JOINTS.index(TC_PARENTS[b])]
            continue
        axis, child = _REST_CHILD_AXIS[b]
        j = sk.index(b)
        d = rest[sk.index(child)] - rest[j] if child else rest[j] - rest[sk.index(TC_PARENTS[b])]
        d = d / np.linalg.norm(d)
        f = _FORWARD - (_FORWARD @ d) * d
        f = f / np.linalg.norm(f)
        a, r = np.array(axis), np.array([0.0, -1.0, 0.0])
        world = np.stack([d, f, np.cross(d, f)], axis=1)
        bone = np.stack([a, r, np.cross(a, r)], axis=1)
        out[i] = cv.mat_to_quat(world @ bone.T)
    return cv.quat_canonical(out)


def _rest_frames_vicon(convention: str, skeleton=None) -> np.ndarray:
    """``(21, 4)``: the bone frames at rest, internal world (``YUP_TO_ZUP`` for ``'rest-identity'``)."""
    if _check_convention(convention) == "rest-identity":
        return np.tile(_Q_Y2Z, (len(TC_JOINTS), 1))
    return gt_rest_frames(skeleton)


def gt_ori_to_internal(q: np.ndarray, convention: str = DEFAULT_GT_ORI_CONVENTION, skeleton=None) -> np.ndarray:
    """Bone rotations ``(..., 21, 4)`` w x y z as ``gt_skel_gbl_ori.txt`` holds them (Vicon Y-up world,
    bone frames of ``convention``) -> the internal Z-up frame with rest = identity:
    ``G = YUP_TO_ZUP · R_file · C_bᵀ`` with ``C_b`` the bone's rest frame (:func:`gt_rest_frames`;
    ``YUP_TO_ZUP`` under ``'rest-identity'``). ``skeleton``: whose rest pose defines ``C_b``."""
    if _check_convention(convention) == "rest-identity":
        return vicon_to_internal_quat(q)
    return cv.quat_mul(cv.quat_mul(_Q_Y2Z, q), cv.quat_conj(gt_rest_frames(skeleton)))


def gt_ori_from_internal(quat: np.ndarray, convention: str = DEFAULT_GT_ORI_CONVENTION, skeleton=None) -> np.ndarray:
    """Inverse of :func:`gt_ori_to_internal`: internal rest-identity ``(..., 21, 4)`` -> the file's."""
    if _check_convention(convention) == "rest-identity":
        return internal_to_vicon_quat(quat)
    return cv.quat_mul(cv.quat_conj(_Q_Y2Z), cv.quat_mul(quat, gt_rest_frames(skeleton)))


def bone_calibration_to_internal(q_ib: np.ndarray, names: tuple[str, ...] = TC_SENSORS,
                                 convention: str = DEFAULT_GT_ORI_CONVENTION, skeleton=None) -> np.ndarray:
    """``calib_imu_bone`` rotations ``(S, 4)`` as the file holds them (``R_ib`` of
    ``R_bone_file = R_ref R_imu R_ibᵀ``, bone frames of ``convention``) -> the internal ``C_b · R_ib``
    (sensor -> rest-identity bone frame, internal axes), so that ``R_ref_int R_imu R_ib_intᵀ`` is the
    internal bone rotation. Sensors not in :data:`SENSOR_BONE` keep ``YUP_TO_ZUP · R_ib``."""
    C = _rest_frames_vicon(convention, skeleton)
    idx = [TC_JOINTS.index(SENSOR_BONE[n]) if n in SENSOR_BONE else None for n in names]
    Cs = np.array([C[i] if i is not None else _Q_Y2Z for i in idx])
    return cv.quat_mul(Cs, q_ib)


def bone_calibration_from_internal(q_ib: np.ndarray, names: tuple[str, ...] = TC_SENSORS,
                                   convention: str = DEFAULT_GT_ORI_CONVENTION, skeleton=None) -> np.ndarray:
    """Inverse of :func:`bone_calibration_to_internal` (what a ``calib_imu_bone`` file holds)."""
    C = _rest_frames_vicon(convention, skeleton)
    idx = [TC_JOINTS.index(SENSOR_BONE[n]) if n in SENSOR_BONE else None for n in names]
    Cs = np.array([C[i] if i is not None else _Q_Y2Z for i in idx])
    return cv.quat_mul(cv.quat_conj(Cs), q_ib)


def gt_ori_uprightness(q_file: np.ndarray, convention: str, skeleton=None) -> float:
    """How upright the spine and leg bones stand when ``q_file (T, 21, 4)`` (w x y z, Vicon) is read
    as ``convention``: the median over frames and those bones of ``ẑ · G ẑ`` (internal frame,
    rest = identity). About 1 for a standing subject read in the right convention, about 0 in
    the other (the two differ by ~90° about a horizontal axis)."""
    G = gt_ori_to_internal(q_file, convention, skeleton)[:, [TC_JOINTS.index(b) for b in _UPRIGHT_BONES]]
    up = cv.quat_rotate(G, np.array([0.0, 0.0, 1.0]))[..., 2]
    up = up[np.isfinite(up)]
    return float(np.median(up)) if up.size else float("nan")


def detect_gt_ori_convention(q_file: np.ndarray, frames: int = 60, skeleton=None) -> tuple[str | None, dict]:
    """The bone-frame convention a ``gt_skel_gbl_ori.txt`` (``q_file (T, 21, 4)`` w x y z, Vicon) was
    written in, from its first ``frames`` frames (the real recordings' T-pose; any standing pose
    works): the convention under which the spine and legs stand upright
    (:func:`gt_ori_uprightness` ≥ 0.7 while the other's is below 0.5). Returns ``(convention or
    None when neither is clear, {convention: uprightness})``."""
    q = np.asarray(q_file, float)[:max(1, int(frames))]
    scores = {c: round(gt_ori_uprightness(q, c, skeleton), 3) for c in GT_ORI_CONVENTIONS}
    a, b = GT_ORI_CONVENTIONS
    for c, o in ((a, b), (b, a)):
        if scores[c] >= 0.7 and not scores[o] >= 0.5:
            return c, scores
    return None, scores


def gt_ori_fk_agreement(q_file: np.ndarray, gt_pos: np.ndarray, convention: str, skeleton=None,
                        step: int = 10) -> float:
    """How well ``q_file (T, 21, 4)`` (w x y z, Vicon), read as ``convention``, turns each bone's rest
    direction to its child (the rest pose of ``skeleton``, default :func:`totalcap.sim.core.topology.tc_skeleton`)
    onto the direction to that child in ``gt_pos (T, 21, 3)`` (metres, internal): the median over
    every ``step``-th frame and the bones with a child of the cosine between them. About 1 in the
    right convention whatever the pose, far less in the other (their bone frames differ by ~90°)."""
    from totalcap.sim.core.topology import tc_skeleton

    sk = skeleton or tc_skeleton()
    rest = sk.rest_positions()
    pairs = [(TC_JOINTS.index(b), TC_JOINTS.index(c), sk.index(b), sk.index(c))
             for b, (_, c) in _REST_CHILD_AXIS.items() if c is not None]
    T = min(len(q_file), len(gt_pos))
    G = gt_ori_to_internal(np.asarray(q_file, float)[:T:step], convention, skeleton)
    P = np.asarray(gt_pos, float)[:T:step]
    cos = []
    for jb, jc, kb, kc in pairs:
        d = rest[kc] - rest[kb]
        pred = cv.quat_rotate(G[:, jb], d / np.linalg.norm(d))
        act = P[:, jc] - P[:, jb]
        with np.errstate(invalid="ignore", divide="ignore"):
            cos.append(np.sum(pred * act, -1) / np.linalg.norm(act, axis=-1))
    c = np.concatenate(cos) if cos else np.zeros(0)
    c = c[np.isfinite(c)]
    return float(np.median(c)) if c.size else float("nan")


def detect_gt_ori_convention_from_positions(q_file: np.ndarray, gt_pos: np.ndarray,
                                            skeleton=None) -> tuple[str | None, dict]:
    """The convention under which ``q_file`` agrees with the joint positions ``gt_pos`` (any pose:
    :func:`gt_ori_fk_agreement` ≥ 0.9 while the other's is below 0.7). Returns ``(convention or None,
    {convention: agreement})``."""
    scores = {c: round(gt_ori_fk_agreement(q_file, gt_pos, c, skeleton), 3) for c in GT_ORI_CONVENTIONS}
    a, b = GT_ORI_CONVENTIONS
    for c, o in ((a, b), (b, a)):
        if scores[c] >= 0.9 and not scores[o] >= 0.7:
            return c, scores
    return None, scores


def resolve_gt_ori_convention(q_file: np.ndarray, path, convention: str = "auto", expected: str | None = None,
                              frames: int = 60, skeleton=None, gt_pos: np.ndarray | None = None) -> str:
    """The convention to read ``q_file`` (from ``path``) with, warning when the file does not look like it.

    ``convention``: ``'auto'`` (what :func:`detect_gt_ori_convention` finds; when it finds nothing
    clear, ``expected`` (the manifest's) or :data:`DEFAULT_GT_ORI_CONVENTION`) or a name of
    :data:`GT_ORI_CONVENTIONS` (used as given). A warning names the file when the detected convention
    differs from ``expected`` or from the one given, and when ``'auto'`` finds nothing clear. With the
    joint positions ``gt_pos``, the convention under which the bones point at their children decides
    when it is clear (:func:`detect_gt_ori_convention_from_positions`: any pose; the first frames'
    uprightness assumes a standing start, and a take starting lying down reads upright in the wrong
    convention)."""
    convention = _check_convention(convention, allow_auto=True)
    found, scores = detect_gt_ori_convention(q_file, frames, skeleton)
    what = (f"its first {min(int(frames), len(q_file))} frames stand upright as {found!r}" if found else
            f"its first {min(int(frames), len(q_file))} frames fit no convention clearly")
    what += f" (uprightness {', '.join(f'{k} {v:g}' for k, v in scores.items())})"
    if gt_pos is not None:
        by_pos, agree = detect_gt_ori_convention_from_positions(q_file, gt_pos, skeleton)
        how = f"(agreement {', '.join(f'{k} {v:g}' for k, v in agree.items())})"
        if by_pos is not None:
            found, what = by_pos, f"its bones point at their children in gt_skel_gbl_pos.txt as {by_pos!r} {how}"
        else:
            what += f"; nor do its bones point at their children in gt_skel_gbl_pos.txt clearly {how}"
    if convention != "auto":
        if found is not None and found != convention:
            warnings.warn(f"{path}: bone-frame convention: {what}; read as {convention!r} as asked", stacklevel=3)
        return convention
    if found is None:
        use = expected or DEFAULT_GT_ORI_CONVENTION
        warnings.warn(f"{path}: bone-frame convention: {what}; read as {use!r}", stacklevel=3)
        return use
    if expected is not None and found != expected:
        warnings.warn(f"{path}: bone-frame convention: the manifest says {expected!r} but {what}; read as "
                      f"{found!r} (gt_ori_convention= / --gt-ori-convention overrides)", stacklevel=3)
    return found


def _check_order(order: str) -> str:
    o = str(order).lower()
    if o not in QUAT_ORDERS:
        raise ValueError(f"quaternion order must be one of {QUAT_ORDERS}, got {order!r}")
    return o


# ---------------------------------------------------------------------------
# Streaming text output
# ---------------------------------------------------------------------------
class _AtomicText:
    """A text file written line by line under a temporary name, renamed on :meth:`close`."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        self._f = open(self._tmp, "w", newline="\n")

    def write(self, text: str) -> None:
        self._f.write(text)

    def close(self) -> None:
        if self._f is None:
            return
        self._f.close()
        self._f = None
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        if self._f is None:
            return
        self._f.close()
        self._f = None
        err = RuntimeError("aborted")
        try:
            self._ctx.__exit__(RuntimeError, err, None)
        except RuntimeError:
            pass


_Stream = StreamWriter


# ---------------------------------------------------------------------------
# Ground truth: gt_skel_gbl_pos.txt, gt_skel_gbl_ori.txt
# ---------------------------------------------------------------------------
_HEADER = "\t".join(TC_JOINTS) + "\t\n"
_POS_FMT = "\t".join([f"%.{POS_DECIMALS}f %.{POS_DECIMALS}f %.{POS_DECIMALS}f"] * len(TC_JOINTS)) + "\t\n"
_ORI_FMT = "\t".join([" ".join([f"%.{QUAT_DECIMALS}f"] * 4)] * len(TC_JOINTS)) + "\t\n"


class GroundTruthWriter(_Stream):
    """Streaming writer of ``gt_skel_gbl_pos.txt`` and ``gt_skel_gbl_ori.txt`` in ``folder``.

    :meth:`write` takes one frame in the **internal** conventions: ``pos (21, 3)`` metres
    Z up and ``quat (21, 4)`` w x y z global rotations (rest = identity), joints in
    :data:`totalcap.sim.core.topology.TC_JOINTS` order; they are written in inches / the Vicon Y-up frame with
    the quaternion order ``quat_order`` and the bone frames of ``convention`` (default
    ``'tc-solved'``, the real files'; :func:`gt_ori_from_internal`, ``skeleton`` the rest pose).
    """

    def __init__(self, folder: str | os.PathLike, quat_order: str = DEFAULT_QUAT_ORDER,
                 convention: str = DEFAULT_GT_ORI_CONVENTION, skeleton=None):
        folder = Path(folder)
        self.quat_order = _check_order(quat_order)
        self.convention = _check_convention(convention)
        self._rest = skeleton
        self._pos = _AtomicText(folder / layout.GT_POS)
        self._ori = _AtomicText(folder / layout.GT_ORI)
        self._pos.write(_HEADER)
        self._ori.write(_HEADER)
        self.frames = 0

    def write(self, pos: np.ndarray | None = None, quat: np.ndarray | None = None) -> None:
        pos = np.asarray(pos, float)
        quat = np.asarray(quat, float)
        if pos.shape != (len(TC_JOINTS), 3) or quat.shape != (len(TC_JOINTS), 4):
            raise ValueError(f"ground truth frame: pos {pos.shape} / quat {quat.shape}, expected (21, 3) / (21, 4)")
        self._pos.write(format_gt_pos_line(pos))
        self._ori.write(format_gt_ori_line(quat, self.quat_order, self.convention, self._rest))
        self.frames += 1

    def close(self) -> None:
        self._pos.close()
        self._ori.close()

    def abort(self) -> None:
        self._pos.abort()
        self._ori.abort()


def format_gt_pos_line(pos: np.ndarray) -> str:
    """One line of ``gt_skel_gbl_pos.txt`` from ``pos (21, 3)`` metres, internal Z-up frame."""
    p = cv.zup_to_yup_points(np.asarray(pos, float)) / cv.INCH
    return _POS_FMT % tuple(p.ravel())


def format_gt_ori_line(quat: np.ndarray, quat_order: str = DEFAULT_QUAT_ORDER,
                       convention: str = DEFAULT_GT_ORI_CONVENTION, skeleton=None) -> str:
    """One line of ``gt_skel_gbl_ori.txt`` from ``quat (21, 4)`` w x y z, internal frame, rest = identity
    (written in the bone frames of ``convention``: :func:`gt_ori_from_internal`)."""
    q = cv.quat_canonical(gt_ori_from_internal(np.asarray(quat, float), convention, skeleton))
    if _check_order(quat_order) == "xyzw":
        q = q[:, [1, 2, 3, 0]]
    return _ORI_FMT % tuple(q.ravel())


def write_ground_truth(folder, pos: np.ndarray, quat: np.ndarray, quat_order: str = DEFAULT_QUAT_ORDER,
                       convention: str = DEFAULT_GT_ORI_CONVENTION) -> None:
    """Write both ground-truth files from ``pos (T, 21, 3)`` m and ``quat (T, 21, 4)`` wxyz (internal,
    rest = identity; the orientation file in the bone frames of ``convention``)."""
    with GroundTruthWriter(folder, quat_order, convention) as w:
        for p, q in zip(pos, quat):
            w.write(p, q)


def _gt_columns(path: Path, header: str) -> tuple[list[str], list[int]]:
    """The header's joint names and, per TC_JOINTS joint, its column."""
    names = [n.strip() for n in header.split("\t") if n.strip()]
    lower = [n.lower() for n in names]
    missing = [j for j in TC_JOINTS if j.lower() not in lower]
    if missing:
        raise FormatError(path, 1, f"header: joints missing: {missing}")
    return names, [lower.index(j.lower()) for j in TC_JOINTS]


def _gt_row(path: Path, ln: int, line: str, names: list[str], width: int, what: str) -> np.ndarray:
    """One frame line -> ``(len(names), width)`` in file units."""
    fields = [f for f in line.split("\t") if f.strip()]
    if len(fields) != len(names):
        raise FormatError(path, ln, f"{what}: expected {len(names)} tab-separated joint fields, found {len(fields)}")
    row = np.empty((len(names), width))
    for j, f in enumerate(fields):
        parts = f.split()
        if len(parts) != width:
            raise FormatError(path, ln, f"{what} of {names[j]}: expected {width} numbers, found {len(parts)}")
        try:
            row[j] = [float(x) for x in parts]
        except ValueError:
            raise FormatError(path, ln, f"{what} of {names[j]}: not a number in {f.strip()!r}") from None
    if not np.all(np.isfinite(row)):
        j = int(np.nonzero(~np.isfinite(row).all(1))[0][0])
        raise FormatError(path, ln, f"{what} of {names[j]}: NaN or inf")
    return row


def _read_gt(path: Path, width: int, what: str, limit: float = np.inf) -> np.ndarray:
    """Parse a ground-truth file -> ``(T >= 1, 21, width)`` in file units, columns in TC_JOINTS
    order, every value within ``±limit``."""
    lines = tx.read_lines(path)
    if not lines:
        raise FormatError(path, 1, "header: empty file, expected the 21 joint names")
    names, order = _gt_columns(path, lines[0])
    rows = []
    for ln, line in enumerate(lines[1:], start=2):
        if line.strip():
            row = _gt_row(path, ln, line, names, width, what)
            if np.any(np.abs(row) > limit):
                j = int(np.nonzero((np.abs(row) > limit).any(1))[0][0])
                raise FormatError(path, ln, f"{what} of {names[j]}: {np.abs(row[j]).max():g} is out of range "
                                            f"[-{limit:g}, {limit:g}]")
            rows.append(row[order])
    if not rows:
        raise FormatError(path, 2, f"{what}: no frames (the file holds only its header)")
    return np.array(rows).reshape(len(rows), len(TC_JOINTS), width)


def read_gt_pos(path: str | os.PathLike) -> np.ndarray:
    """``gt_skel_gbl_pos.txt`` -> joint positions ``(T, 21, 3)``, **metres, internal Z-up**,
    joints in :data:`totalcap.sim.core.topology.TC_JOINTS` order (the header's names decide the columns)."""
    p = _read_gt(Path(path), 3, "position", tx.MAX_POSITION_M / cv.INCH)
    return cv.yup_to_zup_points(p * cv.INCH)


def read_gt_ori(path: str | os.PathLike, quat_order: str = DEFAULT_QUAT_ORDER, convention: str = "auto",
                expected: str | None = None, skeleton=None) -> np.ndarray:
    """``gt_skel_gbl_ori.txt`` -> global joint rotations ``(T, 21, 4)`` **w x y z, internal
    Z-up frame**, rest = identity. ``quat_order``: how the file lists each quaternion,
    ``'xyzw'`` (default) or ``'wxyz'``. ``convention``: the file's bone frames, ``'auto'``
    (detected from its first second, else ``expected``, else ``'tc-solved'``), ``'tc-solved'`` or
    ``'rest-identity'`` (:func:`resolve_gt_ori_convention`, which warns naming the file when it
    does not look like the convention used); ``skeleton``: whose rest pose defines the bone frames."""
    return _read_gt_ori(path, quat_order, convention, expected, skeleton)[0]


def _read_gt_ori(path, quat_order, convention, expected, skeleton, fps: float = 60.0, gt_pos=None):
    """:func:`read_gt_ori` -> ``(quat, the convention it was read in)``; ``gt_pos``: the sequence's joint
    positions (internal), for the convention's detection when its first frames are not a standing pose."""
    path = Path(path)
    q = _read_gt(path, 4, "quaternion")
    if _check_order(quat_order) == "xyzw":
        q = q[..., [3, 0, 1, 2]]
    with np.errstate(over="ignore"):
        n = np.linalg.norm(q, axis=-1)
    if q.size and np.any(np.abs(n - 1.0) > 1e-3):
        t, j = (int(a[0]) for a in np.nonzero(np.abs(n - 1.0) > 1e-3))
        raise FormatError(path, t + 2, f"quaternion of {TC_JOINTS[j]}: norm {n[t, j]:.4f}, not a unit quaternion")
    q = q / n[..., None]
    conv = resolve_gt_ori_convention(q, path, convention, expected, int(round(fps)), skeleton, gt_pos)
    return gt_ori_to_internal(q, conv, skeleton), conv


# ---------------------------------------------------------------------------
# IMU stream: *.sensors
# ---------------------------------------------------------------------------
@dataclass
class ImuData:
    """An IMU stream of one sequence.

    Attributes:
        names: sensor names, in :data:`totalcap.sim.core.topology.TC_SENSORS` order when the file has those.
        quat: ``(T, S, 4)`` w x y z, sensor -> Xsens global (Z up).
        acc: ``(T, S, 3)`` m/s², sensor frame, gravity included.
        gyro: ``(T, S, 3)`` rad/s sensor frame, or None (``*_Xsens.sensors``).
        mag: ``(T, S, 3)`` normalised magnetic field, sensor frame, or None.
        valid: ``(T, S)`` bool; False where a value is NaN or the manifest lists a lost sample.
    """

    names: tuple[str, ...]
    quat: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray | None
    mag: np.ndarray | None
    valid: np.ndarray

    @property
    def num_frames(self) -> int:
        return self.quat.shape[0]

    def slice(self, start: int, stop: int) -> "ImuData":
        s = slice(start, stop)
        return ImuData(self.names, self.quat[s], self.acc[s], None if self.gyro is None else self.gyro[s],
                       None if self.mag is None else self.mag[s], self.valid[s])


class SensorsWriter(_Stream):
    """Streaming writer of a ``.sensors`` file.

    Args:
        path: e.g. ``acting1_Xsens_AuxFields.sensors`` or ``s1_acting1_Xsens.sensors``.
        variant: ``'aux'`` (13 values: quat w x y z, acc, gyro, mag) or ``'xsens'`` (7: quat, acc).
        num_frames: frames to be written (the header's ``N``); :meth:`close` checks it.
            ``None`` writes a padded placeholder and fills it in on close.
        names: the sensor names, default :data:`totalcap.sim.core.topology.TC_SENSORS`.

    :meth:`write` takes ``quat (S, 4)`` w x y z, ``acc (S, 3)``, ``gyro (S, 3)``, ``mag (S, 3)``
    (gyro/mag only for ``'aux'``); NaN values are written as ``nan`` (a lost sample).
    """

    def __init__(self, path, variant: str = "aux", num_frames: int | None = None,
                 names: tuple[str, ...] = TC_SENSORS):
        if variant not in ("aux", "xsens"):
            raise ValueError(f"variant must be 'aux' or 'xsens', got {variant!r}")
        self.variant = variant
        self.names = tuple(names)
        self.num_frames = num_frames
        self._out = _AtomicText(path)
        n = len(self.values_fmt_names())
        self._fmt = "".join(f"{nm}\t" + "\t".join([f"%.{IMU_DECIMALS}f"] * n) + "\n" for nm in self.names)
        head = f"{len(self.names)}\t{num_frames if num_frames is not None else 0}"
        self._head_len = len(head) if num_frames is not None else 24
        self._out.write(head.ljust(self._head_len) + "\n")
        self.frames = 0

    def values_fmt_names(self):
        return ("qw", "qx", "qy", "qz", "ax", "ay", "az") + (("gx", "gy", "gz", "mx", "my", "mz")
                                                            if self.variant == "aux" else ())

    def write(self, quat, acc, gyro=None, mag=None) -> None:
        parts = [np.asarray(quat, float), np.asarray(acc, float)]
        if self.variant == "aux":
            if gyro is None or mag is None:
                raise ValueError("an AuxFields .sensors file needs gyro and mag")
            parts += [np.asarray(gyro, float), np.asarray(mag, float)]
        v = np.concatenate(parts, axis=1)
        if v.shape != (len(self.names), len(self.values_fmt_names())):
            raise ValueError(f"sensors frame: values {v.shape}, expected ({len(self.names)}, "
                             f"{len(self.values_fmt_names())})")
        self.frames += 1
        self._out.write(f"{self.frames}\n" + (self._fmt % tuple(v.ravel())).replace("-nan", "nan"))

    def close(self) -> None:
        if self._out._f is None:
            return
        if self.num_frames is None:
            self._out._f.seek(0)
            self._out._f.write(f"{len(self.names)}\t{self.frames}".ljust(self._head_len))
        elif self.frames != self.num_frames:
            self.abort()
            raise ValueError(f"{self._out.path.name}: header says {self.num_frames} frames, {self.frames} written")
        self._out.close()

    def abort(self) -> None:
        self._out.abort()


def write_sensors(path, imu: ImuData, variant: str = "aux") -> None:
    """Write a whole :class:`ImuData` as a ``.sensors`` file."""
    with SensorsWriter(path, variant, imu.num_frames, imu.names) as w:
        for t in range(imu.num_frames):
            w.write(imu.quat[t], imu.acc[t], None if imu.gyro is None else imu.gyro[t],
                    None if imu.mag is None else imu.mag[t])


def _sensors_header(path: Path, lines: list[tuple[int, str]]) -> tuple[int, int]:
    """``(S, N)`` from the header line ``S<TAB>N``, checking that the body holds ``N (S + 1)`` lines."""
    if not lines:
        raise FormatError(path, 1, "header: empty file, expected 'num_sensors<TAB>num_frames'")
    ln, head = lines[0][0], lines[0][1].split()
    if len(head) < 2:
        raise FormatError(path, ln, f"header: expected 'num_sensors<TAB>num_frames', got {lines[0][1]!r}")
    try:
        S, N = int(head[0]), int(head[1])
    except ValueError:
        raise FormatError(path, ln, f"header: expected 'num_sensors<TAB>num_frames', got {lines[0][1]!r}") from None
    if not (0 < S <= 10_000 and 0 <= N <= tx.MAX_COUNT):
        raise FormatError(path, ln, f"header: bad counts {S} sensors, {N} frames")
    body = lines[1:]
    if len(body) != N * (S + 1):
        frames_found = len(body) / (S + 1)
        raise FormatError(path, body[-1][0] if body else ln,
                          f"frames: header says {N} frames of {S} sensors, the file holds {frames_found:g}")
    return S, N


def _sensors_frame(path: Path, t: int, block: list[tuple[int, str]], out: np.ndarray, width: int | None):
    """Parse frame ``t``'s index line and sensor lines into ``out (S, 13)`` -> (names, width)."""
    ln, idx_line = block[0]
    try:
        idx = int(idx_line.split()[0])
    except ValueError:
        raise FormatError(path, ln, f"frame index: expected an integer, got {idx_line.strip()!r}") from None
    if idx != t + 1:
        raise FormatError(path, ln, f"frame index: expected {t + 1}, got {idx}")
    names = []
    for s, (ln, line) in enumerate(block[1:]):
        parts = line.split()
        nm = parts[0]
        names.append(nm)
        if width is None:
            width = len(parts) - 1
            if width not in (7, 13):
                raise FormatError(path, ln, f"values of {nm}: expected 7 (Xsens) or 13 (AuxFields) numbers, "
                                            f"found {width}")
        if len(parts) - 1 != width:
            raise FormatError(path, ln, f"values of {nm}: expected {width} numbers, found {len(parts) - 1}")
        try:
            out[s, :width] = [float(x) for x in parts[1:]]
        except ValueError:
            raise FormatError(path, ln, f"values of {nm}: not a number in {line.strip()!r}") from None
        if np.any(np.isinf(out[s, :width]) | (np.abs(out[s, :width]) > MAX_SENSOR_VALUE)):
            raise FormatError(path, ln, f"values of {nm}: a value is infinite or beyond ±{MAX_SENSOR_VALUE:g} "
                                        f"(a lost sample is written 'nan')")
    return names, width


def _imu_data(names: list[str], vals: np.ndarray, width: int) -> ImuData:
    """``vals (N, S, 13)`` as read -> :class:`ImuData` (TC_SENSORS order when those are the names)."""
    lower = [n.lower() for n in names]
    if sorted(lower) == sorted(s.lower() for s in TC_SENSORS):
        order = [lower.index(s.lower()) for s in TC_SENSORS]
        vals, names = vals[:, order], list(TC_SENSORS)
    vals = vals[..., :width]
    valid = np.all(np.isfinite(vals), axis=-1)
    quat = vals[..., :4]
    n = np.linalg.norm(quat, axis=-1, keepdims=True)
    quat = np.where(n > 0, quat / np.where(n > 0, n, 1.0), np.nan)
    valid &= n[..., 0] > 0
    return ImuData(tuple(names), quat, vals[..., 4:7], vals[..., 7:10] if width == 13 else None,
                   vals[..., 10:13] if width == 13 else None, valid)


def read_sensors(path: str | os.PathLike) -> ImuData:
    """Read a ``.sensors`` file (either variant, told apart by the number of values).

    Layout: ``S<TAB>N``; per frame a line with the 1-based frame index, then ``S`` lines
    ``Name<TAB>values`` (values separated by tabs or spaces; ``nan`` = a lost sample, other
    values finite within ``±MAX_SENSOR_VALUE``). Sensors are reordered to
    :data:`totalcap.sim.core.topology.TC_SENSORS` when the file has exactly those names (any case).
    """
    path = Path(path)
    lines = tx.numbered_lines(path)
    S, N = _sensors_header(path, lines)
    body = lines[1:]
    names: list[str] | None = None
    width = None
    vals = np.empty((N, S, 13))
    for t in range(N):
        block = body[t * (S + 1):(t + 1) * (S + 1)]
        frame_names, width = _sensors_frame(path, t, block, vals[t], width)
        if names is None:
            names = frame_names
        elif frame_names != names:
            raise FormatError(path, block[-1][0], f"sensor names: frame {t + 1} lists {frame_names}, "
                                                  f"frame 1 listed {names}")
    if names is None:
        names = list(TC_SENSORS[:S]) if S <= len(TC_SENSORS) else [f"sensor{i + 1}" for i in range(S)]
        width = 13
    return _imu_data(names, vals, width)


# ---------------------------------------------------------------------------
# IMU calibration: s{N}_{seq}_calib_imu_ref.txt / _bone.txt
# ---------------------------------------------------------------------------
def write_imu_calibration(path, quat: np.ndarray, names: tuple[str, ...] = TC_SENSORS) -> None:
    """Write ``quat (S, 4)`` w x y z as ``S`` then ``Name x y z w`` lines (atomic).

    The values are written as given (the file's meaning: Vicon frame, see module doc)."""
    q = np.asarray(quat, float)
    if q.shape != (len(names), 4):
        raise ValueError(f"calibration: quat {q.shape}, expected ({len(names)}, 4)")
    out = _AtomicText(path)
    try:
        out.write(f"{len(names)}\n")
        for nm, (w, x, y, z) in zip(names, q):
            out.write(f"{nm} {x:.{QUAT_DECIMALS + 2}f} {y:.{QUAT_DECIMALS + 2}f} {z:.{QUAT_DECIMALS + 2}f} "
                      f"{w:.{QUAT_DECIMALS + 2}f}\n")
    except BaseException:
        out.abort()
        raise
    out.close()


def read_imu_calibration(path: str | os.PathLike) -> tuple[tuple[str, ...], np.ndarray]:
    """Read an IMU calibration file -> ``(names, quat (S, 4) w x y z)`` as in the file (Vicon
    frame), reordered to :data:`totalcap.sim.core.topology.TC_SENSORS` when the file has those sensors."""
    path = Path(path)
    lines = tx.numbered_lines(path)
    if not lines:
        raise FormatError(path, 1, "header: empty file, expected the number of sensors")
    try:
        S = int(lines[0][1].split()[0])
    except ValueError:
        raise FormatError(path, lines[0][0], f"header: number of sensors is not an integer: {lines[0][1]!r}") from None
    if len(lines) - 1 != S:
        raise FormatError(path, lines[-1][0], f"sensors: header says {S}, the file lists {len(lines) - 1}")
    names, q = [], np.empty((S, 4))
    for i, (ln, line) in enumerate(lines[1:]):
        parts = line.split()
        if len(parts) != 5:
            raise FormatError(path, ln, f"calibration of {parts[0] if parts else '?'}: expected 'Name x y z w', "
                                        f"found {len(parts)} fields")
        try:
            x, y, z, w = (float(v) for v in parts[1:])
        except ValueError:
            raise FormatError(path, ln, f"calibration of {parts[0]}: not a number in {line.strip()!r}") from None
        with np.errstate(over="ignore", invalid="ignore"):
            n = np.sqrt(w * w + x * x + y * y + z * z)
        if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
            raise FormatError(path, ln, f"calibration of {parts[0]}: norm {n:.4f}, not a unit quaternion")
        names.append(parts[0])
        q[i] = np.array([w, x, y, z]) / n
    lower = [n.lower() for n in names]
    if sorted(lower) == sorted(s.lower() for s in TC_SENSORS):
        order = [lower.index(s.lower()) for s in TC_SENSORS]
        return tuple(TC_SENSORS), q[order]
    return tuple(names), q


# ---------------------------------------------------------------------------
# Discovery
# ---------------------------------------------------------------------------
@dataclass
class SequenceRef:
    """Where one subject × sequence's files are.

    Attributes:
        subject: ``'S1'``...; seq: lower case, e.g. ``'acting1'``.
        files: kind -> path, kinds ``gt_pos gt_ori sensors_aux sensors_xsens sensors_other
            calib_ref calib_bone bvh``.
        mattes, videos: camera name (``'cam1'``...) -> path.
        calibration: the sequence's own ``calibration.cal`` (in a folder naming its subject and
            sequence, e.g. ``S1/acting1/``: a studio per sequence) when it has one, else the
            dataset's (the shallowest under the root outside such folders), or None.
    """

    subject: str
    seq: str
    files: dict[str, Path] = field(default_factory=dict)
    mattes: dict[str, Path] = field(default_factory=dict)
    videos: dict[str, Path] = field(default_factory=dict)
    calibration: Path | None = None

    @property
    def paths(self) -> dict[str, Path]:
        """Every file of the sequence: ``files`` plus ``matte_cam1``.., ``video_cam1``.., ``calibration``."""
        out = dict(self.files)
        out.update({f"matte_{k}": v for k, v in self.mattes.items()})
        out.update({f"video_{k}": v for k, v in self.videos.items()})
        if self.calibration is not None:
            out["calibration"] = self.calibration
        return out


def _subject_and_seq(rel: tuple[str, ...], subj: str | None, seq: str | None):
    """Complete a file's subject number and sequence from its enclosing folders ``rel`` (nearest first)."""
    for part in reversed(rel):
        p = part.lower()
        m = layout.SUBJECT_DIR.match(p)
        if m:
            subj = subj or m["subj"]
            seq = seq or m["seq"]
        elif seq is None and layout.SEQ_DIR.match(p) and not p.startswith("cam"):
            seq = p
        if subj and seq:
            break
    return subj, seq


def _add_file(refs: dict, rel: tuple[str, ...], path: Path) -> None:
    """File ``path`` (in folders ``rel`` under the root) into its :class:`SequenceRef` of ``refs``."""
    c = layout.classify(path.name.lower())
    if c is None:
        return
    kind, subj, seq, cam = c
    subj, seq = _subject_and_seq(rel, subj, seq)
    if not (subj and seq):
        return
    ref = refs.setdefault((int(subj), seq), SequenceRef(f"S{int(subj)}", seq))
    if kind == "matte":
        ref.mattes.setdefault(f"cam{int(cam)}", path)
    elif kind == "video":
        ref.videos.setdefault(f"cam{int(cam)}", path)
    else:
        ref.files.setdefault(kind, path)


def _finish(ref: SequenceRef, calib: Path | None) -> SequenceRef:
    """One BVH kind, the sequence's calibration ``calib``, cameras in number order."""
    if "bvh" in ref.files:
        ref.files.pop("bvh_other", None)
    elif "bvh_other" in ref.files:
        ref.files["bvh"] = ref.files.pop("bvh_other")
    ref.calibration = calib
    ref.mattes = dict(sorted(ref.mattes.items(), key=lambda kv: int(kv[0][3:])))
    ref.videos = dict(sorted(ref.videos.items(), key=lambda kv: int(kv[0][3:])))
    return ref


def discover(root: str | os.PathLike) -> list[SequenceRef]:
    """Find every subject × sequence under ``root``, sorted by subject number then sequence.

    Names are matched case-insensitively (:func:`totalcap.sim.formats.layout.classify`). Handles
    the per-subject/sequence layout (``S1/acting1/gt_skel_gbl_pos.txt``, TotalCapture-Toolbox),
    flat per-subject folders (``S1/acting1_Xsens_AuxFields.sensors``,
    ``S1/s1_acting1_calib_imu_ref.txt``) and the archives' modality-split folders
    (``vicon/s1/acting1/...``, ``gyroMag/s1/Acting1_...``, ``imu/s1/s1_acting1_calib_...``,
    ``S1_vicon/``, ``s1_Gyro_Mag/``, ``s1_imu/``): a file's subject and sequence come from its
    name when it carries them, else from the nearest enclosing folder named like a subject
    (``s1``, ``S1_vicon``) or a sequence (``acting1``). Hidden files and folders (the
    generator's temporary ones) are skipped. A ``calibration.cal`` in a folder that names a
    subject and a sequence (``S1/acting1/calibration.cal``) is that sequence's own and is
    preferred over the dataset's one (see :attr:`SequenceRef.calibration`).
    """
    root = Path(root)
    if not root.is_dir():
        raise FormatError(root, None, "dataset root: not a folder")
    refs: dict[tuple[int, str], SequenceRef] = {}
    calibs = []
    own: dict[tuple[int, str], Path] = {}      # (subject, seq) -> the sequence's own calibration
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        rel = Path(dirpath).relative_to(root).parts
        for fn in sorted(f for f in filenames if not f.startswith(".")):
            path = Path(dirpath) / fn
            if fn.lower() == layout.CALIBRATION:
                subj, seq = _subject_and_seq(rel, None, None)
                if subj and seq:
                    own.setdefault((int(subj), seq), path)
                else:
                    calibs.append((len(rel), str(path), path))
            else:
                _add_file(refs, rel, path)
    calib = min(calibs)[2] if calibs else None
    out = [_finish(refs[key], own.get(key, calib)) for key in sorted(refs)]
    return [r for r in out if r.files or r.mattes or r.videos]


# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------
@dataclass
class Sequence:
    """One subject × sequence, streams aligned to a common frame index ``0..num_frames-1``.

    Every field of a modality whose files are absent is None (``matte_paths`` empty).

    Attributes:
        subject, seq: ``'S1'``, ``'acting1'``.
        fps: frames per second (60, or the manifest's).
        num_frames: ``T`` after alignment.
        gt_pos: ``(T, 21, 3)`` metres, internal Z-up world, joints in TC_JOINTS order.
        gt_ori: ``(T, 21, 4)`` w x y z global rotations, internal frame, rest = identity.
        imu: :class:`ImuData` ``(T, 13, ...)``.
        calib_ref, calib_bone: ``(13, 4)`` w x y z in the **internal** frame, so that
            ``R_bone = R_ref @ R_imu @ R_bone_calib.T`` gives ``gt_ori``'s rotations.
        cameras: the ``calibration.cal`` cameras (internal frame).
        matte_paths, video_paths: camera name -> file.
        bvh_path: the solved-skeleton BVH or None.
        manifest: the dataset's ``manifest.json`` (dict) or None.
        offsets: stream -> index in that stream's file of sequence frame 0
            (``'gt'``, ``'imu'``, ``'video'``).
        mattes: ``(T, C, H, W) uint8`` when loaded with ``load_mattes=True``.
        streams: what was found in and done to the streams (a ``StreamReport`` of
            :func:`totalcap.sim.preprocess.streams.load_clean_sequence`), else None.
        gt_ori_convention: the bone-frame convention ``gt_skel_gbl_ori.txt`` / ``calib_imu_bone`` were
            read in (:data:`GT_ORI_CONVENTIONS`), None without either file.
    """

    subject: str
    seq: str
    fps: float
    num_frames: int
    gt_pos: np.ndarray | None
    gt_ori: np.ndarray | None
    imu: ImuData | None
    calib_ref: np.ndarray | None
    calib_bone: np.ndarray | None
    cameras: list[Camera] | None
    matte_paths: dict[str, Path]
    video_paths: dict[str, Path]
    bvh_path: Path | None
    manifest: dict | None
    offsets: dict[str, int]
    mattes: np.ndarray | None = None
    streams: object | None = None
    gt_ori_convention: str | None = None


def read_manifest(root: str | os.PathLike) -> dict | None:
    """``root/manifest.json`` as a dict, or None when there is none.

    The fields the readers use are checked: ``fps`` a number within
    :data:`~totalcap.sim.formats.text.SAMPLE_RATE_HZ`, ``gt_ori_quat_order`` one of
    :data:`QUAT_ORDERS`, ``gt_ori_convention`` one of :data:`GT_ORI_CONVENTIONS`, ``shards`` an object (``imu_lost`` is checked by :func:`load_sequence`).
    """
    p = Path(root) / layout.MANIFEST
    if not p.is_file():
        return None
    man = tx.read_json(p, "manifest")
    if not isinstance(man, dict):
        raise FormatError(p, None, f"manifest: expected a JSON object, got {type(man).__name__}")
    tx.json_number(man, "fps", p, "manifest field 'fps'", *tx.SAMPLE_RATE_HZ)
    if MANIFEST_QUAT_KEY in man and str(man[MANIFEST_QUAT_KEY]).lower() not in QUAT_ORDERS:
        raise FormatError(p, None, f"manifest field {MANIFEST_QUAT_KEY!r}: expected one of {QUAT_ORDERS}, "
                                   f"got {man[MANIFEST_QUAT_KEY]!r}")
    if MANIFEST_CONVENTION_KEY in man and str(man[MANIFEST_CONVENTION_KEY]).lower() not in GT_ORI_CONVENTIONS:
        raise FormatError(p, None, f"manifest field {MANIFEST_CONVENTION_KEY!r}: expected one of "
                                   f"{GT_ORI_CONVENTIONS}, got {man[MANIFEST_CONVENTION_KEY]!r}")
    if not isinstance(man.get("shards", {}), dict):
        raise FormatError(p, None, "manifest field 'shards': expected a JSON object")
    return man


def manifest_gt_ori_convention(manifest: dict | None) -> str | None:
    """The bone-frame convention ``manifest`` declares for ``gt_skel_gbl_ori.txt``: its
    ``gt_ori_convention``, ``'rest-identity'`` for a manifest without the key (an older
    generator), None without a manifest (a real download: detected, else ``'tc-solved'``)."""
    if manifest is None:
        return None
    return str(manifest.get(MANIFEST_CONVENTION_KEY, "rest-identity")).lower()


def read_shard_record(path: str | os.PathLike) -> dict:
    """A generator's ``shard.json`` as a dict (FormatError when it is not a JSON object)."""
    rec = tx.read_json(path, "shard record")
    if not isinstance(rec, dict):
        raise FormatError(path, None, f"shard record: expected a JSON object, got {type(rec).__name__}")
    return rec


def _mark_lost(imu: ImuData, manifest: dict, key: str, root: Path) -> None:
    """Flag the manifest's ``shards[key].imu_lost`` samples ``[frame, sensor name or index]`` invalid."""
    shard = (manifest.get("shards") or {}).get(key, {})
    lost = shard.get("imu_lost", []) if isinstance(shard, dict) else None
    where, field_ = root / layout.MANIFEST, f"manifest field 'shards.{key}.imu_lost'"
    if not isinstance(lost, list):
        raise FormatError(where, None, f"{field_}: expected a list of [frame, sensor]")
    for e in lost:
        if not (isinstance(e, list) and len(e) == 2 and isinstance(e[0], int) and not isinstance(e[0], bool)):
            raise FormatError(where, None, f"{field_}: expected [frame, sensor] with an integer frame, got {e!r}")
        t, s = e
        if isinstance(s, str) and s in imu.names:
            s = imu.names.index(s)
        elif isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < len(imu.names):
            raise FormatError(where, None, f"{field_}: unknown sensor {s!r} (expected one of {list(imu.names)} "
                                           f"or an index 0..{len(imu.names) - 1})")
        if 0 <= t < imu.num_frames:
            imu.valid[t, s] = False


@dataclass
class SequenceFiles:
    """One subject × sequence as its files hold it, every stream whole (before alignment).

    Attributes: as :class:`Sequence` (``gt_pos (Tg, 21, 3)``, ``gt_ori (Tg, 21, 4)``, ``imu``
    whole), plus ``ref`` (where the files are) and ``lengths`` (stream -> frames in its file:
    ``'gt'``, ``'gt_ori'``, ``'imu'``, ``'video'``) and ``gt_ori_convention`` (the bone-frame convention
    ``gt_skel_gbl_ori.txt`` and ``calib_imu_bone`` were read in; None without either file).
    """

    ref: SequenceRef
    fps: float
    gt_pos: np.ndarray | None
    gt_ori: np.ndarray | None
    imu: ImuData | None
    calib_ref: np.ndarray | None
    calib_bone: np.ndarray | None
    cameras: list[Camera] | None
    manifest: dict | None
    lengths: dict[str, int]
    gt_ori_convention: str | None = None


def _read_imu_calibrations(ref: SequenceRef, imu: ImuData | None, convention: str = DEFAULT_GT_ORI_CONVENTION):
    """``(calib_ref, calib_bone)`` in the internal frame, each None when its file is absent
    (``calib_imu_bone`` relates the sensors to bone frames of ``convention``)."""
    def calib(kind):
        if kind not in ref.files:
            return None
        names, q = read_imu_calibration(ref.files[kind])
        if imu is not None and tuple(names) != imu.names:
            raise FormatError(ref.files[kind], None, f"sensors: calibration lists {names}, the IMU stream {imu.names}")
        if kind == "calib_bone":
            return bone_calibration_to_internal(q, tuple(names), convention)
        return imu_calibration_to_internal(q)

    return calib("calib_ref"), calib("calib_bone")


def _stream_lengths(gt_pos, gt_ori, imu, ref: SequenceRef) -> dict[str, int]:
    lengths: dict[str, int] = {}
    if gt_pos is not None:
        lengths["gt"] = len(gt_pos)
    if gt_ori is not None:
        lengths["gt_ori"] = len(gt_ori)
    if imu is not None:
        lengths["imu"] = imu.num_frames
    if ref.mattes:
        n = []
        for p in ref.mattes.values():
            with MatteReader(p) as r:
                n.append(r.num_frames)
        lengths["video"] = min(n)
    return lengths


def _find_ref(root: Path, subject: str, seq: str) -> SequenceRef:
    subj = str(subject).upper()
    if not subj.startswith("S"):
        subj = f"S{subj}"
    refs = [r for r in discover(root) if r.subject == subj and r.seq == str(seq).lower()]
    if not refs:
        raise FormatError(root, None, f"no sequence {subject}/{seq} under this root")
    return refs[0]


def read_sequence_files(root: str | os.PathLike, subject: str, seq: str, *, quat_order: str | None = None,
                        gt_ori_convention: str = "auto") -> SequenceFiles:
    """Read every file of one subject × sequence (streams whole; see :func:`load_sequence`)."""
    root = Path(root)
    ref = _find_ref(root, subject, seq)
    manifest = read_manifest(root)
    if quat_order is None:
        quat_order = (manifest or {}).get(MANIFEST_QUAT_KEY, DEFAULT_QUAT_ORDER)
    fps = float((manifest or {}).get("fps", 60.0))
    f = ref.files
    gt_pos = read_gt_pos(f["gt_pos"]) if "gt_pos" in f else None
    convention = _check_convention(gt_ori_convention, allow_auto=True)
    expected = manifest_gt_ori_convention(manifest)
    gt_ori = None
    if "gt_ori" in f:
        gt_ori, convention = _read_gt_ori(f["gt_ori"], quat_order, convention, expected, None, fps, gt_pos)
    elif convention == "auto":
        convention = expected or DEFAULT_GT_ORI_CONVENTION
    sensors = f.get("sensors_aux") or f.get("sensors_xsens") or f.get("sensors_other")
    imu = read_sensors(sensors) if sensors else None
    if imu is not None and manifest:
        _mark_lost(imu, manifest, f"{ref.subject}/{ref.seq}", root)
    calib_ref, calib_bone = _read_imu_calibrations(ref, imu, convention)
    cams = read_calibration(ref.calibration) if ref.calibration else None
    used = convention if ("gt_ori" in f or "calib_bone" in f) else None
    return SequenceFiles(ref, fps, gt_pos, gt_ori, imu, calib_ref, calib_bone, cams, manifest,
                         _stream_lengths(gt_pos, gt_ori, imu, ref), used)


def aligned_sequence(files: SequenceFiles, alignment: Alignment | None, *, imu: ImuData | None = None,
                     streams=None, load_mattes: bool = False) -> Sequence:
    """``files`` cut to ``alignment``'s common frames (None: no stream, 0 frames) -> :class:`Sequence`.

    ``imu`` replaces ``files.imu`` (a cleaned stream, still whole); ``streams`` goes to
    :attr:`Sequence.streams` (a report of what was done to the streams).
    """
    ref = files.ref
    imu = files.imu if imu is None else imu
    T, offsets = (alignment.num_frames, dict(alignment.offsets)) if alignment is not None else (0, {})
    gt_pos, gt_ori = files.gt_pos, files.gt_ori
    if gt_pos is not None:
        gt_pos = gt_pos[offsets["gt"]:offsets["gt"] + T]
    if gt_ori is not None:
        o = offsets.pop("gt_ori")
        gt_ori = gt_ori[o:o + T]
        offsets.setdefault("gt", o)
    if imu is not None:
        imu = imu.slice(offsets["imu"], offsets["imu"] + T)
    s = Sequence(ref.subject, ref.seq, files.fps, T, gt_pos, gt_ori, imu, files.calib_ref, files.calib_bone,
                 files.cameras, dict(ref.mattes), dict(ref.videos), ref.files.get("bvh"), files.manifest, offsets,
                 streams=streams, gt_ori_convention=files.gt_ori_convention)
    if load_mattes and ref.mattes:
        s.mattes = np.stack(list(iter_mattes(s))) if T else None
    return s


def load_sequence(root: str | os.PathLike, subject: str, seq: str, *, quat_order: str | None = None,
                  align: str = "start", lag_frames: int = 0, load_mattes: bool = False,
                  gt_ori_convention: str = "auto") -> Sequence:
    """Load one subject × sequence of a TotalCapture-layout dataset (real or simulated).

    Args:
        root: dataset root (any layout :func:`discover` knows).
        subject, seq: e.g. ``'S1'`` / ``'s1'`` and ``'acting1'`` / ``'Acting1'``.
        quat_order: order of ``gt_skel_gbl_ori.txt``; None = the manifest's, else ``'xyzw'``.
        align: ``'start'`` (frame 0 of every stream is the same instant) or ``'end'`` (the
            last frames are): the streams (ground truth, IMU, matte videos) differ slightly
            in length in the real data and loaders disagree; the result is cut to the
            frames all present streams share (:func:`~totalcap.sim.formats.alignment.align_streams`).
        lag_frames: the IMU stream lags the ground truth by this many frames (IMU frame
            ``j + lag`` is ground-truth frame ``j`` under ``'start'``); negative = leads.
        load_mattes: also decode all matte videos into :attr:`Sequence.mattes`.
        gt_ori_convention: the bone frames of ``gt_skel_gbl_ori.txt`` and ``calib_imu_bone``:
            ``'auto'`` (detected from the orientation file's first second, else the manifest's
            ``gt_ori_convention``, else ``'tc-solved'``; a warning names a file whose first second
            does not match the manifest), ``'tc-solved'`` or ``'rest-identity'``.

    The streams come as the files hold them: cleaning the IMU stream and measuring its lag
    (``align='auto'``) is :func:`totalcap.sim.preprocess.streams.load_clean_sequence`.
    Missing files leave their fields None; a malformed file raises :class:`FormatError`.
    """
    if align not in ("start", "end"):
        raise ValueError(f"align must be 'start' or 'end', got {align!r} (for 'auto', "
                         "totalcap.sim.preprocess.streams.load_clean_sequence measures the lag)")
    files = read_sequence_files(root, subject, seq, quat_order=quat_order, gt_ori_convention=gt_ori_convention)
    al = align_streams(files.lengths, align, {"imu": int(lag_frames)} if "imu" in files.lengths else {}) \
        if files.lengths else None
    return aligned_sequence(files, al, load_mattes=load_mattes)


def iter_mattes(seq: Sequence, cams: list[str] | None = None, start: int = 0, stop: int | None = None):
    """Yield the mattes of sequence frames ``start..stop-1`` as ``(C, H, W) uint8`` (value =
    foreground probability × 255), cameras in ``cams`` order (default: all, cam1 first).
    Streams from the videos (memory flat). All cameras must share one image size."""
    cams = list(seq.matte_paths) if cams is None else list(cams)
    stop = seq.num_frames if stop is None else min(stop, seq.num_frames)
    if not cams or start >= stop:
        return
    size = {c.name: (c.width, c.height) for c in seq.cameras or []}
    readers = [MatteReader(seq.matte_paths[c], size.get(c)) for c in cams]
    try:
        for r in readers:
            r.seek(seq.offsets.get("video", 0) + start)
        for t in range(start, stop):
            frames = [r.read() for r in readers]
            for r, fr in zip(readers, frames):
                if fr is None:
                    raise FormatError(r.path, None, f"matte video ends before sequence frame {t}")
            yield np.stack(frames)
    finally:
        for r in readers:
            r.close()
