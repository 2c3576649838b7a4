"""The fusion when the subject leaves the rig's views: MPJPE over the frames without vision.

    python scripts/out_of_view.py --work DIR | --data DIR [--model bundled] [--body mesh|capsules] [--json OUT.json]

1. **Test set** (``DIR/motions``, ``DIR/data``; resumable, what exists is kept): three 20 s procedural
   walks drawn over large discs (:func:`totalcap.sim.studio.motions.walking.walking`, ``area_radius``
   4–4.5 m, :data:`WALKS`), written as BVH files, then ``totalcap generate --motions DIR/motions
   --subjects 1 --first-subject 4 --resolution 320x180 --imu-noise xsens --matte-noise default --seed 0``
   (S4: an unseen body; the built-in 8-camera rig). ``generate`` centres each path's bounding box,
   which keeps its extent: the walks leave the views near the ends of their paths (6.2–6.7 m the long side).
2. **Evaluation**, per sequence and over all (MPJPE mm, 21 joints, absolute and root-relative, of the
   rows ``imu``, ``fused_mean``, ``fused_dl``), over three sets of frames:

   * ``imu_only``: the frames the estimator itself ran on the IMUs alone (``info["imu_only_frames"]``
     of :func:`totalcap.estimator.model.run_sequence`, the model's own ``imu_root``);
   * ``true_out``: the frames where the TRUE body is mostly out of view (the oracle:
     :func:`totalcap.estimator.imu_root.visual_trust` on the ground-truth joints, the sequence's
     cameras, ``PVHConfig(min_views=None)``: root or half of the joints out), same run;
   * ``no_vision``: the stress case "the hull vanishes": the visual estimate removed (NaN) on the
     frames where the true body has ANY joint out of view, for ``EstimatorConfig.imu_root`` in
     ``hold`` / ``contact`` / ``auto`` (without a learned ``root_vel`` in the model, ``auto`` is
     ``contact``), the rows over those frames.

Prints a markdown table; ``--json`` writes every figure with the frame ranges. Exit status 2 with a
one-line message on a missing model or a folder without the sequences.
"""
from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

WALKS = (("walking1", 4.0, 2), ("walking2", 4.0, 5), ("walking3", 4.5, 1))
"""(name, area_radius m, seed of ``sequence_rng(seed, 'walkout')``): drawn so that each walk has
frames with the true body mostly out of the built-in rig's views (on S4: 119, 199, 208 of 1199;
:func:`main` warns when no walk has 100)."""
SECONDS = 20.0
ROWS = ("imu", "fused_mean", "fused_dl")
IMU_ROOTS = ("hold", "contact", "auto")


def make_motions(folder: Path) -> list[Path]:
    """The walks of :data:`WALKS` as BVH files in ``folder`` (an existing file is kept)."""
    from totalcap.sim.core.topology import default_skeleton
    from totalcap.sim.formats.bvh import write_bvh
    from totalcap.sim.studio.motions import sequence_rng
    from totalcap.sim.studio.motions.walking import walking

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, radius, seed in WALKS:
        p = folder / f"{name}.bvh"
        if not p.exists():
            m = walking(default_skeleton(1.75), sequence_rng(seed, "walkout"), SECONDS, area_radius=radius, name=name)
            write_bvh(p, m)
        out.append(p)
    return out


def generate_args(work: Path, body: str) -> list[str]:
    """The ``totalcap generate`` arguments that render the walks into ``work/data``."""
    args = ["generate", "--motions", str(work / "motions"), "--subjects", "1", "--first-subject", "4",
            "--resolution", "320x180", "--imu-noise", "xsens", "--matte-noise", "default", "--seed", "0",
            "--out", str(work / "data"), "--no-progress"]
    return args + (["--body", "capsules"] if body == "capsules" else [])


# ---------------------------------------------------------------------------
# The oracle and the figures
# ---------------------------------------------------------------------------
def seq_cameras(seq) -> list:
    """The sequence's cameras that have mattes (those the PVH uses)."""
    return [c for c in (seq.cameras or []) if c.name in seq.matte_paths]


