"""The files of a capture (``totalcap capture``): joints as npz and CSV, in and out.

Units and frames: metres, the internal Z-up world, quaternions w x y z, joints in
:data:`totalcap.sim.core.topology.TC_JOINTS` order. The TotalCapture text files and the BVH of
a capture are written by :mod:`totalcap.sim.formats.totalcapture` and
:mod:`totalcap.sim.formats.bvh`; file names come from :mod:`totalcap.sim.formats.layout`.

``joints.npz`` (plain arrays, no pickles: ``np.load(path)`` without ``allow_pickle``):

* ``joints (T, 21, 3)`` float64 metres, the row's estimate, NaN on frames it has none;
* ``bone_quat (T, 21, 4)`` float64 w x y z global bone rotations (rest = identity) of the solved
  skeleton, ``joints_skeleton (T, 21, 3)`` its joints (the BVH's forward kinematics);
* ``valid (T,)`` bool, the row has an estimate this frame; ``modality (T,)`` uint8, bit 1 the
  visual branch was usable this frame, bit 2 the inertial branch (:data:`MODALITY_BITS`);
* ``fps`` float, ``joint_names (21,)`` str, ``row`` str, ``meta_json`` str (the model, its
  configuration, the calibration method and the capture's options, as JSON);
* ``imu_q_ref``, ``imu_q_ib`` ``(13, 4)`` w x y z internal frame (the IMU calibration used)
  and ``imu_sensors (13,)``, when the sequence had IMUs.

``joints.csv``: a header ``frame,time_s,valid,modality,Hips_x,Hips_y,Hips_z,...`` then one line
per frame, metres, ``nan`` where the row has no estimate.
"""
from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from totalcap.sim.core.errors import FormatError, atomic_path, atomic_write_text
from totalcap.sim.core.topology import TC_JOINTS
from totalcap.sim.formats import text as tx

MODALITY_BITS = {"video": 1, "imu": 2}
"""Bits of the per-frame ``modality`` flag: which branch was usable on that frame."""
CSV_DECIMALS = 6
"""Decimals of metres in ``joints.csv`` (1 µm)."""

__all__ = ["MODALITY_BITS", "write_joints_npz", "read_joints_npz", "write_joints_csv", "read_joints_csv"]


def _check(joints: np.ndarray, valid: np.ndarray, modality: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    joints = np.asarray(joints, float)
    T = len(joints)
    valid = np.asarray(valid, bool).reshape(-1)
    modality = np.asarray(modality, np.uint8).reshape(-1)
    if joints.shape != (T, len(TC_JOINTS), 3) or valid.shape != (T,) or modality.shape != (T,):
        raise ValueError(f"joints {joints.shape} / valid {valid.shape} / modality {modality.shape}: expected "
                         f"(T, {len(TC_JOINTS)}, 3) / (T,) / (T,)")
    return joints, valid, modality


def write_joints_npz(path, *, joints, bone_quat, joints_skeleton, valid, modality, fps: float, row: str,
                     meta: dict, imu_calibration: tuple | None = None) -> None:
    """Write ``joints.npz`` atomically (arrays in the module docstring; ``imu_calibration`` is
    ``(q_ref (13, 4), q_ib (13, 4), sensor names)`` w x y z internal frame, or None)."""
    joints, valid, modality = _check(joints, valid, modality)
    arrays = {
        "joints": joints, "bone_quat": np.asarray(bone_quat, float),
        "joints_skeleton": np.asarray(joints_skeleton, float), "valid": valid, "modality": modality,
        "fps": np.float64(fps), "joint_names": np.array(TC_JOINTS), "row": np.array(row),
        "meta_json": np.array(json.dumps(meta, sort_keys=True)),
    }
    if imu_calibration is not None:
        q_ref, q_ib, names = imu_calibration
        arrays.update(imu_q_ref=np.asarray(q_ref, float), imu_q_ib=np.asarray(q_ib, float),
                      imu_sensors=np.array(list(names)))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with atomic_path(path, suffix=".npz") as tmp:
        Path(tmp).write_bytes(buf.getvalue())


def read_joints_npz(path: str | os.PathLike) -> dict:
    """The arrays of a ``joints.npz`` (``meta_json`` parsed into ``meta``); FormatError when a
    required array is missing or has the wrong shape."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise FormatError(path, None, f"not a readable npz file ({e})") from None
    for key in ("joints", "valid", "modality", "bone_quat", "fps", "meta_json"):
        if key not in d:
            raise FormatError(path, None, f"array {key!r} missing")
    T = len(d["joints"])
    if d["joints"].shape != (T, len(TC_JOINTS), 3) or d["bone_quat"].shape != (T, len(TC_JOINTS), 4):
        raise FormatError(path, None, f"joints {d['joints'].shape} / bone_quat {d['bone_quat'].shape}: expected "
                                      f"(T, 21, 3) / (T, 21, 4)")
    try:
        d["meta"] = json.loads(str(d.pop("meta_json")))
    except json.JSONDecodeError as e:
        raise FormatError(path, None, f"meta_json: not JSON ({e})") from None
    return d


def _csv_header() -> str:
    return ",".join(["frame", "time_s", "valid", "modality"] + [f"{j}_{a}" for j in TC_JOINTS for a in "xyz"])


def write_joints_csv(path, joints, valid, modality, fps: float) -> None:
    """Write ``joints.csv`` atomically (columns in the module docstring)."""
    joints, valid, modality = _check(joints, valid, modality)
    lines = [_csv_header()]
    fmt = ",".join([f"%.{CSV_DECIMALS}f"] * (3 * len(TC_JOINTS)))
    for t, (p, v, m) in enumerate(zip(joints, valid, modality)):
        lines.append(f"{t},{t / fps:.6f},{int(v)},{int(m)}," + (fmt % tuple(p.ravel())))
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_joints_csv(path: str | os.PathLike) -> dict:
    """``joints.csv`` -> ``{'joints' (T, 21, 3) m (NaN allowed), 'valid' (T,) bool, 'modality' (T,) uint8,
    'time_s' (T,)}``; a bad line is a FormatError naming the line and column."""
    lines = tx.numbered_lines(path)
    if not lines or lines[0][1].strip() != _csv_header():
        raise FormatError(path, 1, "header: not the joints.csv header (frame,time_s,valid,modality,Hips_x,...)")
    names = _csv_header().split(",")
    rows = []
    for ln, line in lines[1:]:
        if not line.strip():
            continue
        tok = line.strip().split(",")
        if len(tok) != len(names):
            raise FormatError(path, ln, f"{len(tok)} columns, expected {len(names)}")
        rows.append([tx.to_float(t, path, ln, names[i], allow_nan=i >= 4) for i, t in enumerate(tok)])
    a = np.array(rows, float).reshape(-1, len(names))
    tx.check_positions(a[:, 4:][np.isfinite(a[:, 4:])], path, None, "joint positions")
    return {"joints": a[:, 4:].reshape(-1, len(TC_JOINTS), 3), "valid": a[:, 2] != 0,
            "modality": a[:, 3].astype(np.uint8), "time_s": a[:, 1]}
