"""`totalcap demo`: the main job on the embedded default.

1. Generates a short synthetic capture with the package alone: new subject shapes
   (drawn from the seed, not the training subjects), procedural motions of the test
   sequence types (walking2, freestyle3, acting3), 8 cameras (320×180) with ``default`` matte
   noise and 13 IMUs with the ``xsens`` error model.
2. Runs the bundled model (or ``--model``) and prints the paper's table.
3. Writes ``skeleton.png`` (one frame: the predicted skeleton over the ground truth
   on one camera's matte, and from the side) and ``skeleton.mp4`` (a few seconds of
   the same), and says where everything is.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from totalcap.sim.core.topology import TC_JOINTS, TC_PARENTS, TEST_SEQUENCES

BONES = [(TC_JOINTS.index(c), TC_JOINTS.index(p)) for c, p in TC_PARENTS.items() if p is not None]
GT_COLOR = (80, 200, 80)      # BGR green
PRED_COLOR = (60, 60, 235)    # BGR red


def _draw_skeleton(img, uv, color, thickness=2):
    import cv2

    for a, b in BONES:
        pa, pb = uv[a], uv[b]
        if np.all(np.isfinite(pa)) and np.all(np.isfinite(pb)):
            cv2.line(img, tuple(int(round(x)) for x in pa), tuple(int(round(x)) for x in pb), color, thickness,
                     cv2.LINE_AA)
    for p in uv:
        if np.all(np.isfinite(p)):
            cv2.circle(img, tuple(int(round(x)) for x in p), thickness + 1, color, -1, cv2.LINE_AA)


def render_frame(matte: np.ndarray, cam, gt: np.ndarray, pred: np.ndarray | None, scale: int = 2,
                 label: str = "") -> np.ndarray:
    """One picture (BGR uint8): left, the matte of ``cam`` with both skeletons projected;
    right, a side view (world Y-Z plane) of both skeletons. ``gt``, ``pred`` ``(21, 3)`` metres."""
    import cv2

    from totalcap.sim.core.camera import look_at

    H, W = matte.shape
    # crop the matte around the subject (a square twice the ground truth's projected height)
    uv = cam.project(gt)[0]
    ok = np.isfinite(uv).all(axis=1)
    if ok.any():
        lo, hi = uv[ok].min(0), uv[ok].max(0)
        half = max(0.5 * (hi[1] - lo[1]) * 1.6, 16.0)
        cx, cy = 0.5 * (lo + hi)
    else:
        half, cx, cy = H / 2, W / 2, H / 2
    half = min(half, H / 2)
    x0, y0 = cx - half * W / H, cy - half
    zoom = H / (2 * half)
    A = np.array([[zoom * scale, 0, -x0 * zoom * scale], [0, zoom * scale, -y0 * zoom * scale]])
    left = cv2.warpAffine(cv2.cvtColor(matte, cv2.COLOR_GRAY2BGR), A, (W * scale, H * scale),
                          flags=cv2.INTER_NEAREST)
    to_panel = lambda p: cam.project(p)[0] * zoom * scale - np.array([x0, y0]) * zoom * scale
    _draw_skeleton(left, to_panel(gt), GT_COLOR)
    if pred is not None:
        _draw_skeleton(left, to_panel(pred), PRED_COLOR)
    # side view: a virtual camera on the subject's left, aimed at the ground-truth pelvis
    c = gt[0]
    side = look_at("side", c + np.array([0.0, 4.0, 0.0]), c, W * scale, H * scale, f=H * scale * 1.9)
    right = np.full_like(left, 245)
    _draw_skeleton(right, side.project(gt)[0], GT_COLOR)
    if pred is not None:
        _draw_skeleton(right, side.project(pred)[0], PRED_COLOR)
    img = np.concatenate([left, right], axis=1)
    cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(img, "ground truth", (W * scale + 8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, GT_COLOR, 1, cv2.LINE_AA)
    cv2.putText(img, "Fused-DL", (W * scale + 8, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.5, PRED_COLOR, 1, cv2.LINE_AA)
    return img


def write_media(seq, pred: np.ndarray, out_dir: Path, cam_name: str = "cam1", seconds: float = 4.0,
                row: str = "Fused-DL") -> tuple[Path, Path]:
    """``skeleton.png`` (the middle frame) and ``skeleton.mp4`` (``seconds`` from the start) in ``out_dir``."""
    import cv2

    from totalcap.sim.core.errors import atomic_path
    from totalcap.sim.formats.totalcapture import iter_mattes

    cam = next(c for c in seq.cameras if c.name == cam_name)
    gt = np.asarray(seq.gt_pos, float)
    T = min(len(gt), len(pred))
    n_vid = min(T, int(seconds * seq.fps))
    mid = T // 2
    png = out_dir / "skeleton.png"
    mp4 = out_dir / "skeleton.mp4"
    writer = None
    with atomic_path(mp4, suffix=".mp4") as tmp:
        for i, m in enumerate(iter_mattes(seq, cams=[cam_name])):
            if i >= max(n_vid, mid + 1):
                break
            p = pred[i] if np.all(np.isfinite(pred[i])) else None
            img = render_frame(m[0], cam, gt[i], p, label=f"{seq.subject}/{seq.seq} {cam_name} frame {i}")
            if i < n_vid:
                if writer is None:
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(seq.fps),
                                             (img.shape[1], img.shape[0]))
                writer.write(img)
            if i == mid:
                with atomic_path(png, suffix=".png") as tp:
                    cv2.imwrite(str(tp), img)
        if writer is not None:
            writer.release()
    return png, mp4


def run_demo(out: str | Path = "totalcap_demo", model: str = "bundled", seed: int = 2026, subjects: int = 2,
             seconds: float = 5.0, workers: int = 2, resolution=(320, 180), log=print) -> dict:
    """Generate, estimate, report; returns the evaluation document."""
    from totalcap.sim.studio.generate import GenerateConfig, generate

    from totalcap.estimator.evaluate import evaluate, print_report, save_json
    from totalcap.estimator.model import TotalCaptureModel

    t0 = time.perf_counter()
    out = Path(out)
    data = out / "data"
    mdl = TotalCaptureModel.load(model)
    log(f"[1/3] generating a synthetic capture: {subjects} new subjects × {', '.join(TEST_SEQUENCES)}, "
        f"{seconds:.0f} s each, 8 cameras, 13 IMUs -> {data}")
    cfg = GenerateConfig(motions=("procedural",), out=str(data), subjects=subjects, seed=seed, seconds=seconds,
                         resolution=tuple(resolution), imu_noise="xsens", matte_noise="default",
                         sequences=TEST_SEQUENCES, first_subject=4)
    generate(cfg, progress=True, workers=workers)
    log(f"[2/3] running the model ({'bundled' if model == 'bundled' else model}) on {data}")
    doc = evaluate(data, mdl, split="test", log=None)
    print_report(doc, log)
    save_json(out / "results.json", doc)
    log("[3/3] drawing the skeletons")
    from totalcap.sim.formats.totalcapture import discover, load_sequence

    from totalcap.estimator.model import run_sequence
    from totalcap.estimator.pvh import PVHCache

    ref = next(r for r in discover(data) if r.seq.lower().startswith("walking"))
    seq = load_sequence(data, ref.subject, ref.seq)
    res = run_sequence(mdl, seq, cache=PVHCache(data / ".pvh_cache"))
    pred = res.rows["fused_dl"] if res.rows["fused_dl"] is not None else res.rows["pvh"]
    png, mp4 = write_media(seq, pred, out)
    log(f"\ndone in {time.perf_counter() - t0:.0f} s. Outputs in {out}/:")
    log(f"  results.json   the table above as JSON")
    log(f"  skeleton.png   predicted (red) over ground-truth (green) skeleton, {seq.subject}/{seq.seq}")
    log(f"  skeleton.mp4   the same as a short video")
    log(f"  data/          the synthetic capture (TotalCapture layout: mattes, IMUs, ground truth)")
    return doc
