"""Write an irregular 6-camera rig as a TotalCapture ``calibration.cal``, for trying the estimator on
a rig it was not trained with (uneven spacing, 4.2–6.2 m away, 1.6–3.0 m high, 1100–1480 px focal
lengths at 1920×1080, aim points off the volume's centre).

    python scripts/make_irregular_rig.py --out DIR/calibration.cal
    totalcap generate ... --rig DIR/calibration.cal
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# azimuth (deg from +X towards +Y), distance from the origin (m), height (m), focal length (px), aim point (m)
RIG = ((10, 4.6, 1.7, 1150, (0.2, -0.1, 0.9)), (75, 6.2, 2.9, 1480, (0.0, 0.2, 1.1)),
       (150, 5.0, 2.2, 1250, (-0.1, 0.0, 1.0)), (205, 4.2, 1.6, 1100, (0.1, 0.1, 0.8)),
       (262, 5.8, 2.6, 1400, (0.0, -0.2, 1.0)), (318, 5.3, 3.0, 1320, (0.15, 0.0, 1.2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from totalcap.sim.core.camera import look_at
    from totalcap.sim.formats.calibration import write_calibration

    cams = []
    for i, (az, dist, h, f, aim) in enumerate(RIG):
        a = np.deg2rad(az)
        eye = np.array([dist * np.cos(a), dist * np.sin(a), h])
        cams.append(look_at(f"cam{i + 1}", eye, np.array(aim, float), 1920, 1080, f, k1=1e-5))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_calibration(args.out, cams)
    print(f"{len(cams)} cameras written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
