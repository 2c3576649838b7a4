"""Evaluation: the paper's table over a dataset's test split (or every sequence).

MPJPE in mm, absolute, no alignment, over the 21 Vicon joints (``mpjpe_mm``), the
16-joint subset (``mpjpe16_mm``) and root-relative (``mpjpe_rel_mm``); per sequence
and the frame-weighted mean. Every row is averaged over the same frames (per sequence,
those where the ground truth exists and every row available there has an estimate); each
row's ``coverage`` and, for the rows fed by the IMUs, the frames where they ran on the IMUs
alone (``fallback``) are reported beside it (:func:`summarize`). Rows a dataset cannot give
(no mattes, no IMU files) are ``null`` in the JSON and "n/a" in the table, never a crash.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from totalcap.sim.core.errors import UserError
from totalcap.sim.core.topology import TC_JOINTS, TC_JOINTS16, TEST_SEQUENCES

from totalcap.estimator.metrics import ROWS, format_table, joint_errors, table_rows
from totalcap.estimator.model import SequenceOutput, TotalCaptureModel, run_sequence, run_with_fallback, save_json

METRICS = {"mpjpe_mm": (TC_JOINTS, False), "mpjpe16_mm": (TC_JOINTS16, False), "mpjpe_rel_mm": (TC_JOINTS, True)}


def select_sequences(root, split: str = "test", subjects=None):
    """SequenceRefs of ``root``: ``split='test'`` (walking2, freestyle3, acting3 of every subject) or ``'all'``."""
    from totalcap.sim.formats.totalcapture import discover

    found = discover(root)
    if not found:
        raise UserError(f"{root}: no TotalCapture sequence found (expected S<n>/<sequence>/ folders or the "
                        "archives' modality folders)")
    if split not in ("test", "all"):
        raise UserError(f"--split must be 'test' or 'all', got {split!r}")
    refs = found
    if subjects:
        want = {s.strip().lower() for s in subjects}
        refs = [r for r in refs if r.subject.lower() in want]
        if not refs:
            have = sorted({r.subject for r in found}, key=lambda s: (len(s), s))
            raise UserError(f"{root}: no subject {', '.join(subjects)} (subjects there: {', '.join(have)})")
    pool = refs
    if split == "test":
        refs = [r for r in refs if r.seq.lower() in TEST_SEQUENCES]
    if not refs:                 # only the 'test' split can leave none here
        where = f" of {', '.join(subjects)}" if subjects else ""
        raise UserError(f"{root}: no sequence{where} in the 'test' split ({', '.join(TEST_SEQUENCES)}; sequences "
                        f"there: {', '.join(sorted({r.seq for r in pool}))}); try --split all")
    return refs


def parse_cameras(spec: str | None, available: list[str]) -> list[str] | None:
    """'1,3,5,7' or 'cam1,cam3' -> camera names (None = all)."""
    if not spec:
        return None
    names = []
    for tok in spec.split(","):
        tok = tok.strip()
        name = f"cam{tok}" if tok.isdigit() else tok
        if name not in available:
            raise UserError(f"--cameras: no camera {tok!r} (available: {', '.join(available)})")
        names.append(name)
    return names


def _sequence_cameras(seq, cameras) -> list[str] | None:
    """The camera names ``evaluate``'s ``cameras`` picks on ``seq`` (None: all, or no cameras)."""
    if not seq.cameras:
        return None
    if callable(cameras):                              # per sequence: its own rig (a random-rig dataset)
        return list(cameras(seq.cameras))
    return parse_cameras(cameras, [c.name for c in seq.cameras])


IMU_ROWS = ("imu", "imu_tsp", "fused_mean", "fused_dl")
"""The rows that rest on the inertial branch's calibration (and take the IMUs' root without vision)."""
FUSED_ROWS = ("fused_mean", "fused_dl")
VISUAL_ROWS = ("pvh", "pvh_tsp")
"""The rows of the visual branch alone; every other row (an optional one too) is fed by the IMUs."""


