"""Capture: every row of the estimator over a dataset, written as motion files a user can open.

:func:`capture_sequence` runs the estimator on one
:class:`~totalcap.sim.formats.totalcapture.Sequence` (real or synthetic, with or without ground
truth) with whichever modalities it has, as ``evaluate`` does
(:func:`totalcap.estimator.model.run_sequence`), or frame by frame through the causal path
(:func:`totalcap.estimator.streaming.run_live`, ``live=True``, which also times every frame).
Each row becomes a :class:`RowCapture`: the row's joints, and a **solved skeleton** (the subject's
bone lengths, one rotation per bone) that a BVH file can hold.

The solved skeleton (:func:`solve_rotations`), per frame, parents first:

* a joint with one child among the 21 (Spine .. Spine2, Neck, the shoulders, arms, forearms, thighs
  and shanks) turns by the smallest rotation that points its bone at the row's child joint,
  starting from its **reference** rotation: the IMU bone orientation where the sequence has a
  sensor on that bone (:func:`totalcap.estimator.inertial.estimate_sequence`'s ``bone_quat``),
  else its parent's rotation. So the twist about the bone is the IMU's where there is one, and
  otherwise the least twist relative to the parent (the twist rule);
* a joint with several children (Hips: Spine and both thighs; Spine3: Neck and both shoulders)
  takes the rotation that best aligns its rest offsets to the row's child directions (Kabsch);
* a leaf (Head, the hands, the feet) takes its reference rotation.

Forward kinematics of those rotations from the row's Hips, with the subject's bone lengths, gives
``joints_skeleton``: equal to the row where the row's bone lengths are the subject's (the ``imu``
row), otherwise within the row's bone-length scatter (``fit_mm`` says how far). Bone lengths: the
inertial branch's subject skeleton when the sequence has IMUs (ground truth of the calibration
frames, else the sequence's BVH, else the default), the same rule without IMUs when there is
ground truth or a BVH, and else the median bone lengths of the row itself on the default
skeleton's rest directions.

Frames where a row has no estimate are NaN in ``joints`` and False in ``valid``; the files that
cannot hold NaN (TotalCapture text, BVH) hold the last frame with one there (the first one before
it), as the estimator's hold-fill does.

:func:`capture_dataset` runs every sequence of a dataset and writes, atomically per sequence,
``OUT/S<n>/<seq>/<row>/`` and ``OUT/S<n>/<seq>/summary.json`` (file names:
:mod:`totalcap.sim.formats.layout`); a rerun skips the sequences already written with the same
request. Units and frames: metres, the internal Z-up world, quaternions w x y z.
"""
from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import UserError
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics, local_from_global
from totalcap.sim.core.topology import END_SITES, TC_JOINTS, TC_SENSORS, SENSOR_BONE, default_skeleton, tc_skeleton

from totalcap.estimator.metrics import ROWS
from totalcap.estimator.model import TotalCaptureModel, _hold_fill, run_with_fallback

FORMATS = ("tc", "bvh", "npz", "csv")
"""Output formats: TotalCapture text files, BVH, npz, CSV."""
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass
class RowCapture:
    """One row of one sequence, ready to write.

    Attributes:
        name: the row (:data:`totalcap.estimator.metrics.ROWS`).
        joints: ``(T, 21, 3)`` metres, the row's estimate (NaN where it has none).
        valid: ``(T,)`` bool, the row has an estimate this frame.
        modality: ``(T,)`` uint8, bit 1 the visual branch was usable this frame, bit 2 the inertial one.
        bone_quat: ``(T, 21, 4)`` w x y z global rotations of the solved skeleton (rest = identity).
        joints_skeleton: ``(T, 21, 3)`` metres, the solved skeleton's joints (what the BVH holds).
        skeleton: the solved skeleton (21 joints + end sites, metres, world-aligned rest frames).
        skeleton_source: where its bone lengths came from.
        fit_mm: ``{'mean', 'max'}`` distance from ``joints`` to ``joints_skeleton`` over valid frames, mm.
    """

    name: str
    joints: np.ndarray
    valid: np.ndarray
    modality: np.ndarray
    bone_quat: np.ndarray
    joints_skeleton: np.ndarray
    skeleton: Skeleton
    skeleton_source: str
    fit_mm: dict


