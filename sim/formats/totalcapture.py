"""TotalCapture files: readers, streaming writers, discovery and one-call loading.

The file conventions (FORMATS.md) are converted **here and nowhere else**:

* ``gt_skel_gbl_pos.txt``: inches, Vicon **Y up**  <->  metres, Z up (``YUP_TO_ZUP``).
* ``gt_skel_gbl_ori.txt``: each joint's global rotation in the Vicon Y-up frame with the
  rest pose the identity, quaternion order ``'xyzw'`` (default) or ``'wxyz'`` (a reader
  option; FORMATS.md marks it unconfirmed)  <->  w x y z in the internal Z-up frame,
  ``R_int = YUP_TO_ZUP @ R_vicon @ ZUP_TO_YUP`` (rest = identity in both frames).
  The default order comes from ``manifest.json`` (``gt_ori_quat_order``) when present,
  else ``'xyzw'`` (what the simulator writes, and what one check of S1 walking1 against
  the IMUs found right for the real files).
* ``*.sensors``: quaternion w x y z (sensor -> Xsens global, Z up), acceleration m/s²
  in the sensor frame with gravity, gyro rad/s, magnetometer normalised; no conversion.
* ``*_calib_imu_ref.txt`` / ``*_calib_imu_bone.txt``: ``Name x y z w`` (scalar last) in
  the Vicon frame: ``R_bone_vicon = R_ref @ R_imu @ R_ib.T``. :func:`read_imu_calibration`
  returns the file's rotations (w x y z, Vicon frame); :func:`load_sequence` converts them to
  the internal frame (``R_ref_int = YUP_TO_ZUP @ R_ref``, ``R_ib_int = YUP_TO_ZUP @ R_ib``) so
  that ``R_bone_int = R_ref_int @ R_imu @ R_ib_int.T`` gives :attr:`Sequence.gt_ori`.
* ``calibration.cal``: :func:`totalcap.sim.core.camera.read_calibration` (cameras in the internal frame).
* Matte videos: :mod:`totalcap.sim.formats.mattes`.

Writers stream (one frame at a time, memory flat), write under a temporary name and rename
onto the final name when closed; leaving a ``with`` block by an exception removes the
temporary file.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import Camera, read_calibration
from totalcap.sim.core.errors import FormatError, atomic_path
from totalcap.sim.core.topology import TC_JOINTS, TC_SENSORS
from totalcap.sim.formats.mattes import MatteReader, StreamWriter

QUAT_ORDERS = ("xyzw", "wxyz")
DEFAULT_QUAT_ORDER = "xyzw"
MANIFEST_QUAT_KEY = "gt_ori_quat_order"
"""Key of ``manifest.json`` naming the quaternion order of ``gt_skel_gbl_ori.txt``."""

POS_DECIMALS = 8
"""Decimals of inches written in ``gt_skel_gbl_pos.txt`` (5e-9 in = 1.3e-10 m)."""
QUAT_DECIMALS = 10
IMU_DECIMALS = 8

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
    the quaternion order ``quat_order``.
    """

    def __init__(self, folder: str | os.PathLike, quat_order: str = DEFAULT_QUAT_ORDER):
        folder = Path(folder)
        self.quat_order = _check_order(quat_order)
        self._pos = _AtomicText(folder / "gt_skel_gbl_pos.txt")
        self._ori = _AtomicText(folder / "gt_skel_gbl_ori.txt")
        self._pos.write(_HEADER)
        self._ori.write(_HEADER)
        self.frames = 0

    def write(self, pos: np.ndarray | None = None, quat: np.ndarray | None = None) -> None:
        pos = np.asarray(pos, float)
        quat = np.asarray(quat, float)
        if pos.shape != (len(TC_JOINTS), 3) or quat.shape != (len(TC_JOINTS), 4):
            raise ValueError(f"ground truth frame: pos {pos.shape} / quat {quat.shape}, expected (21, 3) / (21, 4)")
        self._pos.write(format_gt_pos_line(pos))
        self._ori.write(format_gt_ori_line(quat, self.quat_order))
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