def frame_masks(o: SequenceOutput) -> dict:
    """The frames of one sequence each figure of :func:`summarize` is taken over, ``(T,)`` bool each
    (T the ground truth's frames): ``gt`` (the ground truth is finite), ``own[row]`` (that row has
    its own estimate there too), ``fair`` (``gt`` and every row available on the sequence has an
    estimate; a row without any estimate on the sequence counts as unavailable there),
    ``imu_alone`` (the visual branch had no trustworthy estimate and the IMUs had one: the IMU rows'
    root and the fused rows come from the IMUs alone) and ``vision_alone`` (the converse)."""
    gt = np.asarray(o.gt, float)
    T = len(gt)
    gt_ok = np.isfinite(gt).all(axis=(1, 2))
    own = {}
    for row in dict.fromkeys([*ROWS, *o.rows]):            # an optional row of the model too
        pred = o.rows.get(row)
        if pred is None:
            continue
        n = min(len(pred), T)
        f = np.zeros(T, bool)
        f[:n] = np.isfinite(np.asarray(pred[:n], float)).all(axis=(1, 2))
        own[row] = f & gt_ok
    fair = gt_ok.copy()
    for f in own.values():
        if f.any():
            fair &= f

    def flag(x):
        out = np.ones(T, bool)
        if x is not None:
            n = min(len(x), T)
            out[:n] = np.asarray(x[:n], bool)
        return out

    vis = flag(o.vis_ok) if o.vis_ok is not None else None
    imu = flag(o.imu_ok) if o.imu_ok is not None else None
    both = vis is not None and imu is not None
    return {"gt": gt_ok, "own": own, "fair": fair, "imu_alone": (~vis & imu) if both else np.zeros(T, bool),
            "vision_alone": (vis & ~imu) if both else np.zeros(T, bool)}


def _mean_over(errs: dict, masks: dict, which) -> dict:
    """``{"frames", "mean", "per_sequence"}`` of the per-frame errors ``errs[key] (T,)`` mm over the
    frames ``which(masks[key])`` (a sequence without such frames: left out of per_sequence)."""
    per, s, n = {}, 0.0, 0
    for key, e in errs.items():
        m = which(masks[key])
        if m.any():
            per[key] = float(e[m].mean())
            s += float(e[m].sum())
            n += int(m.sum())
    return {"frames": n, "mean": s / n if n else None, "per_sequence": per}


def summarize(outputs: list[SequenceOutput]) -> dict:
    """The JSON document of :mod:`totalcap.estimator.evaluate` from per-sequence outputs.

    Every row is averaged over the same frames (:func:`frame_masks` ``fair``): ``mean`` (frame-
    weighted), ``per_sequence`` and ``frames``. Beside them, per row: ``coverage`` (``overall`` and
    ``per_sequence``: the share of the ground-truth frames where the row had its own estimate),
    ``own`` (``mean``, ``frames`` over those frames), and for the rows fed by the IMUs ``fallback``
    (``frames``, ``mean``, ``per_sequence`` over the frames without a trustworthy visual estimate, where
    their root, and the fused rows, come from the IMUs alone); the fused rows also get
    ``fallback_vision`` (the frames on vision alone, every IMU sample lost)."""
    doc: dict = {}
    masks = {o.key: frame_masks(o) for o in outputs if o.gt is not None}
    for mkey, (joints, rel) in METRICS.items():
        jidx = [TC_JOINTS.index(j) for j in joints]
        table = {}
        for row in table_rows(r for o in outputs for r, v in o.rows.items() if v is not None):
            errs = {}
            for o in outputs:
                pred = o.rows.get(row)
                if pred is None or o.gt is None:
                    continue
                T = min(len(pred), len(o.gt))
                e = np.full(len(o.gt), np.nan)
                e[:T] = (joint_errors(pred[:T], o.gt[:T], root_relative=rel)[:, jidx] * 1000.0).mean(1)
                errs[o.key] = e
            table[row] = _row_summary(row, errs, masks) if errs else None
        doc[mkey] = table
    doc["frames"] = int(sum(len(o.gt) for o in outputs if o.gt is not None))
    doc["fair_frames"] = int(sum(int(m["fair"].sum()) for m in masks.values()))
    doc["joints"] = list(TC_JOINTS)
    doc["joints16"] = list(TC_JOINTS16)
    doc["sequences"] = {o.key: o.info for o in outputs}
    return doc


def _row_summary(row: str, errs: dict, masks: dict) -> dict:
    """One row's entry of :func:`summarize` from its per-frame errors ``errs[key] (T,)`` mm."""
    fair = _mean_over(errs, masks, lambda m: m["fair"] & m["own"][row])     # a row without any estimate: none
    per = {k: fair["per_sequence"].get(k) for k in errs}
    own = _mean_over(errs, masks, lambda m: m["own"][row])
    cov = {k: (float(masks[k]["own"][row].sum() / masks[k]["gt"].sum()) if masks[k]["gt"].any() else None)
           for k in errs}
    n_gt = sum(int(masks[k]["gt"].sum()) for k in errs)
    out = {"mean": fair["mean"], "per_sequence": per, "frames": fair["frames"],
           "coverage": {"overall": own["frames"] / n_gt if n_gt else None, "per_sequence": cov},
           "own": {"mean": own["mean"], "frames": own["frames"]}}
    if row not in VISUAL_ROWS:
        out["fallback"] = _mean_over(errs, masks, lambda m: m["own"][row] & m["imu_alone"])
    if row in FUSED_ROWS:
        out["fallback_vision"] = _mean_over(errs, masks, lambda m: m["own"][row] & m["vision_alone"])
    return out


