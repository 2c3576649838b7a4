"""`totalcap demo`: the main job on the embedded default.

1. Generates a short synthetic capture with the package alone: new subject shapes
   (drawn from the seed, not the training subjects), procedural motions of the test
   sequence types (walking2, freestyle3, acting3), 8 cameras (320×180) with ``default`` matte
   noise and 13 IMUs with the ``xsens`` error model.
2. Runs the bundled model (or ``--model``) and prints the paper's table.
3. Writes ``skeleton.png`` (one frame: the predicted skeleton over the ground truth
   on one camera's matte, and from the side) and ``skeleton.mp4`` (a few seconds of
   the same) from the captured motion of the walking sequences, written to ``capture/``
   (:func:`totalcap.estimator.capture.capture_dataset`, what ``totalcap capture`` writes), and says
   where everything is.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from totalcap.sim.core.topology import TEST_SEQUENCES


def write_media(seq, pred: np.ndarray, out_dir: Path, cam_name: str = "cam1", seconds: float = 4.0,
                row: str = "Fused-DL") -> tuple[Path, Path]:
    """``skeleton.png`` (the middle frame) and ``skeleton.mp4`` (``seconds`` from the start) in ``out_dir``:
    ``pred`` (red) over the ground truth (green) on ``cam_name``'s matte, and from the side
    (:func:`totalcap.cli.video.write_skeleton_video`)."""
    from totalcap.cli.video import write_skeleton_video

    cam = next(c for c in seq.cameras if c.name == cam_name)
    gt = np.asarray(seq.gt_pos, float)
    T = min(len(gt), len(pred))
    png = out_dir / "skeleton.png"
    mp4 = out_dir / "skeleton.mp4"
    write_skeleton_video(mp4, pred[:T], cam, seq.matte_paths[cam_name], fps=seq.fps, gt=gt[:T],
                         start=seq.offsets.get("video", 0), stop=int(seconds * seq.fps),
                         title=f"{seq.subject}/{seq.seq} {cam_name}", row=row, still=(T // 2, png),
                         panel_height=2 * cam.height)
    return png, mp4


def model_body(model) -> str:
    """The visible body the demo draws for ``model``: 'mesh' when the model was trained on mesh
    mattes (its ``meta['bodies']``, see :func:`totalcap.estimator.train.training_bodies`), else
    'capsules' — a model meets the silhouettes it learned (the bundled model today: capsules)."""
    return "mesh" if "mesh" in (model.meta.get("bodies") or ["capsules"]) else "capsules"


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
                         sequences=TEST_SEQUENCES, first_subject=4, body=model_body(mdl))
    generate(cfg, progress=True, workers=workers)
    log(f"[2/3] running the model ({'bundled' if model == 'bundled' else model}) on {data}")
    doc = evaluate(data, mdl, split="test", log=None)
    print_report(doc, log)
    save_json(out / "results.json", doc)
    log(f"[3/3] writing the captured motion of the walking sequences (as `totalcap capture` does) -> "
        f"{out / 'capture'}; drawing the skeletons")
    from totalcap.sim.formats import layout
    from totalcap.sim.formats.capture import read_joints_npz
    from totalcap.sim.formats.totalcapture import discover, load_sequence

    from totalcap.estimator.capture import capture_dataset

    walks = [r for r in discover(data) if r.seq.lower().startswith("walking")]
    capture_dataset(data, out / "capture", mdl, sequences=sorted({r.seq for r in walks}), log=None,
                    model_name=str(model))
    ref = walks[0]
    seq = load_sequence(data, ref.subject, ref.seq)
    rows = out / "capture" / ref.subject / ref.seq
    row = "fused_dl" if (rows / "fused_dl").is_dir() else "pvh"
    pred = read_joints_npz(rows / row / layout.CAPTURE_NPZ)["joints"]
    png, mp4 = write_media(seq, pred, out)
    log(f"\ndone in {time.perf_counter() - t0:.0f} s. Outputs in {out}/:")
    log(f"  results.json   the table above as JSON")
    log(f"  skeleton.png   predicted (red) over ground-truth (green) skeleton, {seq.subject}/{seq.seq}")
    log(f"  skeleton.mp4   the same as a short video")
    log(f"  capture/       the estimated motion of the walking sequences: S<n>/<seq>/<row>/ gt_skel_gbl_pos.txt, "
        f"gt_skel_gbl_ori.txt, skeleton.bvh, joints.npz, joints.csv; S<n>/<seq>/summary.json")
    log(f"  data/          the synthetic capture (TotalCapture layout: mattes, IMUs, ground truth)")
    return doc