def format_gt_ori_line(quat: np.ndarray, quat_order: str = DEFAULT_QUAT_ORDER) -> str:
    """One line of ``gt_skel_gbl_ori.txt`` from ``quat (21, 4)`` w x y z, internal frame."""
    q = cv.quat_canonical(internal_to_vicon_quat(np.asarray(quat, float)))
    if _check_order(quat_order) == "xyzw":
        q = q[:, [1, 2, 3, 0]]
    return _ORI_FMT % tuple(q.ravel())


def write_ground_truth(folder, pos: np.ndarray, quat: np.ndarray, quat_order: str = DEFAULT_QUAT_ORDER) -> None:
    """Write both ground-truth files from ``pos (T, 21, 3)`` m and ``quat (T, 21, 4)`` wxyz (internal)."""
    with GroundTruthWriter(folder, quat_order) as w:
        for p, q in zip(pos, quat):
            w.write(p, q)


def _read_gt(path: Path, width: int, what: str) -> np.ndarray:
    """Parse a ground-truth file -> ``(T, 21, width)`` in file units, columns in TC_JOINTS order."""
    try:
        text = path.read_text()
    except OSError as e:
        raise FormatError(path, None, f"cannot read: {e.strerror}") from None
    lines = text.splitlines()
    if not lines:
        raise FormatError(path, 1, "header: empty file, expected the 21 joint names")
    names = [n.strip() for n in lines[0].split("\t") if n.strip()]
    lower = [n.lower() for n in names]
    missing = [j for j in TC_JOINTS if j.lower() not in lower]
    if missing:
        raise FormatError(path, 1, f"header: joints missing: {missing}")
    order = [lower.index(j.lower()) for j in TC_JOINTS]
    nj = len(names)
    rows = []
    for ln, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = [f for f in line.split("\t") if f.strip()]
        if len(fields) != nj:
            raise FormatError(path, ln, f"{what}: expected {nj} tab-separated joint fields, found {len(fields)}")
        row = np.empty((nj, width))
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
        rows.append(row[order])
    return np.array(rows).reshape(len(rows), len(TC_JOINTS), width)


def read_gt_pos(path: str | os.PathLike) -> np.ndarray:
    """``gt_skel_gbl_pos.txt`` -> joint positions ``(T, 21, 3)``, **metres, internal Z-up**,
    joints in :data:`totalcap.sim.core.topology.TC_JOINTS` order (the header's names decide the columns)."""
    p = _read_gt(Path(path), 3, "position")
    return cv.yup_to_zup_points(p * cv.INCH)


def read_gt_ori(path: str | os.PathLike, quat_order: str = DEFAULT_QUAT_ORDER) -> np.ndarray:
    """``gt_skel_gbl_ori.txt`` -> global joint rotations ``(T, 21, 4)`` **w x y z, internal
    Z-up frame**, rest = identity. ``quat_order``: how the file lists each quaternion,
    ``'xyzw'`` (default) or ``'wxyz'``."""
    path = Path(path)
    q = _read_gt(path, 4, "quaternion")
    if _check_order(quat_order) == "xyzw":
        q = q[..., [3, 0, 1, 2]]
    n = np.linalg.norm(q, axis=-1)
    if q.size and np.any(np.abs(n - 1.0) > 1e-3):
        t, j = (int(a[0]) for a in np.nonzero(np.abs(n - 1.0) > 1e-3))
        raise FormatError(path, t + 2, f"quaternion of {TC_JOINTS[j]}: norm {n[t, j]:.4f}, not a unit quaternion")
    return vicon_to_internal_quat(q / n[..., None])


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