def _configured(model, calibration: str | None, floor_contact: bool | None, views: int | None, log):
    """The model (loaded when a name or folder) with :func:`evaluate`'s overrides of its config."""
    if not isinstance(model, TotalCaptureModel):
        model = TotalCaptureModel.load(model)
    from dataclasses import replace

    if calibration is not None and calibration != model.config.calibration:
        if calibration not in ("files", "pose", "auto"):
            raise UserError(f"--calibration must be files, pose or auto, got {calibration!r}")
        model = replace(model, config=replace(model.config, calibration=calibration))
    if floor_contact is not None and floor_contact != model.config.floor_contact:
        model = replace(model, config=replace(model.config, floor_contact=bool(floor_contact)))
    if views is not None and views != model.config.cnn_views:
        from totalcap.estimator.volumetric import VIEWS

        if views not in VIEWS:
            raise UserError(f"--views must be one of {', '.join(map(str, VIEWS))}, got {views}")
        trained = model.meta.get("training", {}).get("estimator", {}).get("cnn_views", 1)
        if views != trained and log:
            log(f"note: the CNN's answers are averaged over {views} views, but this model's LSTMs and fusion were "
                f"trained on {trained}-view estimates (the PVH row is exact; retrain the later stages with "
                f"`totalcap train --cnn-from MODEL` and estimator.cnn_views = {views} for the others)")
        model = replace(model, config=replace(model.config, cnn_views=int(views)))
    return model


def evaluate(root, model: TotalCaptureModel | str = "bundled", *, cameras=None, split: str = "test",
             subjects=None, align: str = "auto", floor_contact: bool | None = None, views: int | None = None,
             progress: bool = False, log=print, calibration: str | None = None,
             gt_ori_convention: str = "auto") -> dict:
    """Run the model on the split of ``root`` (one dataset root or a list of them) and return the
    JSON document (see the module docstring).

    ``cameras``: the cameras used, ``'1,3,5,7'`` or ``'cam1,cam3'`` (None: all), or a function of a
    sequence's cameras (:class:`~totalcap.sim.core.camera.Camera` list) returning the names to use,
    for datasets whose sequences have rigs of their own. Streams are cleaned and aligned on loading
    (:func:`totalcap.sim.preprocess.streams.load_clean_sequence`): ``align='auto'`` measures the IMU
    lag against the ground truth,
    ``'start'`` / ``'end'`` align the first / last frames. What was found per sequence is
    logged and stored under ``sequences[key]['streams']``. ``floor_contact`` overrides the model's
    ``EstimatorConfig.floor_contact`` (None: keep it). ``calibration`` overrides the inertial
    branch's calibration source (``'files'``, ``'pose'``, ``'auto'``; see
    :func:`totalcap.estimator.inertial.estimate_sequence`; None: the model's).
    ``gt_ori_convention``: the bone frames of ``gt_skel_gbl_ori.txt`` (``'auto'``: detected, see
    :func:`totalcap.sim.formats.totalcapture.load_sequence`).
    """
    from totalcap.sim.preprocess.streams import load_clean_sequence

    from totalcap.estimator.pvh import PVHCache

    model = _configured(model, calibration, floor_contact, views, log)
    roots = [root] if isinstance(root, (str, Path)) else list(root)
    outputs = []
    for r in roots:
        for ref in select_sequences(r, split, subjects):
            seq = load_clean_sequence(r, ref.subject, ref.seq, align=align, gt_ori_convention=gt_ori_convention)
            cams = _sequence_cameras(seq, cameras)
            cache = PVHCache(Path(r) / ".pvh_cache")
            out, *refused = run_with_fallback(
                lambda m, s: run_sequence(m, s, cameras=cams, cache=cache, progress=progress), model, seq)
            for why in filter(None, refused):
                out.info.setdefault("refused", []).append(why)
                if log:
                    log(f"{out.key}: {why}")
            if any(o.key == out.key for o in outputs):
                out.key = f"{Path(r).name}:{out.key}"
            if cams:
                out.info["cameras"] = cams
            if seq.streams is not None:
                out.info["streams"] = seq.streams.to_dict()
                issues = seq.streams.issues()
                if issues and log:
                    log(f"{out.key}: {seq.streams.summary()}")
            _flag_heading(out, log)
            missing = [k for k, v in out.rows.items() if v is None]
            if missing and log:
                log(f"{out.key}: unavailable here: {', '.join(missing)}")
            outputs.append(out)
    doc = summarize(outputs)
    mods = _modalities(roots)
    if mods:
        doc["modalities"] = mods
    doc["model"] = str(model.meta.get("name", "")) or None
    doc["floor_contact"] = bool(model.config.floor_contact)
    doc["cnn_views"] = int(model.config.cnn_views)
    return doc


