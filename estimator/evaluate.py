"""Evaluation: the paper's table over a dataset's test split (or every sequence).

MPJPE in mm, absolute, no alignment, over the 21 Vicon joints (``mpjpe_mm``), the
16-joint subset (``mpjpe16_mm``) and root-relative (``mpjpe_rel_mm``); per sequence
and the frame-weighted mean. Rows a dataset cannot give (no mattes, no IMU files)
are ``null`` in the JSON and "n/a" in the table, never a crash.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from totalcap.sim.core.errors import UserError
from totalcap.sim.core.topology import TC_JOINTS, TC_JOINTS16, TEST_SEQUENCES

from totalcap.estimator.metrics import ROWS, format_table, joint_errors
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


def summarize(outputs: list[SequenceOutput]) -> dict:
    """The JSON document of :mod:`totalcap.estimator.evaluate` from per-sequence outputs."""
    doc: dict = {}
    total_frames = 0
    for mkey, (joints, rel) in METRICS.items():
        jidx = [TC_JOINTS.index(j) for j in joints]
        table = {}
        for row in ROWS:
            per, s, n = {}, 0.0, 0
            available = False
            for o in outputs:
                pred = o.rows.get(row)
                if pred is None or o.gt is None:
                    continue
                available = True
                T = min(len(pred), len(o.gt))
                e = joint_errors(pred[:T], o.gt[:T], root_relative=rel)[:, jidx] * 1000.0
                ok = np.isfinite(e).all(axis=1) & np.isfinite(o.gt[:T]).all(axis=(1, 2))
                per[o.key] = float(e[ok].mean()) if ok.any() else None
                s += float(e[ok].sum()) / len(jidx)
                n += int(ok.sum())
            table[row] = {"mean": s / n if n else None, "per_sequence": per, "frames": n} if available else None
        doc[mkey] = table
    for o in outputs:
        if o.gt is not None:
            total_frames += len(o.gt)
    doc["frames"] = total_frames
    doc["joints"] = list(TC_JOINTS)
    doc["joints16"] = list(TC_JOINTS16)
    doc["sequences"] = {o.key: o.info for o in outputs}
    return doc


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


def evaluate(root, model: TotalCaptureModel | str = "bundled", *, cameras: str | None = None, split: str = "test",
             subjects=None, align: str = "auto", floor_contact: bool | None = None, views: int | None = None,
             progress: bool = False, log=print, calibration: str | None = None,
             gt_ori_convention: str = "auto") -> dict:
    """Run the model on the split of ``root`` (one dataset root or a list of them) and return the
    JSON document (see the module docstring).

    Streams are cleaned and aligned on loading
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
            names = [c.name for c in (seq.cameras or [])]
            cams = parse_cameras(cameras, names) if seq.cameras else None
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


IMU_ROWS = ("imu", "imu_tsp", "fused_mean", "fused_dl")
"""The rows that rest on the inertial branch's calibration."""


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
    flagged = {k: sorted(v["flags"]) for k, v in doc.get("sequences", {}).items() if v.get("flags")}
    for k, rows in flagged.items():
        out(f"flagged: {k}: {', '.join(rows)} (the IMU heading was not observable: assumed)")


__all__ = ["evaluate", "summarize", "print_report", "select_sequences", "parse_cameras", "save_json"]