def read_sensors(path: str | os.PathLike) -> ImuData:
    """Read a ``.sensors`` file (either variant, told apart by the number of values).

    Layout: ``S<TAB>N``; per frame a line with the 1-based frame index, then ``S`` lines
    ``Name<TAB>values`` (values separated by tabs or spaces). Sensors are reordered to
    :data:`totalcap.sim.core.topology.TC_SENSORS` when the file has exactly those names (any case).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise FormatError(path, None, f"cannot read: {e.strerror}") from None
    lines = [(i + 1, l) for i, l in enumerate(lines) if l.strip()]
    if not lines:
        raise FormatError(path, 1, "header: empty file, expected 'num_sensors<TAB>num_frames'")
    head = lines[0][1].split()
    try:
        S, N = int(head[0]), int(head[1])
    except (ValueError, IndexError):
        raise FormatError(path, lines[0][0], f"header: expected 'num_sensors<TAB>num_frames', got {lines[0][1]!r}") from None
    if S <= 0 or N < 0:
        raise FormatError(path, lines[0][0], f"header: bad counts {S} sensors, {N} frames")
    body = lines[1:]
    if len(body) != N * (S + 1):
        frames_found = len(body) / (S + 1)
        raise FormatError(path, body[-1][0] if body else lines[0][0],
                          f"frames: header says {N} frames of {S} sensors, the file holds {frames_found:g}")
    names: list[str] | None = None
    width = None
    vals = np.empty((N, S, 13))
    for t in range(N):
        ln, idx_line = body[t * (S + 1)]
        try:
            idx = int(idx_line.split()[0])
        except ValueError:
            raise FormatError(path, ln, f"frame index: expected an integer, got {idx_line.strip()!r}") from None
        if idx != t + 1:
            raise FormatError(path, ln, f"frame index: expected {t + 1}, got {idx}")
        frame_names = []
        for s in range(S):
            ln, line = body[t * (S + 1) + 1 + s]
            parts = line.split()
            nm = parts[0]
            frame_names.append(nm)
            if width is None:
                width = len(parts) - 1
                if width not in (7, 13):
                    raise FormatError(path, ln, f"values of {nm}: expected 7 (Xsens) or 13 (AuxFields) numbers, "
                                                f"found {width}")
            if len(parts) - 1 != width:
                raise FormatError(path, ln, f"values of {nm}: expected {width} numbers, found {len(parts) - 1}")
            try:
                vals[t, s, :width] = [float(x) for x in parts[1:]]
            except ValueError:
                raise FormatError(path, ln, f"values of {nm}: not a number in {line.strip()!r}") from None
        if names is None:
            names = frame_names
        elif frame_names != names:
            raise FormatError(path, ln, f"sensor names: frame {t + 1} lists {frame_names}, frame 1 listed {names}")
    if names is None:
        names = list(TC_SENSORS[:S]) if S <= len(TC_SENSORS) else [f"sensor{i + 1}" for i in range(S)]
        width = 13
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
    try:
        lines = [(i + 1, l) for i, l in enumerate(path.read_text().splitlines()) if l.strip()]
    except OSError as e:
        raise FormatError(path, None, f"cannot read: {e.strerror}") from None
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
_SEQ = r"[a-z]+\d+"
_FILE_PATTERNS: list[tuple[str, re.Pattern]] = [
    ("gt_pos", re.compile(r"^gt_skel_gbl_pos\.txt$")),
    ("gt_ori", re.compile(r"^gt_skel_gbl_ori\.txt$")),
    ("calib", re.compile(rf"^(?:s(?P<subj>\d+)_)?(?:(?P<seq>{_SEQ})_)?calib_imu_(?P<which>ref|bone)\.txt$")),
    ("sensors", re.compile(rf"^(?:s(?P<subj>\d+)_)?(?P<seq>{_SEQ})_xsens(?P<rest>.*)\.sensors$")),
    ("sensors_other", re.compile(r"^.*\.sensors$")),
    ("matte", re.compile(rf"^tc_s(?P<subj>\d+)_(?P<seq>{_SEQ})_cam(?P<cam>\d+)_matte\.(?:mkv|avi|mp4)$")),
    ("video", re.compile(rf"^tc_s(?P<subj>\d+)_(?P<seq>{_SEQ})_cam(?P<cam>\d+)\.(?:mp4|mkv|avi)$")),
    ("bvh", re.compile(rf"^(?P<seq>{_SEQ})_.*\.bvh$")),
    ("bvh_other", re.compile(r"^.*\.bvh$")),
]
_SUBJECT_DIR = re.compile(rf"^s(?:ubject)?_?(?P<subj>\d+)(?:_(?P<seq>{_SEQ}))?(?:[_\-].*)?$")
_SEQ_DIR = re.compile(rf"^{_SEQ}$")


@dataclass
class SequenceRef:
    """Where one subject × sequence's files are.

    Attributes:
        subject: ``'S1'``...; seq: lower case, e.g. ``'acting1'``.
        files: kind -> path, kinds ``gt_pos gt_ori sensors_aux sensors_xsens sensors_other
            calib_ref calib_bone bvh``.
        mattes, videos: camera name (``'cam1'``...) -> path.
        calibration: the dataset's ``calibration.cal`` (the shallowest under the root) or None.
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