def true_view(seq) -> tuple[np.ndarray, np.ndarray]:
    """``(mostly_out (T,), any_out (T,))`` of the ground-truth joints: the oracle of
    :func:`totalcap.estimator.imu_root.visual_trust` (root or half of the joints out of view / some
    joint out), with the sequence's cameras and ``PVHConfig(min_views=None)``."""
    from totalcap.estimator.imu_root import visual_trust
    from totalcap.estimator.pvh import PVHConfig

    cams = seq_cameras(seq)
    gt = np.asarray(seq.gt_pos, float)[:seq.num_frames]
    trusted, partly = visual_trust(gt, cams, PVHConfig(min_views=None).views_needed(len(cams)))
    return ~trusted, partly | ~trusted


def row_errors(out, frames: np.ndarray) -> dict:
    """``{row: {"abs_mm", "rel_mm", "frames"}}`` of :data:`ROWS` over ``frames (T,)`` bool."""
    from totalcap.estimator.metrics import mpjpe_mm

    res = {}
    for r in ROWS:
        pred = out.rows.get(r)
        if pred is None or not frames.any():
            res[r] = None
            continue
        a, n = mpjpe_mm(pred[frames], out.gt[frames])
        b, _ = mpjpe_mm(pred[frames], out.gt[frames], root_relative=True)
        res[r] = {"abs_mm": round(a, 1), "rel_mm": round(b, 1), "frames": n}
    return res


def mask_of(out, name: str) -> np.ndarray:
    """The ``imu_only`` frames of one run as a ``(T,)`` mask (from ``info["imu_only_frames"]["ranges"]``)."""
    m = np.zeros(len(out.gt), bool)
    for a, b in (out.info.get(name) or {}).get("ranges", []):
        m[a:b + 1] = True
    return m


def evaluate_sequence(model, root: Path, ref, log=print) -> dict:
    """Every figure of the module docstring for one sequence of ``root``."""
    import totalcap.estimator.model as em
    from totalcap.estimator.imu_root import frame_ranges
    from totalcap.estimator.pvh import PVHCache
    from totalcap.sim.core.errors import UserError
    from totalcap.sim.preprocess.streams import load_clean_sequence

    seq = load_clean_sequence(root, ref.subject, ref.seq, align="auto")
    if seq.gt_pos is None or not seq.matte_paths or seq.imu is None:
        raise UserError(f"{root}/{ref.subject}/{ref.seq}: needs mattes, IMUs and ground truth")
    mostly, anyout = true_view(seq)
    cache = PVHCache(root / ".pvh_cache")
    vis = em.visual_joints(model, seq, cache=cache)          # once; every run below reuses it
    drop = anyout[:len(vis)]
    doc = {"frames": int(seq.num_frames),
           "true_mostly_out": {"count": int(mostly.sum()), "ranges": frame_ranges(mostly)},
           "true_any_out": {"count": int(anyout.sum()), "ranges": frame_ranges(anyout)}}
    out = run_with_visual(model, seq, vis)
    own = mask_of(out, "imu_only_frames")
    doc["imu_only"] = {"count": int(own.sum()), "ranges": frame_ranges(own), "rows": row_errors(out, own)}
    doc["true_out"] = {"count": int(mostly.sum()), "rows": row_errors(out, mostly)}
    doc["no_vision"] = {}
    cut = np.array(vis, float, copy=True)
    cut[drop] = np.nan
    for mode in IMU_ROOTS:
        m = replace(model, config=replace(model.config, imu_root=mode))
        o = run_with_visual(m, seq, cut)
        doc["no_vision"][mode] = {"count": int(drop.sum()), "imu_only_count": int(mask_of(o, "imu_only_frames").sum()),
                                  "rows": row_errors(o, drop)}
    if log:
        log(f"{ref.subject}/{ref.seq}: {doc['frames']} frames, true body mostly out {doc['true_mostly_out']['count']}, "
            f"partly {doc['true_any_out']['count']} (longest stretch {longest(anyout)}); the estimator on the "
            f"IMUs alone {doc['imu_only']['count']}")
    return doc


def longest(mask: np.ndarray) -> int:
    """The longest run of True in ``mask (T,)``, frames."""
    from totalcap.estimator.imu_root import frame_ranges

    return max((b - a + 1 for a, b in frame_ranges(mask)), default=0)


def run_with_visual(model, seq, vis: np.ndarray):
    """:func:`totalcap.estimator.model.run_sequence` with ``vis (T, 21, 3)`` as the visual branch's
    estimate (``model.visual_joints`` replaced for this call only; NaN frames: no hull)."""
    import totalcap.estimator.model as em

    original = em.visual_joints
    em.visual_joints = lambda *a, **k: vis
    try:
        return em.run_sequence(model, seq)
    finally:
        em.visual_joints = original


