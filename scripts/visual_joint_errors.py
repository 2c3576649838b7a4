"""Per-joint error of the visual branch (PVH + CNN) on one sequence, for each number of views.

    python scripts/visual_joint_errors.py --data DIR --subject S5 --seq freestyle3 [--model bundled]
                                          [--views 1 2 8]

Prints, per views setting, the MPJPE (mm, 21 joints, absolute) and the mean error of every joint,
the worst frames (with each one's worst joint), and the hull's occupancy (0–1, the maximum over the
3×3×3 voxels around the joint) at the true wrists: a low error elsewhere with a high wrist error and
an occupied wrist voxel means the CNN, not the hull, lost the arm.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--subject", required=True)
    ap.add_argument("--seq", required=True)
    ap.add_argument("--model", default="bundled")
    ap.add_argument("--views", type=int, nargs="+", default=None)
    ap.add_argument("--worst", type=int, default=10, help="how many of the worst frames to list")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)

    from totalcap.estimator.model import TotalCaptureModel
    from totalcap.estimator.pvh import Grid, PVHCache, PVHConfig
    from totalcap.estimator.volumetric import predict, sequence_volumes
    from totalcap.sim.preprocess.streams import load_clean_sequence
    from totalcap.sim.core.topology import TC_JOINTS

    m = TotalCaptureModel.load(a.model)
    c = m.config
    seq = load_clean_sequence(a.data, a.subject, a.seq, align="auto")
    if seq.gt_pos is None or not seq.matte_paths:
        print(f"{a.data}/{a.subject}/{a.seq}: needs mattes and ground truth", file=sys.stderr)
        return 2
    vols, centers = sequence_volumes(seq, n=c.grid_n, size=c.grid_size, cfg=PVHConfig(min_views=c.min_views,
                                     drop_worst=c.drop_worst), cache=PVHCache(Path(a.data) / ".pvh_cache"))
    T = min(len(vols), seq.num_frames)
    gt = np.asarray(seq.gt_pos, float)[:T]
    grids = [Grid(centers[f], c.grid_size, c.grid_n) for f in range(T)]     # each frame's CNN grid
    hands = [TC_JOINTS.index(j) for j in ("RightHand", "LeftHand")]
    for v in a.views or [c.cnn_views]:
        local = predict(m.cnn, torch.from_numpy(vols[:T]), views=v).double().numpy()
        out = np.stack([g.to_world(q) for g, q in zip(grids, local)])
        e = np.linalg.norm(out - gt, axis=-1) * 1000.0
        print(f"{a.subject}/{a.seq}, {v} view(s): MPJPE {np.nanmean(e):.1f} mm over {T} frames")
        print("  per joint (mm): " + ", ".join(f"{j} {x:.0f}" for j, x in zip(TC_JOINTS, np.nanmean(e, 0))))
        worst = np.argsort(-np.nanmean(e, 1))[:a.worst]
        print("  worst frames (frame: MPJPE, its worst joint and that joint's error, mm): " + ", ".join(
            f"{f}: {np.nanmean(e[f]):.0f}, {TC_JOINTS[int(np.nanargmax(e[f]))]} {np.nanmax(e[f]):.0f}" for f in sorted(worst)))
    # occupancy (volumes are uint8, probability x 255) around the true wrists' voxels
    occ = []
    for f, g in enumerate(grids):
        idx = np.clip((g.to_local(gt[f, hands]) + 0.5) * c.grid_n, 0, c.grid_n - 1).astype(int)
        occ.append([vols[f][tuple(slice(max(i - 1, 0), i + 2) for i in k)].max() / 255.0 for k in idx])
    occ = np.array(occ)
    print("  hull occupancy at the true wrists (right, left), median over frames: "
          f"{np.median(occ[:, 0]):.2f}, {np.median(occ[:, 1]):.2f}; 10th percentile "
          f"{np.percentile(occ[:, 0], 10):.2f}, {np.percentile(occ[:, 1], 10):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