def _classify(name: str):
    for kind, pat in _FILE_PATTERNS:
        m = pat.match(name)
        if m:
            g = m.groupdict()
            if kind == "calib":
                kind = "calib_" + g["which"]
            elif kind == "sensors":
                kind = "sensors_aux" if "aux" in (g.get("rest") or "") else "sensors_xsens"
            return kind, g.get("subj"), g.get("seq"), g.get("cam")
    return None


def discover(root: str | os.PathLike) -> list[SequenceRef]:
    """Find every subject × sequence under ``root``, sorted by subject number then sequence.

    Names are matched case-insensitively. Handles the per-subject/sequence layout
    (``S1/acting1/gt_skel_gbl_pos.txt``, TotalCapture-Toolbox), flat per-subject folders
    (``S1/acting1_Xsens_AuxFields.sensors``, ``S1/s1_acting1_calib_imu_ref.txt``) and the
    archives' modality-split folders (``vicon/s1/acting1/...``, ``gyroMag/s1/Acting1_...``,
    ``imu/s1/s1_acting1_calib_...``, ``S1_vicon/``, ``s1_Gyro_Mag/``, ``s1_imu/``): a file's
    subject and sequence come from its name when it carries them, else from the nearest
    enclosing folder named like a subject (``s1``, ``S1_vicon``) or a sequence (``acting1``).
    Hidden files and folders (the generator's temporary ones) are skipped.
    """
    root = Path(root)
    if not root.is_dir():
        raise FormatError(root, None, "dataset root: not a folder")
    refs: dict[tuple[int, str], SequenceRef] = {}
    calibs = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        rel = Path(dirpath).relative_to(root).parts
        for fn in sorted(filenames):
            if fn.startswith("."):
                continue
            low = fn.lower()
            path = Path(dirpath) / fn
            if low == "calibration.cal":
                calibs.append((len(rel), str(path), path))
                continue
            c = _classify(low)
            if c is None:
                continue
            kind, subj, seq, cam = c
            for part in reversed(rel):
                p = part.lower()
                m = _SUBJECT_DIR.match(p)
                if m:
                    subj = subj or m["subj"]
                    seq = seq or m["seq"]
                elif seq is None and _SEQ_DIR.match(p) and not p.startswith("cam"):
                    seq = p
                if subj and seq:
                    break
            if not (subj and seq):
                continue
            key = (int(subj), seq)
            ref = refs.setdefault(key, SequenceRef(f"S{int(subj)}", seq))
            if kind == "matte":
                ref.mattes.setdefault(f"cam{int(cam)}", path)
            elif kind == "video":
                ref.videos.setdefault(f"cam{int(cam)}", path)
            else:
                ref.files.setdefault(kind, path)
    calib = min(calibs)[2] if calibs else None
    out = []
    for key in sorted(refs):
        ref = refs[key]
        if "bvh" in ref.files:
            ref.files.pop("bvh_other", None)
        elif "bvh_other" in ref.files:
            ref.files["bvh"] = ref.files.pop("bvh_other")
        ref.calibration = calib
        ref.mattes = dict(sorted(ref.mattes.items(), key=lambda kv: int(kv[0][3:])))
        ref.videos = dict(sorted(ref.videos.items(), key=lambda kv: int(kv[0][3:])))
        if ref.files or ref.mattes or ref.videos:
            out.append(ref)
    return out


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


def read_manifest(root: str | os.PathLike) -> dict | None:
    """``root/manifest.json`` as a dict, or None when there is none."""
    p = Path(root) / "manifest.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise FormatError(p, e.lineno, f"manifest: invalid JSON: {e.msg}") from None