@dataclass
class SequenceCapture:
    """Every requested row of one sequence: ``rows`` (written) and ``absent`` (row -> why not);
    ``info`` is the summary's sequence part (frames, modalities, calibration, lost packets, ...)."""

    subject: str
    seq: str
    fps: float
    num_frames: int
    rows: dict = field(default_factory=dict)
    absent: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    imu_calibration: tuple | None = None


# ---------------------------------------------------------------------------
# The solved skeleton
# ---------------------------------------------------------------------------
def _kabsch(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``(T, 4)`` w x y z rotations R minimising ``Σ_k |R â_k − d̂_k|²`` (unit directions): ``a (K, 3)``
    rest offsets, ``d (T, K, 3)`` target vectors."""
    an = a / np.linalg.norm(a, axis=-1, keepdims=True)
    dn = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    H = np.einsum("ki,tkj->tij", an, dn)                  # Σ_k a_k d_kᵀ
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    s = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    D = np.tile(np.eye(3), (len(d), 1, 1))
    D[:, 2, 2] = np.where(s == 0, 1.0, s)
    return cv.mat_to_quat(V @ D @ np.swapaxes(U, -1, -2))


def solve_rotations(joints: np.ndarray, skeleton: Skeleton, bone_ref: np.ndarray | None = None) -> np.ndarray:
    """Global bone rotations ``(T, 21, 4)`` w x y z (rest = identity) of ``skeleton`` (the 21 joints in
    TC_JOINTS order, world-aligned rest offsets) posed on ``joints (T, 21, 3)`` metres (finite), by
    the rule of the module docstring; ``bone_ref (T, 21, 4)`` the reference rotations (NaN: none).
    Each bone aims from its joint's *solved* position (the skeleton's, root at the row's Hips) at the
    row's child joint, so a bone-length difference does not carry down the chain."""
    P = np.asarray(joints, float)
    T = len(P)
    G = np.zeros((T, len(TC_JOINTS), 4))
    X = np.zeros((T, len(TC_JOINTS), 3))                  # the solved joint positions so far
    for j in range(len(TC_JOINTS)):
        par = skeleton.parents[j]
        base = np.tile(_IDENTITY, (T, 1)) if par < 0 else G[:, par]
        X[:, j] = P[:, 0] if par < 0 else \
            X[:, par] + cv.quat_rotate(G[:, par], np.broadcast_to(skeleton.offsets[j], (T, 3)))
        ref = base if bone_ref is None else np.asarray(bone_ref[:, j], float)
        R0 = np.where(np.isfinite(ref).all(-1, keepdims=True), ref, base)
        kids = skeleton.children(j)
        if len(kids) == 1:
            c = kids[0]
            d = P[:, c] - X[:, j]
            ok = np.linalg.norm(d, axis=-1) > 1e-9
            a = cv.quat_rotate(R0, np.broadcast_to(skeleton.offsets[c], (T, 3)))
            q = cv.rotation_between(a, np.where(ok[:, None], d, a))
            G[:, j] = cv.quat_mul(q, R0)
        elif kids:
            G[:, j] = _kabsch(skeleton.offsets[kids], P[:, kids] - X[:, j:j + 1])
        else:
            G[:, j] = R0
    return cv.quat_fix_sign(cv.quat_normalize(G), axis=0)


def with_end_sites(skel21: Skeleton) -> Skeleton:
    """``skel21`` (the 21 joints) plus the default skeleton's five end sites (head top, hand tips,
    toe tips), scaled to its summed bone length."""
    ref = tc_skeleton(1.75)
    scale = float(skel21.bone_lengths().sum() / ref.bone_lengths().sum())
    full = default_skeleton(1.75 * scale)
    names = list(TC_JOINTS) + list(END_SITES)
    parents = list(skel21.parents) + [TC_JOINTS.index(END_SITES[e]) for e in END_SITES]
    offsets = np.concatenate([skel21.offsets, [full.offsets[full.index(e)] for e in END_SITES]])
    return Skeleton(tuple(names), np.array(parents), offsets, frozenset(END_SITES))


def skeleton_motion(skel: Skeleton, root_pos: np.ndarray, bone_quat: np.ndarray, fps: float, name: str = "capture"):
    """A :class:`~totalcap.sim.core.motion.Motion` of ``skel`` (21 joints + end sites) from global
    ``bone_quat (T, 21, 4)`` w x y z and the Hips ``root_pos (T, 3)`` metres (end sites: identity)."""
    from totalcap.sim.core.motion import Motion

    ends = [TC_JOINTS.index(END_SITES[e]) for e in skel.names[len(TC_JOINTS):]]
    g = np.concatenate([bone_quat, bone_quat[:, ends]], axis=1)      # an end site turns with its parent
    return Motion(skel, root_pos, local_from_global(skel, g), fps=fps, name=name)


def _median_skeleton(joints: np.ndarray, valid: np.ndarray) -> Skeleton:
    """The default rest directions with the median bone lengths of ``joints (T, 21, 3)`` over ``valid``."""
    ref = tc_skeleton(1.75)
    P = joints[valid]
    off = ref.offsets.copy()
    for j in range(1, len(TC_JOINTS)):
        L = np.median(np.linalg.norm(P[:, j] - P[:, ref.parents[j]], axis=-1))
        n = np.linalg.norm(off[j])
        if np.isfinite(L) and L > 0 and n > 0:
            off[j] *= L / n
    return ref.with_offsets(off)


def solve_row(name: str, joints: np.ndarray, vis_ok, imu_ok, skel21: Skeleton | None, skel_source: str,
              bone_ref: np.ndarray | None) -> RowCapture:
    """A :class:`RowCapture` from one row's ``joints (T, 21, 3)`` (NaN frames allowed, one finite at
    least), the branches' per-frame flags (None: branch absent), the subject's skeleton (None: the
    row's median bone lengths) and the reference rotations (see :func:`solve_rotations`)."""
    joints = np.asarray(joints, float)
    T = len(joints)
    valid = np.isfinite(joints).all(axis=(1, 2))
    modality = np.zeros(T, np.uint8)
    for ok, bit in ((vis_ok, 1), (imu_ok, 2)):
        if ok is not None:
            modality |= (np.asarray(ok, bool)[:T] * bit).astype(np.uint8)
    if skel21 is None:
        skel21, skel_source = _median_skeleton(joints, valid), "median bone lengths of this row"
    filled = _hold_fill(joints, valid)
    G = solve_rotations(filled, skel21, bone_ref)
    pos, _ = forward_kinematics(skel21, filled[:, 0], local_from_global(skel21, G))
    e = np.linalg.norm(pos[valid] - joints[valid], axis=-1) * 1000.0
    fit = {"mean": round(float(e.mean()), 3), "max": round(float(e.max()), 3)}
    return RowCapture(name, joints, valid, modality, G, pos, with_end_sites(skel21), skel_source, fit)


# ---------------------------------------------------------------------------
# One sequence
# ---------------------------------------------------------------------------
def _absent_reason(name: str, model: TotalCaptureModel, seq, rows: dict, vis_error: str | None = None,
                   imu_error: str | None = None) -> str | None:
    """Why row ``name`` cannot be written for ``seq`` (None: it can); ``vis_error`` / ``imu_error``: why
    the visual / inertial branch failed, when it did."""
    r = rows.get(name)
    if r is not None:
        return None if np.isfinite(r).all(axis=(1, 2)).any() else "no frame with an estimate"
    vis = vis_error or ("no mattes in this sequence" if not seq.matte_paths else
           "no camera calibration (calibration.cal)" if not seq.cameras else
           "the model has no CNN" if model.cnn is None else "no visual estimate")
    imu = imu_error or ("no IMU stream (.sensors) in this sequence" if seq.imu is None else "no inertial estimate")
    if name == "pvh":
        return vis
    if name == "imu":
        return imu
    if name == "pvh_tsp":
        return vis if rows.get("pvh") is None else "the model has no visual TSP" if model.tsp_vis is None \
            else "no frame with a visual hull"
    if name == "imu_tsp":
        return imu if rows.get("imu") is None else "the model has no inertial TSP" if model.tsp_imu is None \
            else "no usable IMU frame"
    if name == "fused_dl" and model.fusion is None:
        return "the model has no fusion layer"
    need = [(k, _absent_reason(k, model, seq, rows, vis_error, imu_error)) for k in ("pvh_tsp", "imu_tsp")]
    return "needs pvh_tsp and imu_tsp: " + "; ".join(f"{k}: {why}" for k, why in need if why)


def _inertial_reference(model: TotalCaptureModel, seq):
    """The inertial branch's bone rotations, subject skeleton and calibration for ``seq`` (the
    settings of ``model.config``; root at the origin: only the rotations are used)."""
    from totalcap.estimator.inertial import estimate_sequence

    c = model.config
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimate_sequence(seq, root=None, calibration=c.calibration, calib_seconds=c.calib_seconds)


def _bone_reference(res, T: int) -> np.ndarray | None:
    """``(T, 21, 4)`` IMU bone rotations on the bones with a sensor present, NaN elsewhere."""
    if res is None:
        return None
    ref = np.full((T, len(TC_JOINTS), 4), np.nan)
    n = min(T, len(res.bone_quat))
    for s in TC_SENSORS:
        if s not in res.missing:
            j = TC_JOINTS.index(SENSOR_BONE[s])
            ref[:n, j] = res.bone_quat[:n, j]
    ok = ~np.asarray(res.lost, bool)[:n]                 # a frame whose sample was lost: no reference
    for i, s in enumerate(TC_SENSORS):
        ref[:n][~ok[:, i], TC_JOINTS.index(SENSOR_BONE[s])] = np.nan
    return ref


def _sequence_info(seq, res, out) -> dict:
    """The summary's description of ``seq``: frames, modalities, calibration, lost packets, streams."""
    cams = sorted(seq.matte_paths, key=lambda n: (len(n), n)) if seq.matte_paths else []
    imu = None if seq.imu is None else {"sensors": list(seq.imu.names),
                                        "missing": [] if res is None else list(res.missing)}
    info: dict = {"frames": int(seq.num_frames), "fps": float(seq.fps), "ground_truth": seq.gt_pos is not None,
                  "modalities": {"video": {"cameras": cams} if cams and seq.cameras else None, "imu": imu},
                  "calibration": {"imu": None if res is None else res.info.get("calibration"),
                                  "cameras": f"calibration.cal ({len(seq.cameras)} cameras)" if seq.cameras
                                  else None},
                  "lost_packets": None}
    if seq.imu is not None and seq.imu.valid is not None:
        lost = ~np.asarray(seq.imu.valid, bool)[:seq.num_frames]
        info["lost_packets"] = {"samples": int(lost.sum()), "of": int(lost.size),
                                "per_sensor": {s: int(n) for s, n in zip(seq.imu.names, lost.sum(0)) if n}}
    if seq.streams is not None:
        info["streams"] = seq.streams.issues()
    for k in ("visual_frames_without_hull", "floor_contact"):
        if k in out.info:
            info[k] = out.info[k]
    if "imu" in out.info:
        info["imu_root"] = out.info["imu"].get("root_source")
    return info


def _subject_skeleton(seq, res, model: TotalCaptureModel) -> tuple[Skeleton | None, str]:
    """The subject's 21-joint skeleton and its source (None: use each row's own bone lengths)."""
    if res is not None and res.skeleton is not None:
        return res.skeleton.subset(list(TC_JOINTS)), res.info.get("bone_lengths", "inertial branch")
    if seq.gt_pos is not None and seq.gt_ori is not None or seq.bvh_path:
        from totalcap.estimator.inertial import _subject_skeleton as subject

        calib = slice(0, max(1, int(round(model.config.calib_seconds * float(seq.fps or 60.0)))))
        sk, src = subject(seq, calib, "auto", 1.75)
        return sk.subset(list(TC_JOINTS)), src
    return None, ""


def _run(model: TotalCaptureModel, seq, live: bool, cameras, cache, device: str, progress: bool, latency: list):
    """:func:`~totalcap.estimator.streaming.run_live` (per-frame seconds into ``latency``) or
    :func:`~totalcap.estimator.model.run_sequence`."""
    if live:
        from totalcap.estimator.streaming import run_live

        return run_live(model, seq, cameras=cameras, device=device, latency=latency)
    from totalcap.estimator.model import run_sequence

    return run_sequence(model, seq, cameras=cameras, cache=cache, progress=progress)


def capture_sequence(model: TotalCaptureModel, seq, *, rows=ROWS, live: bool = False, cameras=None, cache=None,
                     device: str = "cpu", progress: bool = False) -> SequenceCapture:
    """Every row of ``rows`` for one dataset sequence (see the module docstring); ``live`` streams the
    frames through :func:`totalcap.estimator.streaming.run_live` and puts the per-frame latency
    (median, 99th percentile, ms) and frames per second into ``info['live']``."""
    t0 = time.perf_counter()
    lat: list = []
    def run(m, sq):
        lat.clear()
        return _run(m, sq, live, cameras, cache, device, progress, lat)

    out, vis_error, imu_error = run_with_fallback(run, model, seq)
    res = _inertial_reference(model, seq) if seq.imu is not None and imu_error is None else None
    cap = SequenceCapture(seq.subject, seq.seq, float(seq.fps or 60.0), int(seq.num_frames))
    cap.info = _sequence_info(seq, res, out)
    if vis_error or imu_error:
        cap.info["branch_error"] = vis_error or imu_error
    cap.info["mode"] = "live" if live else "batch"
    if live and lat:
        ms = np.asarray(lat) * 1000.0
        cap.info["live"] = {"latency_ms": {"median": round(float(np.median(ms)), 3),
                                           "p99": round(float(np.percentile(ms, 99)), 3)},
                            "fps": round(float(len(ms) / (ms.sum() / 1000.0)), 2), "frames": len(ms),
                            "device": device}
    if res is not None:
        cap.imu_calibration = (res.q_ref, res.q_ib, TC_SENSORS)
    skel21, src = _subject_skeleton(seq, res, model)
    ref = _bone_reference(res, seq.num_frames)
    for name in rows:
        why = _absent_reason(name, model, seq, out.rows, vis_error, imu_error)
        if why is not None:
            cap.absent[name] = why
            continue
        cap.rows[name] = solve_row(name, out.rows[name][:seq.num_frames], out.vis_ok, out.imu_ok, skel21, src, ref)
    cap.info["skeleton"] = src or "median bone lengths of each row"
    cap.info["estimate_s"] = round(time.perf_counter() - t0, 2)
    return cap


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------
def write_row(folder, row: RowCapture, fps: float, formats=FORMATS, meta: dict | None = None,
              imu_calibration: tuple | None = None) -> list[str]:
    """Write one row's files into ``folder`` (created) in ``formats``; returns the file names.

    ``tc``: ``gt_skel_gbl_pos.txt`` (the row's joints, inches, Vicon Y up) and ``gt_skel_gbl_ori.txt``
    (the solved bone rotations in the real files' bone frames, ``'tc-solved'``), by the generator's
    :class:`~totalcap.sim.formats.totalcapture.GroundTruthWriter`; ``bvh``: ``skeleton.bvh``, the solved
    skeleton (Y up, metres, ZXY channels, the sequence's frame rate: what Blender's BVH importer reads
    at scale 1); ``npz`` / ``csv``: :mod:`totalcap.sim.formats.capture`. Frames without an estimate hold
    the previous one in the text and BVH files (``valid`` in the npz and CSV says which)."""
    from totalcap.sim.formats import layout
    from totalcap.sim.formats.bvh import write_bvh
    from totalcap.sim.formats.capture import write_joints_csv, write_joints_npz
    from totalcap.sim.formats.totalcapture import GroundTruthWriter

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    filled = _hold_fill(row.joints, row.valid)
    written = []
    if "tc" in formats:
        with GroundTruthWriter(folder) as w:
            for p, q in zip(filled, row.bone_quat):
                w.write(p, q)
        written += [layout.GT_POS, layout.GT_ORI]
    if "bvh" in formats:
        motion = skeleton_motion(row.skeleton, filled[:, 0], row.bone_quat, fps, name=row.name)
        write_bvh(folder / layout.CAPTURE_BVH, motion, up="y", unit_m=1.0, rotation_order="ZXY")
        written.append(layout.CAPTURE_BVH)
    if "npz" in formats:
        m = dict(meta or {}, row=row.name, skeleton=row.skeleton_source, skeleton_fit_mm=row.fit_mm)
        write_joints_npz(folder / layout.CAPTURE_NPZ, joints=row.joints, bone_quat=row.bone_quat,
                         joints_skeleton=row.joints_skeleton, valid=row.valid, modality=row.modality, fps=fps,
                         row=row.name, meta=m, imu_calibration=imu_calibration)
        written.append(layout.CAPTURE_NPZ)
    if "csv" in formats:
        write_joints_csv(folder / layout.CAPTURE_CSV, row.joints, row.valid, row.modality, fps)
        written.append(layout.CAPTURE_CSV)
    return written


def summary_of(cap: SequenceCapture, written: dict, request: dict) -> dict:
    """The ``summary.json`` document of one captured sequence."""
    rows = {}
    for name in request["rows"]:
        if name in cap.rows:
            r = cap.rows[name]
            rows[name] = {"written": written[name], "valid_frames": int(r.valid.sum()),
                          "skeleton_fit_mm": r.fit_mm}
        else:
            rows[name] = {"absent": cap.absent.get(name, "not computed")}
    return {"format": "totalcap-capture-1", "sequence": f"{cap.subject}/{cap.seq}", **cap.info, "rows": rows,
            "request": request}


def _request(model_name: str, model: TotalCaptureModel, rows, formats, live: bool, cameras, align: str) -> dict:
    """What decides a capture's files (a rerun with the same request skips the sequence)."""
    return {"model": model_name, "model_meta_name": model.meta.get("name"), "config": asdict(model.config),
            "rows": list(rows), "formats": list(formats), "live": bool(live),
            "cameras": None if cameras is None else list(cameras), "align": align}


def write_sequence(out, cap: SequenceCapture, request: dict, extra=None) -> Path:
    """Write ``OUT/<subject>/<seq>/`` atomically: into ``.tmp-<seq>-<pid>`` beside it, renamed onto the
    final name when complete (an older folder of the same name is replaced); returns the folder.
    ``extra(folder) -> dict``: writes more files into the temporary folder (a video); what it returns
    goes into the summary as ``extra_files``."""
    from totalcap.sim.core.errors import atomic_write_text
    from totalcap.sim.formats import layout

    parent = Path(out) / cap.subject
    parent.mkdir(parents=True, exist_ok=True)
    final = parent / cap.seq
    for stale in [*parent.glob(f".tmp-{cap.seq}-*"), *parent.glob(f".old-{cap.seq}-*")]:
        shutil.rmtree(stale, ignore_errors=True)         # left by an interrupted run
    tmp = parent / f".tmp-{cap.seq}-{os.getpid()}"
    try:
        written = {}
        meta = {"model": request["model"], "config": request["config"], "sequence": f"{cap.subject}/{cap.seq}",
                "mode": cap.info.get("mode"), "calibration": cap.info.get("calibration")}
        for name, row in cap.rows.items():
            written[name] = write_row(tmp / name, row, cap.fps, request["formats"], meta, cap.imu_calibration)
        doc = summary_of(cap, written, request)
        if extra is not None:
            doc["extra_files"] = extra(tmp)
        atomic_write_text(tmp / layout.CAPTURE_SUMMARY, json.dumps(doc, indent=2) + "\n")
        old = None
        if final.exists():
            old = parent / f".old-{cap.seq}-{os.getpid()}"
            os.replace(final, old)
        os.replace(tmp, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def already_captured(out, subject: str, seq: str, request: dict) -> bool:
    """Whether ``OUT/<subject>/<seq>/summary.json`` exists and was written for ``request``."""
    from totalcap.sim.formats import layout

    p = Path(out) / subject / seq / layout.CAPTURE_SUMMARY
    try:
        return json.loads(p.read_text()).get("request") == json.loads(json.dumps(request))
    except (OSError, ValueError, AttributeError):
        return False


def _select(root, subjects, sequences) -> list:
    """The dataset's sequences (SequenceRefs) of ``subjects`` and ``sequences`` (names, any case; None: all)."""
    from totalcap.sim.formats.totalcapture import discover

    found = discover(root)
    if not found:
        raise UserError(f"{root}: no TotalCapture sequence found (expected S<n>/<sequence>/ folders or the "
                        "archives' modality folders)")
    refs = found
    if subjects:
        want = {s.strip().lower() for s in subjects}
        refs = [r for r in refs if r.subject.lower() in want]
    if sequences:
        want = {s.strip().lower() for s in sequences}
        refs = [r for r in refs if r.seq.lower() in want or f"{r.subject}/{r.seq}".lower() in want]
    if not refs:
        have = ", ".join(f"{r.subject}/{r.seq}" for r in found)
        raise UserError(f"{root}: no sequence matches --subjects/--sequences (sequences there: {have})")
    return refs


def capture_dataset(data, out, model: TotalCaptureModel | str = "bundled", *, subjects=None, sequences=None,
                    rows=ROWS, formats=FORMATS, live: bool = False, cameras: str | None = None, align: str = "auto",
                    device: str = "cpu", resume: bool = True, log=print, extra=None, extra_request=None,
                    model_name: str | None = None) -> list[dict]:
    """Capture every selected sequence of ``data`` into ``out`` (see the module docstring); returns the
    summaries. ``cameras``: '1,3,5' or 'cam1,cam3' (default all); ``align``: how the streams are
    aligned (:func:`totalcap.sim.preprocess.streams.load_clean_sequence`). ``extra(seq, cap, folder) -> dict``
    writes more files into each sequence's folder before it is renamed into place (e.g. a video);
    ``extra_request`` (JSON-able) says what it writes, and is part of the request a rerun compares.
    ``model_name``: how the summaries name the model (default: ``model`` when a name or path)."""
    from totalcap.sim.preprocess.streams import load_clean_sequence

    from totalcap.estimator.evaluate import parse_cameras
    from totalcap.estimator.pvh import PVHCache

    if model_name is None:
        model_name = str(model) if not isinstance(model, TotalCaptureModel) else str(model.meta.get("name") or "given")
    if not isinstance(model, TotalCaptureModel):
        model = TotalCaptureModel.load(model)
    bad = [r for r in rows if r not in ROWS]
    if bad or not rows:
        raise UserError(f"--rows: unknown row {', '.join(bad) or '(none)'} (rows: {', '.join(ROWS)})")
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise UserError(f"--format: unknown format {', '.join(bad) or '(none)'} (formats: {', '.join(FORMATS)})")
    summaries = []
    for ref in _select(data, subjects, sequences):
        seq = load_clean_sequence(data, ref.subject, ref.seq, align=align)
        cams = parse_cameras(cameras, [c.name for c in seq.cameras]) if cameras and seq.cameras else None
        request = _request(model_name, model, rows, formats, live, cams, align)
        if extra_request is not None:
            request["extra"] = extra_request
        key = f"{seq.subject}/{seq.seq}"
        if resume and already_captured(out, seq.subject, seq.seq, request):
            if log:
                log(f"{key}: already captured in {Path(out) / key} (same request), skipped")
            summaries.append(json.loads((Path(out) / key / "summary.json").read_text()))
            continue
        cap = capture_sequence(model, seq, rows=rows, live=live, cameras=cams, device=device,
                               cache=None if live else PVHCache(Path(data) / ".pvh_cache"))
        folder = write_sequence(out, cap, request, None if extra is None else lambda tmp: extra(seq, cap, tmp))
        doc = json.loads((folder / "summary.json").read_text())
        summaries.append(doc)
        if log:
            log(describe(doc))
    return summaries


def describe(doc: dict) -> str:
    """A few lines saying what one ``summary.json`` holds."""
    m = doc["modalities"]
    mods = [f"video ({len(m['video']['cameras'])} cameras)"] if m.get("video") else []
    mods += ["IMU"] if m.get("imu") else []
    lines = [f"{doc['sequence']}: {doc['frames']} frames, {' + '.join(mods) or 'no modality'}"
             f"{'' if doc['ground_truth'] else ', no ground truth'}, {doc['mode']}"]
    ok = [k for k, v in doc["rows"].items() if "written" in v]
    if ok:
        lines.append(f"  written: {', '.join(ok)}")
    for k, v in doc["rows"].items():
        if "absent" in v:
            lines.append(f"  {k}: absent ({v['absent']})")
    if "live" in doc:
        lv = doc["live"]
        lines.append(f"  live: latency median {lv['latency_ms']['median']:.1f} ms, 99th percentile "
                     f"{lv['latency_ms']['p99']:.1f} ms, {lv['fps']:.1f} frames/s ({lv['device']})")
    return "\n".join(lines)


__all__ = ["FORMATS", "RowCapture", "SequenceCapture", "solve_rotations", "solve_row", "skeleton_motion",
           "with_end_sites", "capture_sequence", "write_row", "write_sequence", "summary_of", "already_captured",
           "capture_dataset", "describe"]
