"""Benchmark the visual branch per frame on this CPU: PVH (30^3) + 3D CNN.

    python benchmarks/bench_pvh_cnn.py [--threads 1] [--n 30] [--cams 8] [--model ckpt.pt|MODEL_DIR|bundled]
                                       [--views V]

Mattes: the default rig's silhouettes of a T-posed default skeleton drawn as discs
(content does not change the cost). Prints frames/s of
  * the bare CNN forward at batch 1 (the baseline, same process; one view),
  * the PVH alone at batch 1,
  * the streaming estimator (``VisualEstimator.step``: windowed placement hull + PVH + CNN),
  * ``VisualEstimator.estimate`` at batch 64 (whole-region placement + PVH + CNN),
and the ratio of each to the baseline; the estimator averages ``--views`` symmetric views of each
volume (default: a whole model's ``EstimatorConfig.cnn_views``, else 1); median and minimum per-call wall time (on a
shared machine the minimum estimates a free core's speed).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from totalcap.estimator import pvh as P  # noqa: E402
from totalcap.estimator.volumetric import VisualEstimator, VolumetricPoseNet, load_model  # noqa: E402


def person_mattes(cams, center=(0.3, -0.2, 0.0)) -> np.ndarray:
    import cv2

    from totalcap.sim.core.skeleton import forward_kinematics
    from totalcap.sim.core.topology import default_skeleton

    sk = default_skeleton(1.75)
    J = sk.num_joints
    pos, _ = forward_kinematics(sk, sk.offsets[0][None] + np.asarray(center), np.tile([1.0, 0, 0, 0], (1, J, 1)))
    pos = pos[0]
    out = []
    for c in cams:
        img = np.zeros((c.height, c.width), np.uint8)
        uv, z = c.project(pos)
        for (u, v), d in zip(uv, z):
            cv2.circle(img, (int(round(u)), int(round(v))), max(1, int(round(c.fx * 0.09 / d))), 255, -1)
        out.append(img)
    return np.stack(out)


def timeit(fn, repeat: int, warmup: int = 3) -> tuple[float, float]:
    """(median, minimum) wall seconds per call. On a shared machine the minimum is the
    better estimate of the cost on a free core (calls that were not preempted)."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.min(ts))


def _model_file(p: str) -> str:
    return os.path.join(p, "model.pt") if os.path.isdir(p) else p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--cams", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=50)
    ap.add_argument("--model", help="a CNN checkpoint, a model directory / model.pt, or 'bundled' (default: "
                                    "an untrained net of the default architecture)")
    ap.add_argument("--views", type=int, help="symmetric views averaged per volume (1, 2, 4, 8)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from totalcap.sim.studio.rig import default_rig

    cams = default_rig(480, 270)[:args.cams]
    views = 1
    if not args.model:
        model = VolumetricPoseNet(args.n).eval()
    elif args.model == "bundled" or "cnn" in torch.load(_model_file(args.model), map_location="cpu", weights_only=True):
        from totalcap.estimator.model import TotalCaptureModel

        whole = TotalCaptureModel.load(args.model)
        model, views = whole.cnn.eval(), whole.config.cnn_views
    else:
        model = load_model(args.model)
    views = args.views or views
    n = model.config["n"]
    m = torch.from_numpy(person_mattes(cams))
    est = VisualEstimator(model, cams, views=views)
    est.step(m)  # set up (camera tensors, capture region) and place the first grid
    grid = est.last_grid
    arr = est._arr
    vol = P.pvh(m[None], arr, grid)
    with torch.no_grad():
        t_cnn = timeit(lambda: model(vol), args.repeat)
    t_pvh = timeit(lambda: P.pvh(m[None], arr, grid), args.repeat)
    t_step = timeit(lambda: est.step(m), args.repeat)
    mb = m[None].expand(64, -1, -1, -1).contiguous()
    t_b64 = tuple(x / 64 for x in timeit(lambda: est.estimate(mb), max(3, args.repeat // 10), warmup=1))
    occ = int((vol >= 0.5).sum())
    print(f"visual branch, {len(cams)} cameras {cams[0].width}x{cams[0].height}, grid {n}^3 of "
          f"{grid.size[0]:.2f} m, {views} view(s), {torch.get_num_threads()} thread(s), {occ} occupied voxels")
    if hasattr(os, "getloadavg"):
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (wall times suffer when loaded)")
    print(f"{'stage (ms and frames/s per frame)':44s} {'median':>8s} {'fps':>6s} {'min':>7s} {'fps':>6s} "
          f"{'x baseline (min)':>16s}")
    for name, (w, c) in (("CNN forward, batch 1 (baseline)", t_cnn), ("PVH alone, batch 1", t_pvh),
                         ("step(): placement + PVH + CNN, batch 1", t_step),
                         ("estimate(): placement + PVH + CNN, batch 64", t_b64)):
        print(f"{name:44s} {w * 1000:8.2f} {1 / w:6.1f} {c * 1000:7.2f} {1 / c:6.1f} {c / t_cnn[1]:16.2f}")
    fps = 1 / t_step[1]
    print(f"target >= 60 frames/s at batch 1 (best case): {'met' if fps >= 60 else 'NOT met'} ({fps:.0f} frames/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
