"""A `Rerun <https://rerun.io>`_ recording (``.rrd``) of one sequence, opened with ``rerun FILE.rrd``.

Needs the optional extra ``totalcap[viewer]`` (``rerun-sdk``), imported only here and only when
a recording is written. Everything is on two timelines: ``frame`` (the sequence frame index
``0..T-1`` as :func:`~totalcap.sim.preprocess.streams.load_clean_sequence` aligns the streams, the
alignment ``totalcap capture`` used) and
``time`` (``frame / fps`` seconds). Entities (world: metres, Z up)::

    world                               the world's axes (right-handed, Z up)
    world/cameras/cam<k>                the camera's pose (static)
    world/cameras/cam<k>/image          its pinhole (static) and its images (matte or video frames)
    world/ground_truth/joints, /bones   the 21 Vicon joints and 20 bones, green
    world/estimate/<row>/joints, /bones an estimate (a ``totalcap capture`` row), :data:`ROW_COLORS`
    imu/acc/<sensor>                    specific force, m/s², sensor frame (x, y, z)
    imu/gyro/<sensor>                   angular rate, rad/s, sensor frame (x, y, z)
    error/<row>                         mean joint position error per frame, mm (no rigid alignment)

Frames with no estimate (non-finite joints) log an empty skeleton. The IMU traces are the stream
the estimator reads; samples flagged invalid there (lost, or repaired by the cleaning) are NaN,
a gap in the plot.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from totalcap.cli.video import BONES, GT_COLOR, PRED_COLOR, video_frames
from totalcap.sim.core.errors import FormatError, UserError, atomic_path

IMAGE_KINDS = ("auto", "videos", "mattes", "none")
"""Which camera images go in: ``auto`` = each camera's real video when present, else its matte."""
MAX_IMAGE_HEIGHT = 360
"""Camera images taller than this (pixels) are scaled down (a real 1080p video to 640×360)."""
JPEG_QUALITY = 85
ROW_COLORS = {"fused_dl": (235, 60, 60), "fused_mean": (240, 150, 40), "pvh": (60, 110, 235),
              "pvh_tsp": (60, 190, 235), "imu": (150, 70, 220), "imu_tsp": (220, 70, 190)}
"""RGB colour of each capture row in 3D (``fused_dl`` red as in the skeleton video); other rows red."""
ALIGNS = ("auto", "start", "end")
"""Stream alignments (:func:`totalcap.sim.preprocess.streams.load_clean_sequence`), as ``capture`` and ``evaluate``."""
SUMMARY = "summary.json"
"""The per-sequence summary ``totalcap capture`` writes beside its rows."""


def require_rerun():
    """The ``rerun`` module; a :class:`UserError` naming the extra when it is not installed."""
    try:
        import rerun
    except ImportError as e:
        raise UserError(f"the viewer needs rerun-sdk ({e}): pip install 'totalcap[viewer]'") from None
    return rerun


def find_sequence(data_dir, spec: str | None) -> tuple[str, str, list[str]]:
    """``(subject, seq, every 'S<n>/<seq>' there)`` for ``spec`` ``'S1/walking2'`` (None: the first
    sequence found); a malformed or unknown one is a :class:`UserError` listing the sequences."""
    from totalcap.sim.formats.totalcapture import discover

    names = [f"{r.subject}/{r.seq}" for r in discover(data_dir)]
    if not names:
        raise UserError(f"{data_dir}: no sequence found (expected the TotalCapture layout, FORMATS.md)")
    if spec is None:
        spec = names[0]
    parts = spec.replace("\\", "/").strip("/").split("/")
    if len(parts) != 2 or not all(parts):
        raise UserError(f"--sequence {spec!r}: expected SUBJECT/SEQUENCE, e.g. {names[0]}")
    subj = parts[0].upper() if parts[0].upper().startswith("S") else f"S{parts[0]}"
    name = f"{subj}/{parts[1].lower()}"
    if name not in names:
        raise UserError(f"{data_dir}: no sequence {spec} (sequences there: {', '.join(names)})")
    return subj, parts[1].lower(), names


