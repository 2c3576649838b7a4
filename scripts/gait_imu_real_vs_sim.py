"""Accelerometer magnitudes in gait: the real Xsens MTw recordings against the simulated sensors.

The real side: the two gait recordings of ``../shared/data/imu`` (one Xsens MTw on the pelvis and one
on the right tibia of one subject, 100 Hz, MT Manager exports, read by
:func:`totalcap.sim.formats.xsens.read_xsens_export`). The simulated side: the walks of
``scripts/landing_kinematics.py`` (the procedural library's walking1-3, seed 0, 6 s from 2.5 s, and
the real walks in ``../shared/data/bvh`` if present) played kinematically on the default humanoid
(:func:`totalcap.sim.studio.playback.iter_playback`, the generator's default mode), the clean accelerometers of the
Pelvis sensor and of both shank sensors (``L_LowLeg``, ``R_LowLeg``) at the motion's 60 Hz, without
the noise model. Printed per recording: the median, 90th and 99th percentile and the largest
``|acc|`` (m/s², specific force, so 9.8 at rest).

What it can and cannot say: one real subject at an unknown walking speed, against other motions
and other bodies, so only gross differences mean anything. A strap-down Xsens output at 100 Hz
averages over 10 ms instead of 16.7, which if anything raises the real side's short peaks.

Usage: ``python scripts/gait_imu_real_vs_sim.py [--motion procedural|FILE.bvh ...]``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
os.environ.setdefault("OMP_NUM_THREADS", "1")

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)

REAL = {"Pelvis": "xsens_mtmanager_pelvis_100hz.txt", "shank": "xsens_mtmanager_tibia_r_100hz.txt"}


def stats(x: np.ndarray) -> str:
    x = np.asarray(x, float).ravel()
    x = x[np.isfinite(x)]
    p50, p90, p99 = np.percentile(x, [50, 90, 99])
    return f"{p50:.1f} | {p90:.1f} | {p99:.1f} | {x.max():.1f}"


def main(argv=None) -> int:
    from landing_kinematics import walks

    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.playback import iter_playback

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", nargs="+", default=None,
                    help="'procedural' and/or walking BVH files (default: walking1-3 and the real walks)")
    a = ap.parse_args(argv)
    print("| recording | sensor | rate (Hz) | median | 90th percentile | 99th percentile | largest |")
    print("|---|---|---:|---:|---:|---:|---:|")
    data = ROOT.parent / "shared" / "data" / "imu"
    for sensor, name in REAL.items():
        if (data / name).is_file():
            from totalcap.sim.formats.xsens import read_xsens_export

            rec = read_xsens_export(data / name)
            print(f"| real Xsens MTw, {name} | {sensor} | {rec.fps:.0f} | {stats(np.linalg.norm(rec.acc, axis=1))} |")
    h = compile_humanoid()
    sensors = ("Pelvis", "L_LowLeg", "R_LowLeg")
    for walk, mo in walks(a.motion).items():
        acc = np.array([[np.linalg.norm(h.sensor(d, s, "acc")) for s in sensors] for _, d in iter_playback(h, mo)])
        print(f"| simulated, kinematic, {walk} | Pelvis | {mo.fps:.0f} | {stats(acc[:, 0])} |")
        print(f"| simulated, kinematic, {walk} | shank (both) | {mo.fps:.0f} | {stats(acc[:, 1:])} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