def load_sequence(root: str | os.PathLike, subject: str, seq: str, *, quat_order: str | None = None,
                  align: str = "start", lag_frames: int = 0, load_mattes: bool = False, clean: bool = False,
                  max_lag: int = 10) -> Sequence:
    """Load one subject × sequence of a TotalCapture-layout dataset (real or simulated).

    Args:
        root: dataset root (any layout :func:`discover` knows).
        subject, seq: e.g. ``'S1'`` / ``'s1'`` and ``'acting1'`` / ``'Acting1'``.
        quat_order: order of ``gt_skel_gbl_ori.txt``; None = the manifest's, else ``'xyzw'``.
        align: ``'start'`` (frame 0 of every stream is the same instant) or ``'end'`` (the
            last frames are): the streams (ground truth, IMU, matte videos) differ slightly
            in length in the real data and loaders disagree; the result is cut to the
            frames all present streams share.
        lag_frames: the IMU stream lags the ground truth by this many frames (IMU frame
            ``j + lag`` is ground-truth frame ``j`` under ``'start'``); negative = leads.
        load_mattes: also decode all matte videos into :attr:`Sequence.mattes`.
        clean: repair and flag the IMU stream's start-up glitches and outliers
            (:func:`totalcap.sim.preprocess.streams.clean_imu`); ``align='auto'`` measures the IMU lag
            against the ground truth (± ``max_lag`` frames). What was found is in
            :attr:`Sequence.streams` (a :class:`totalcap.sim.preprocess.streams.StreamReport`).

    Missing files leave their fields None; a malformed file raises :class:`FormatError`.
    """
    root = Path(root)
    subj = str(subject).upper()
    if not subj.startswith("S"):
        subj = f"S{subj}"
    refs = [r for r in discover(root) if r.subject == subj and r.seq == str(seq).lower()]
    if not refs:
        raise FormatError(root, None, f"no sequence {subject}/{seq} under this root")
    ref = refs[0]
    manifest = read_manifest(root)
    if quat_order is None:
        quat_order = (manifest or {}).get(MANIFEST_QUAT_KEY, DEFAULT_QUAT_ORDER)
    fps = float((manifest or {}).get("fps", 60.0))
    f = ref.files
    gt_pos = read_gt_pos(f["gt_pos"]) if "gt_pos" in f else None
    gt_ori = read_gt_ori(f["gt_ori"], quat_order) if "gt_ori" in f else None
    sensors = f.get("sensors_aux") or f.get("sensors_xsens") or f.get("sensors_other")
    imu = read_sensors(sensors) if sensors else None
    if imu is not None and manifest:
        lost = (manifest.get("shards") or {}).get(f"{ref.subject}/{ref.seq}", {}).get("imu_lost", [])
        for t, s in lost:  # [frame, sensor name or index]
            s = imu.names.index(s) if isinstance(s, str) else int(s)
            if 0 <= t < imu.num_frames:
                imu.valid[t, s] = False

    def calib(kind):
        if kind not in f:
            return None
        names, q = read_imu_calibration(f[kind])
        if imu is not None and tuple(names) != imu.names:
            raise FormatError(f[kind], None, f"sensors: calibration lists {names}, the IMU stream {imu.names}")
        return cv.quat_mul(_Q_Y2Z, q)

    calib_ref, calib_bone = calib("calib_ref"), calib("calib_bone")
    cams = read_calibration(ref.calibration) if ref.calibration else None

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
    offsets: dict[str, int] = {}
    T = 0
    streams = None
    if lengths:
        from totalcap.sim.preprocess.streams import CleanParams, prepare_streams

        al, imu_clean, streams = prepare_streams(lengths, imu=imu, gt_ori=gt_ori, gt_pos=gt_pos, rule=align,
                                                 lag=int(lag_frames), clean=clean, max_lag=max_lag, fps=fps,
                                                 params=CleanParams(identity_invalid=manifest is None))
        if imu is not None:
            imu = imu_clean
        T, offsets = al.num_frames, dict(al.offsets)
    if gt_pos is not None:
        gt_pos = gt_pos[offsets["gt"]:offsets["gt"] + T]
    if gt_ori is not None:
        o = offsets.pop("gt_ori")
        gt_ori = gt_ori[o:o + T]
        offsets.setdefault("gt", o)
    if imu is not None:
        imu = imu.slice(offsets["imu"], offsets["imu"] + T)
    s = Sequence(ref.subject, ref.seq, fps, T, gt_pos, gt_ori, imu, calib_ref, calib_bone, cams,
                 dict(ref.mattes), dict(ref.videos), f.get("bvh"), manifest, offsets, streams=streams)
    if load_mattes and ref.mattes:
        s.mattes = np.stack(list(iter_mattes(s))) if T else None
    return s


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