def read_capture(capture_dir, subject: str, seq: str) -> tuple[dict[str, np.ndarray], str | None]:
    """The estimates ``totalcap capture`` wrote for one sequence and the stream alignment it used.

    Returns ``(row -> joints (T, 21, 3) metres, align)``: the joints from
    ``capture_dir/<subject>/<seq>/<row>/joints.npz`` (key ``joints``), rows sorted by name;
    ``align`` (``'auto' 'start' 'end'``) from ``<seq>/summary.json``'s ``request.align``, None
    when it does not say. No row there is a :class:`UserError`; a malformed file a :class:`FormatError`.
    """
    from totalcap.sim.formats import text as tx

    folder = Path(capture_dir) / subject / seq
    files = sorted(folder.glob("*/joints.npz")) if folder.is_dir() else []
    if not files:
        raise UserError(f"--capture {capture_dir}: no {subject}/{seq}/<row>/joints.npz there "
                        f"(written by totalcap capture --out)")
    out = {}
    for f in files:
        try:
            with np.load(f, allow_pickle=False) as z:
                j = np.asarray(z["joints"], float)
        except (OSError, ValueError, KeyError) as e:
            raise FormatError(f, None, f"captured joints: cannot read the array 'joints' ({e})") from None
        if j.ndim != 3 or j.shape[1:] != (len(BONES) + 1, 3):
            raise FormatError(f, None, f"captured joints: expected shape (T, 21, 3), got {j.shape}")
        out[f.parent.name] = j
    align = None
    if (folder / SUMMARY).is_file():
        doc = tx.read_json(folder / SUMMARY, "capture summary")
        req = doc.get("request") if isinstance(doc, dict) else None
        align = req.get("align") if isinstance(req, dict) and req.get("align") in ALIGNS else None
    return out, align


def _rgb(bgr) -> list[int]:
    return [int(bgr[2]), int(bgr[1]), int(bgr[0])]


def _log_skeleton(rr, rec, path: str, joints: np.ndarray, color) -> None:
    """``joints (21, 3)``: its finite joints as points and the bones with both ends finite."""
    ok = np.isfinite(joints).all(axis=1)
    strips = [joints[[a, b]] for a, b in BONES if ok[a] and ok[b]]
    rec.log(f"{path}/joints", rr.Points3D(joints[ok], colors=color, radii=0.02))
    rec.log(f"{path}/bones", rr.LineStrips3D(strips, colors=color, radii=0.01))


def _time_columns(rr, frames: np.ndarray, fps: float) -> list:
    return [rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("time", duration=frames / fps)]


def _log_series(rr, rec, path: str, values: np.ndarray, fps: float, names: list[str]) -> None:
    """``values (T, k)`` as ``k`` plotted series on both timelines."""
    rec.log(path, rr.SeriesLines(names=names), static=True)
    rec.send_columns(path, indexes=_time_columns(rr, np.arange(len(values)), fps),
                     columns=rr.Scalars.columns(scalars=np.asarray(values, float)))


def _log_cameras(rr, rec, s, images: str, image_step: int, log) -> dict[str, int]:
    """Each camera's pose, pinhole and images (every ``image_step``-th frame); camera -> images logged."""
    import cv2

    counts = {}
    for cam in s.cameras or []:
        src = {"videos": s.video_paths.get(cam.name), "mattes": s.matte_paths.get(cam.name),
               "auto": s.video_paths.get(cam.name) or s.matte_paths.get(cam.name), "none": None}[images]
        ent = f"world/cameras/{cam.name}"
        rec.log(ent, rr.Transform3D(translation=cam.center, mat3x3=np.asarray(cam.R).T), static=True)
        n, shown = 0, None
        if src is not None:
            for i, img in enumerate(video_frames(src, cam, s.offsets.get("video", 0))):
                if i >= s.num_frames:
                    break
                if i % image_step:
                    continue
                h, w = img.shape[:2]
                if h > MAX_IMAGE_HEIGHT:
                    w, h = int(round(w * MAX_IMAGE_HEIGHT / h)), MAX_IMAGE_HEIGHT
                    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
                if shown is None:
                    shown = cam.scaled(w, h)
                    rec.log(f"{ent}/image", rr.Pinhole(image_from_camera=shown.K, resolution=[w, h],
                                                       camera_xyz=rr.ViewCoordinates.RDF), static=True)
                grey = img.ndim == 2
                ok, buf = cv2.imencode(".png" if grey else ".jpg", img,
                                       [] if grey else [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                rec.set_time("frame", sequence=i)
                rec.set_time("time", duration=i / s.fps)
                rec.log(f"{ent}/image", rr.EncodedImage(contents=buf.tobytes(),
                                                        media_type="image/png" if grey else "image/jpeg"))
                n += 1
        if shown is None:
            rec.log(f"{ent}/image", rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height],
                                               camera_xyz=rr.ViewCoordinates.RDF), static=True)
        counts[cam.name] = n
        log(f"  {cam.name}: {n} images" + (f" from {Path(src).name}" if src is not None else ""))
    return counts


