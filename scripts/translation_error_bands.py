"""How slowly the estimator's translation error varies: per sequence and row, the mean over
joints of the error (the skeleton's translation error), split into what a centred moving
average of ``--window`` frames keeps (slow, bias-like) and the rest (fast).

    python scripts/translation_error_bands.py --data DIR [--model bundled] [--window 31]
"""
from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter1d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="bundled")
    ap.add_argument("--window", type=int, default=31, help="moving-average length, frames (31 = 0.5 s at 60 Hz)")
    ap.add_argument("--rows", default="pvh_tsp,imu_tsp,fused_dl")
    args = ap.parse_args(argv)
    import totalcap.sim  # noqa: F401  (rendering defaults)
    from totalcap.estimator.evaluate import select_sequences
    from totalcap.estimator.model import TotalCaptureModel, run_sequence
    from totalcap.estimator.pvh import PVHCache
    from totalcap.sim.preprocess.streams import load_clean_sequence

    model = TotalCaptureModel.load(args.model)
    root = Path(args.data)
    print(f"translation error (mm): slow = {args.window}-frame moving average, fast = the rest")
    for ref in select_sequences(root, "test"):
        seq = load_clean_sequence(root, ref.subject, ref.seq, align="auto")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = run_sequence(model, seq, cache=PVHCache(root / ".pvh_cache"))
        gt = np.asarray(seq.gt_pos, float)
        parts = []
        for k in args.rows.split(","):
            p = out.rows.get(k)
            if p is None:
                continue
            T = min(len(p), len(gt))
            e = (p[:T] - gt[:T]).mean(1)
            e = e[np.isfinite(e).all(1)]
            slow = uniform_filter1d(e, args.window, axis=0, mode="nearest")
            parts.append(f"{k} slow {np.linalg.norm(slow, axis=-1).mean() * 1000:5.1f} "
                         f"fast {np.linalg.norm(e - slow, axis=-1).mean() * 1000:4.1f}")
        print(f"{ref.subject}/{ref.seq}: " + " | ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