def _modalities(roots) -> dict:
    """Root -> which modality is real and which simulated, for the roots whose manifest says so
    (``modalities``, as ``totalcap replay`` writes it); other roots are left out."""
    from totalcap.sim.formats.totalcapture import read_manifest

    out = {}
    for r in roots:
        mods = (read_manifest(r) or {}).get("modalities")
        if isinstance(mods, dict):
            out[str(r)] = {str(k): str(v) for k, v in mods.items()}
    return out


def _flag_heading(out: SequenceOutput, log) -> None:
    """Flag the inertial rows of a sequence whose IMU heading nothing observed (``info['flags']``)."""
    imu = out.info.get("imu") or {}
    if imu.get("calib_heading_observable") is not False:
        return
    rows = [r for r in IMU_ROWS if out.rows.get(r) is not None]
    out.info["flags"] = {r: "IMU heading not observable: assumed" for r in rows}
    if log:
        log(f"{out.key}: the IMU heading is not observable ({imu.get('calib_heading_unobservable', 'no motion')}); "
            f"rows {', '.join(rows)} rest on an assumed heading (flagged)")


def print_report(doc: dict, out=print) -> None:
    for root, mods in (doc.get("modalities") or {}).items():
        kinds = {v: [k for k, w in mods.items() if w == v] for v in ("real", "simulated")}
        out(f"{root}: " + "; ".join(f"{v}: {', '.join(ks)}" for v, ks in kinds.items() if ks))
    out("MPJPE (mm), 21 joints, absolute:")
    out(format_table(doc["mpjpe_mm"]))
    out("")
    out("MPJPE (mm), 21 joints, root-relative:")
    out(format_table(doc["mpjpe_rel_mm"]))
    out(f"\n{doc['frames']} frames; the 16-joint subset is in the JSON (mpjpe16_mm).")
    for line in _coverage_lines(doc):
        out(line)
    flagged = {k: sorted(v["flags"]) for k, v in doc.get("sequences", {}).items() if v.get("flags")}
    for k, rows in flagged.items():
        out(f"flagged: {k}: {', '.join(rows)} (the IMU heading was not observable: assumed)")


def _coverage_lines(doc: dict) -> list[str]:
    """The report's coverage and fallback lines (absolute MPJPE, 21 joints)."""
    from totalcap.estimator.metrics import ROW_TITLES

    table = doc.get("mpjpe_mm") or {}
    rows = [(r, v) for r, v in table.items() if v and "coverage" in v]
    if not rows:
        return []
    fair = doc.get("fair_frames", rows[0][1]["frames"])
    cov = ", ".join(f"{ROW_TITLES.get(r, r)} {100 * v['coverage']['overall']:.0f} %" for r, v in rows
                    if v["coverage"]["overall"] is not None)
    lines = [f"every row over the same {fair} frames; coverage (frames with the row's own estimate): {cov}"]
    fb = [(r, v["fallback"]) for r, v in rows if v.get("fallback") and v["fallback"]["frames"]]
    if fb:
        n = max(f["frames"] for _, f in fb)
        lines.append(f"without vision (IMUs alone, {n} frames), absolute: "
                     + ", ".join(f"{ROW_TITLES.get(r, r)} {f['mean']:.1f}" for r, f in fb) + " mm")
    fv = [(r, v["fallback_vision"]) for r, v in rows if v.get("fallback_vision") and v["fallback_vision"]["frames"]]
    if fv:
        lines.append(f"without IMUs (vision alone, {max(f['frames'] for _, f in fv)} frames), absolute: "
                     + ", ".join(f"{ROW_TITLES.get(r, r)} {f['mean']:.1f}" for r, f in fv) + " mm")
    return lines


__all__ = ["evaluate", "summarize", "frame_masks", "print_report", "select_sequences", "parse_cameras", "save_json"]