def _blueprint(rr, cams: list[str], has_imu: bool, has_error: bool):
    """The layout the recording opens with: the 3D world, the cameras, the plots."""
    import rerun.blueprint as rrb

    plots = [rrb.TimeSeriesView(origin=o, name=n) for o, n, ok in
             (("imu/acc", "IMU specific force, m/s²", has_imu), ("imu/gyro", "IMU angular rate, rad/s", has_imu),
              ("error", "error per frame, mm", has_error)) if ok]
    views = [rrb.Spatial3DView(origin="world", name="world")]
    if cams:
        views.append(rrb.Grid(*[rrb.Spatial2DView(origin=f"world/cameras/{c}/image", name=c) for c in cams]))
    if plots:
        views.append(rrb.Vertical(*plots))
    return rrb.Blueprint(rrb.Horizontal(*views), collapse_panels=False)


def write_recording(data_dir, subject: str, seq: str, out, estimates: dict[str, np.ndarray] | None = None,
                    images: str = "auto", image_step: int = 1, align: str = "auto", log=print) -> dict:
    """Write the recording of ``subject``/``seq`` of ``data_dir`` to ``out`` (``.rrd``, atomic).

    Args:
        estimates: row -> joints ``(T', 21, 3)`` metres, frame ``i`` = sequence frame ``i``
            (:func:`read_capture`); frames past the sequence's end are left out.
        images: one of :data:`IMAGE_KINDS`; image_step: log every ``image_step``-th camera image.
        align: how the streams are aligned (one of :data:`ALIGNS`; use the capture's own).

    Returns:
        ``{"out", "frames", "fps", "entities", "images"}`` (entities: the paths written, sorted;
        images: camera -> images logged).
    """
    from totalcap.sim.preprocess.streams import load_clean_sequence

    if images not in IMAGE_KINDS:
        raise ValueError(f"images must be one of {IMAGE_KINDS}, got {images!r}")
    rr = require_rerun()
    s = load_clean_sequence(data_dir, subject, seq, align=align)
    T, fps = s.num_frames, float(s.fps)
    estimates = {k: np.asarray(v, float)[:T] for k, v in (estimates or {}).items()}
    out = Path(out)
    with atomic_path(out, suffix=".rrd") as tmp:
        rec = rr.RecordingStream("totalcap", recording_id=f"{subject}/{seq}")
        cams = [c.name for c in s.cameras or []]
        errors = estimates if s.gt_pos is not None else {}
        rec.save(tmp, default_blueprint=_blueprint(rr, cams, s.imu is not None, bool(errors)))
        try:
            entities = _log_all(rr, rec, s, estimates, errors)
            counts = _log_cameras(rr, rec, s, images, max(1, int(image_step)), log)
            rec.flush()
        finally:
            rec.disconnect()
    entities += [f"world/cameras/{c}{k}" for c in cams for k in ("", "/image")]
    return {"out": str(out), "frames": T, "fps": fps, "entities": sorted(entities), "images": counts}


def _log_all(rr, rec, s, estimates: dict, errors: dict) -> list[str]:
    """The skeletons, IMU traces and errors of sequence ``s``; returns the entity paths."""
    T, fps = s.num_frames, float(s.fps)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    entities = ["world"]
    for i in range(T):
        rec.set_time("frame", sequence=i)
        rec.set_time("time", duration=i / fps)
        if s.gt_pos is not None:
            _log_skeleton(rr, rec, "world/ground_truth", s.gt_pos[i], _rgb(GT_COLOR))
        for row, j in estimates.items():
            if i < len(j):
                _log_skeleton(rr, rec, f"world/estimate/{row}", j[i], ROW_COLORS.get(row, _rgb(PRED_COLOR)))
    if s.gt_pos is not None:
        entities += ["world/ground_truth/joints", "world/ground_truth/bones"]
    entities += [f"world/estimate/{r}/{k}" for r in estimates for k in ("joints", "bones")]
    if s.imu is not None:
        ok = s.imu.valid[..., None]
        for q, v in (("acc", s.imu.acc), ("gyro", s.imu.gyro)):
            if v is None:
                continue
            v = np.where(ok, v, np.nan)
            for k, name in enumerate(s.imu.names):
                _log_series(rr, rec, f"imu/{q}/{name}", v[:, k], fps, ["x", "y", "z"])
                entities.append(f"imu/{q}/{name}")
    for row, j in errors.items():
        n = min(len(j), T)
        err = np.linalg.norm(j[:n] - s.gt_pos[:n], axis=-1).mean(axis=-1) * 1000.0
        _log_series(rr, rec, f"error/{row}", err[:, None], fps, ["mean joint error, mm"])
        entities.append(f"error/{row}")
    return entities
