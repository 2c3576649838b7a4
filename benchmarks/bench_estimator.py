"""Benchmark the whole estimator live, per frame at batch 1 on this CPU.

    python benchmarks/bench_estimator.py [--threads 1] [--frames 120] [--repeat 2] [--cams 8]
                                         [--model MODEL_DIR|bundled] [--views V]

PVH (subject-centred 30^3 grid placed by the windowed coarse hull) + 3D CNN + IMU forward
kinematics + both TSP LSTMs + the fusion layer, i.e. :meth:`totalcap.estimator.streaming.LiveEstimator.step`,
at the default model sizes (``TrainingConfig`` defaults: CNN width 16 / hidden 512 on 30^3, TSP
hidden 256 x 2 layers, fusion hidden 256) with random weights (the cost does not depend on them),
or a trained model's sizes with ``--model`` (``bundled``: the shipped model, smaller than the
defaults).

Input: the default humanoid walking (``totalcap.sim.studio.motions.walking``), rendered by
``totalcap.sim.studio.render.SilhouetteRenderer`` into the 8 cameras of ``totalcap.sim.studio.rig.default_rig()`` at 480x270,
and its 13 clean IMU orientations (``totalcap.sim.studio.imu.ImuSimulator``, preset 'none') with the simulator's
calibration; the frames are rendered once, then streamed (cycled) through the estimator.

Printed per stage: median ms/frame and frames/s of the wall clock and of this process's CPU time,
and the fastest frame's wall time (the machine may be shared: CPU time and the fastest frames are
what one idle core would take; the median wall clock includes waiting for a core), and the ratio
to the baseline measured in the same process, the bare CNN forward (``VolumetricPoseNet``, not the
inference copy the live estimator runs). Use ``--threads 1`` on a loaded machine: torch's worker
threads spin while waiting for a core and cost many times the work.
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


def capture(frames: int, cams, seed: int = 0):
    """``frames`` of ``(mattes (C, H, W) uint8, imu quat (13, 4))``, the calibration ``(q_ref, q_ib)``
    in the internal convention, the subject's skeleton and the ground-truth joints ``(T, 21, 3)``."""
    import mujoco

    from totalcap.estimator.inertial import calibration_from_vicon
    from totalcap.sim.studio.humanoid import BodyShape, compile_humanoid
    from totalcap.sim.studio.imu import ImuSimulator
    from totalcap.sim.studio.motions import walking
    from totalcap.sim.studio.playback import iter_playback
    from totalcap.sim.studio.render import SilhouetteRenderer
    from totalcap.sim.core.topology import TC_JOINTS

    hum = compile_humanoid(BodyShape())
    rng = np.random.default_rng(seed)
    hold = 1.0                                            # the T-pose calibration hold, then walking
    mot = walking(hum.skeleton, rng, seconds=hold + frames / 60.0 + 0.1, hold=hold)
    imu = ImuSimulator(hum, "none", rng)
    out, gt = [], []
    start = int(hold * 60)
    with SilhouetteRenderer(hum.model, cams, hum.body_geom_ids) as ren:
        for i, data in iter_playback(hum, mot):
            fr = imu.step(data)
            if i < start:
                continue
            if len(out) == frames:
                break
            out.append((ren.render(data), fr.quat.copy()))
            gt.append([data.xpos[hum.body_ids[j]].copy() for j in TC_JOINTS])
    q_ref, q_ib = calibration_from_vicon(*imu.calibration())
    return out, (q_ref, q_ib), hum.skeleton, np.array(gt)