def overall(per_seq: dict) -> dict:
    """Frame-weighted means over the sequences, the same structure as one sequence's sets."""
    def merge(getter):
        acc = {r: [0.0, 0.0, 0] for r in ROWS}
        for d in per_seq.values():
            rows = getter(d)["rows"]
            for r in ROWS:
                if rows.get(r):
                    n = rows[r]["frames"]
                    acc[r][0] += rows[r]["abs_mm"] * n
                    acc[r][1] += rows[r]["rel_mm"] * n
                    acc[r][2] += n
        count = sum(getter(d)["count"] for d in per_seq.values())
        return {"count": count, "rows": {r: ({"abs_mm": round(a / n, 1), "rel_mm": round(b / n, 1), "frames": n}
                                             if n else None) for r, (a, b, n) in acc.items()}}

    doc = {"imu_only": merge(lambda d: d["imu_only"]), "true_out": merge(lambda d: d["true_out"])}
    doc["no_vision"] = {m: merge(lambda d, m=m: d["no_vision"][m]) for m in IMU_ROOTS}
    return doc


SETS = (("imu_only", "the estimator on the IMUs alone"), ("true_out", "true body mostly out (same run)"))


def table(doc: dict) -> str:
    """The markdown table of :func:`main`'s document: MPJPE mm, absolute (root-relative)."""
    from totalcap.estimator.metrics import ROW_TITLES

    lines = ["| frames | sequence | n | " + " | ".join(ROW_TITLES[r] for r in ROWS) + " |",
             "|---|---|---:|" + "---:|" * len(ROWS)]

    def cells(s):
        rows = s["rows"]
        return " | ".join("n/a" if not rows.get(r) else f"{rows[r]['abs_mm']:.1f} ({rows[r]['rel_mm']:.1f})"
                          for r in ROWS)

    parts = [*doc["sequences"].items(), ("all", doc["overall"])]
    sets = list(SETS) + [(("no_vision", m), f"hull removed where any true joint is out, imu_root={m}")
                         for m in IMU_ROOTS]
    for key, title in sets:
        for name, d in parts:
            s = d[key[0]][key[1]] if isinstance(key, tuple) else d[key]
            lines.append(f"| {title} | {name} | {s['count']} | {cells(s)} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, help="working folder: motions/ and data/ are made there (resumed)")
    ap.add_argument("--data", type=Path, help="evaluate this generated dataset instead (no --work)")
    ap.add_argument("--model", default="bundled")
    ap.add_argument("--body", choices=("mesh", "capsules"), default="mesh")
    ap.add_argument("--json", type=Path, metavar="OUT.json")
    a = ap.parse_args(argv)
    from totalcap.sim.core.errors import UserError

    try:
        return _run(a)
    except UserError as e:
        print(f"out_of_view: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


def _run(a) -> int:
    import torch

    from totalcap.estimator.evaluate import select_sequences
    from totalcap.estimator.model import TotalCaptureModel, save_json
    from totalcap.sim.core.errors import UserError

    torch.set_num_threads(1)
    if (a.work is None) == (a.data is None):
        raise UserError("give --work DIR (make the test set there) or --data DIR (an existing one)")
    model = TotalCaptureModel.load(a.model)
    root = a.data
    if a.work is not None:
        if a.work.exists() and not a.work.is_dir():
            raise UserError(f"--work {a.work}: not a folder")
        from totalcap.cli import main as cli_main

        make_motions(a.work / "motions")
        rc = cli_main(generate_args(a.work, a.body))
        if rc:
            raise UserError(f"totalcap generate failed (exit status {rc})")
        root = a.work / "data"
    if not root.is_dir():
        raise UserError(f"--data {root}: no such folder")
    if model.root_vel is None:
        print("the model has no learned root velocity (root_vel): imu_root 'auto' is 'contact'")
    per = {f"{r.subject}/{r.seq}": evaluate_sequence(model, root, r) for r in select_sequences(root, "all")}
    doc = {"model": str(a.model), "data": str(root), "imu_root": model.config.imu_root,
           "has_root_vel": model.root_vel is not None, "sequences": per, "overall": overall(per)}
    if max(d["true_mostly_out"]["count"] for d in per.values()) < 100:
        print("warning: no sequence has 100 frames with the true body mostly out of view")
    print(table(doc))
    if a.json:
        save_json(a.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