def timed(fn, items, repeat: int, warmup: int = 5):
    """Per call of ``fn(item)`` over ``items`` cycled ``repeat`` times: (median wall s, median CPU s,
    minimum wall s). On a shared machine the CPU time and the minimum wall time (calls that were
    not preempted) estimate a free core; the median wall time is what this machine gave."""
    for it in items[:warmup]:
        fn(it)
    wall, cpu = [], []
    for _ in range(repeat):
        for it in items:
            w0, c0 = time.perf_counter(), time.process_time()
            fn(it)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu)), float(np.min(wall))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    ap.add_argument("--frames", type=int, default=120, help="frames rendered and streamed")
    ap.add_argument("--repeat", type=int, default=2, help="passes over the frames per stage")
    ap.add_argument("--cams", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", metavar="MODEL_DIR|bundled", help="time this model (default: random weights at "
                                                                 "the TrainingConfig default sizes)")
    ap.add_argument("--views", type=int, help="symmetric CNN views averaged (EstimatorConfig.cnn_views; default: "
                                              "its default)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    from totalcap.estimator import pvh as P
    from totalcap.estimator.fusion import FusionConfig, FusionLayer, apply_fusion, fuse_mean
    from totalcap.estimator.model import TotalCaptureModel
    from totalcap.estimator.streaming import LiveEstimator
    from totalcap.estimator.temporal import TSP, TSPConfig, StreamingTSP
    from totalcap.estimator.train import TrainingConfig
    from totalcap.estimator.volumetric import VolumetricPoseNet
    from totalcap.sim.studio.rig import default_rig

    cfg = TrainingConfig()
    ec = cfg.estimator
    if args.views:
        from dataclasses import replace

        ec = replace(ec, cnn_views=args.views)
    torch.manual_seed(args.seed)
    if args.model:
        from dataclasses import replace

        model = TotalCaptureModel.load(args.model)
        model = replace(model, config=replace(model.config, cnn_views=ec.cnn_views if args.views else
                                               model.config.cnn_views))
        ec = model.config
        cfg = replace(cfg, cnn_width=model.cnn.config["width"], cnn_hidden=model.cnn.config["hidden"],
                      tsp_hidden=model.tsp_vis.cfg.hidden, tsp_layers=model.tsp_vis.cfg.layers,
                      fusion_hidden=model.fusion.cfg.hidden)
    else:
        model = TotalCaptureModel(
            VolumetricPoseNet(ec.grid_n, 21, cfg.cnn_width, cfg.cnn_hidden, cfg.cnn_head).eval(),
            TSP(TSPConfig(window=cfg.tsp_window, hidden=cfg.tsp_hidden, layers=cfg.tsp_layers)).eval(),
            TSP(TSPConfig(window=cfg.tsp_window, hidden=cfg.tsp_hidden, layers=cfg.tsp_layers)).eval(),
            FusionLayer(FusionConfig(hidden=cfg.fusion_hidden)).eval(), ec)
    cams = default_rig(480, 270)[:args.cams]
    t0 = time.perf_counter()
    frames, (q_ref, q_ib), skel, gt = capture(args.frames, cams, args.seed)
    t_render = time.perf_counter() - t0
    posture = np.tile([1.0, 0.0, 0.0, 0.0], (skel.num_joints, 1))   # the subject's bone posture: its cost, not its values
    live = LiveEstimator(model, cams, skel, q_ref, q_ib, posture=posture)
    vis = live.visual
    mattes = [torch.from_numpy(m) for m, _ in frames]

    # the estimator as a whole (fresh state: the first frame places the grid over the whole region)
    live.reset()
    res = [live.step(m, q) for m, (_, q) in zip(mattes, frames)]
    imu = np.stack([r.rows["imu"] for r in res])
    imu_err = np.nanmean(np.linalg.norm((imu - imu[:, :1]) - (gt - gt[:, :1]), axis=-1)) * 1000
    items = list(zip(mattes, [q for _, q in frames]))
    t_all = timed(lambda it: live.step(*it), items, args.repeat)

    # stages, each on realistic inputs
    grids = [r.grid for r in res]
    arr = vis._arr
    vols = [P.pvh(m[None], arr, g, vis.cfg) for m, g in zip(mattes, grids)]
    with torch.inference_mode():
        t_cnn = timed(lambda v: model.cnn(v), vols, args.repeat)
        t_pvh = timed(lambda mg: P.pvh(mg[0][None], arr, mg[1], vis.cfg), list(zip(mattes, grids)), args.repeat)
        vis.last_center = None
        t_vis = timed(lambda m: vis.step(m), mattes, args.repeat)
        live.reset()
        t_imu = timed(lambda q: live._imu_joints(q, None, np.zeros(3)), [q for _, q in frames], args.repeat)
        poses = [r.rows["pvh"] for r in res]
        tsp = StreamingTSP(model.tsp_vis)
        t_tsp = timed(tsp.push, poses, args.repeat)
        one = np.array([True])
        t_fus = timed(lambda p: (fuse_mean(p[None], p[None], one, one),
                                 apply_fusion(model.fusion, p[None], p[None], one, one)), poses, args.repeat)
    occ = int((vols[0] >= 0.5).sum())
    print(f"whole estimator live, batch 1: {len(cams)} cameras {cams[0].width}x{cams[0].height}, grid "
          f"{ec.grid_n}^3 of {ec.grid_size} m, CNN width {cfg.cnn_width} hidden {cfg.cnn_hidden}, "
          f"{ec.cnn_views} view(s), TSP "
          f"{cfg.tsp_hidden}x{cfg.tsp_layers}, fusion {cfg.fusion_hidden}; {torch.get_num_threads()} torch "
          f"thread(s), {len(frames)} walking frames ({t_render:.0f} s to render), {occ} occupied voxels in frame 0")
    print(f"sanity: IMU row vs ground truth, root-relative: {imu_err:.1f} mm (clean IMUs; the root is an "
          "untrained CNN's)")
    if hasattr(os, "getloadavg"):
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (the wall clock suffers when loaded)")
    print(f"{'stage (per frame, medians)':46s} {'wall ms':>8s} {'fps':>7s} {'cpu ms':>8s} {'fps':>7s} "
          f"{'min wall':>8s} {'x CNN (cpu)':>11s}")
    for name, (w, c, lo) in (("CNN forward (baseline)", t_cnn), ("PVH 30^3 alone", t_pvh),
                             ("visual step: placement + PVH + CNN", t_vis), ("IMU FK (one sample)", t_imu),
                             ("one TSP LSTM push", t_tsp), ("fusion (mean + DL)", t_fus),
                             ("WHOLE ESTIMATOR  LiveEstimator.step", t_all)):
        print(f"{name:46s} {w * 1e3:8.2f} {1 / w:7.1f} {c * 1e3:8.2f} {1 / c:7.1f} {lo * 1e3:8.2f} "
              f"{c / t_cnn[1]:11.2f}")
    w, c, lo = t_all
    print(f"target >= 60 frames/s: {'met' if 1 / c >= 60 else 'NOT met'} on CPU time ({1 / c:.0f} frames/s), "
          f"{'met' if 1 / lo >= 60 else 'NOT met'} on the fastest wall-clock frames ({1 / lo:.0f} frames/s), "
          f"{'met' if 1 / w >= 60 else 'NOT met'} on the median wall clock ({1 / w:.0f} frames/s, shared machine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
