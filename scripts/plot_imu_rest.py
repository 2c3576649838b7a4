"""Real vs simulated Xsens noise at rest -> docs/imu_rest_real_vs_sim.png (and a table on stdout).

For each real MT Manager export in ``shared/data/imu`` the stillest window is found
(:func:`totalcap.sim.formats.xsens.still_segment`: lowest gyro variance, accelerometer variance when
the file has no gyro), its noise measured (:func:`totalcap.sim.formats.xsens.rest_noise`:
first-difference std per axis, gravity magnitude), and a sensor at rest is simulated at the
file's rate with the ``xsens`` preset (MTw Awinda) — and, for the older 50 Hz unit, also with
an MTx-class gyro density (0.05 °/s/√Hz) — through the same estimator.

Usage: ``python scripts/plot_imu_rest.py [--data ../shared/data/imu] [--out docs/imu_rest_real_vs_sim.png]``
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from totalcap.sim.core.errors import atomic_path  # noqa: E402
from totalcap.sim.formats.xsens import read_xsens_export, rest_noise, still_segment  # noqa: E402
from totalcap.sim.studio.imu import IMU_PRESETS, simulate_rest  # noqa: E402

FILES = (("xsens_mtmanager_pelvis_100hz.txt", 1.0), ("xsens_mtmanager_tibia_r_100hz.txt", 1.0),
         ("xsens_quat_acc_gyr_mag_50hz.txt", 0.5))


def compare(data: Path, seed: int = 0) -> list[dict]:
    """Per file: real and simulated rest statistics and the segments (see module docstring)."""
    out = []
    em = IMU_PRESETS["xsens"]
    for name, seconds in FILES:
        rec = read_xsens_export(data / name)
        sl = still_segment(rec, seconds)
        acc_r = rec.acc[sl]
        gyr_r = None if rec.gyro is None else rec.gyro[sl]
        n = int(20 * rec.fps)
        acc_s, gyr_s = simulate_rest(em, np.random.default_rng(seed), rec.fps, n)
        row = {"name": name, "fps": rec.fps, "window": (sl.start / rec.fps, sl.stop / rec.fps),
               "real": rest_noise(acc_r, gyr_r), "sim": rest_noise(acc_s, gyr_s),
               "acc_real": acc_r, "acc_sim": acc_s[: len(acc_r)], "gyr_real": gyr_r, "gyr_sim": gyr_s[: len(acc_r)]}
        if gyr_r is not None:
            _, g_mtx = simulate_rest(replace(em, gyro_noise_dps=0.05), np.random.default_rng(seed), rec.fps, n)
            row["sim_mtx_gyro_std"] = rest_noise(acc_s, g_mtx)["gyro_std"]
        out.append(row)
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 2, figsize=(12, 3.2 * len(rows)), squeeze=False)
    for ax, row in zip(axes, rows):
        t = np.arange(len(row["acc_real"])) / row["fps"]
        for k, c in enumerate("xyz"):
            ax[0].plot(t, row["acc_real"][:, k] - row["acc_real"][:, k].mean() + 0.1 * k, f"C{k}-", lw=1,
                       label=f"real {c}")
            ax[0].plot(t, row["acc_sim"][:, k] - row["acc_sim"][:, k].mean() + 0.1 * k, f"C{k}--", lw=1,
                       alpha=0.7, label=f"sim {c}")
        ax[0].set_title(f"{row['name']}: accelerometer at rest, mean removed (offset 0.1 per axis)", fontsize=9)
        ax[0].set_xlabel("s")
        ax[0].set_ylabel("m/s²")
        ax[0].legend(fontsize=7, ncol=3)
        labels, real, sim = [], [], []
        for k, c in enumerate("XYZ"):
            labels.append(f"acc {c}\nm/s²")
            real.append(row["real"]["acc_std"][k])
            sim.append(row["sim"]["acc_std"][k])
        if row["real"]["gyro_std"] is not None:
            for k, c in enumerate("XYZ"):
                labels.append(f"gyr {c}\nrad/s")
                real.append(row["real"]["gyro_std"][k])
                sim.append(row["sim"]["gyro_std"][k])
        x = np.arange(len(labels))
        ax[1].bar(x - 0.2, real, 0.4, label="real")
        ax[1].bar(x + 0.2, sim, 0.4, label="sim (xsens preset, MTw)")
        if "sim_mtx_gyro_std" in row:
            ax[1].scatter(x[3:] + 0.2, row["sim_mtx_gyro_std"], color="k", marker="_", s=200, zorder=3,
                          label="sim, MTx-class gyro 0.05 °/s/√Hz")
        if row["real"]["gyro_std"] is not None:
            ax[1].set_yscale("log")   # m/s² and rad/s bars side by side
        else:
            ax[1].set_ylim(0, 1.2 * max(real + sim))
        ax[1].set_xticks(x, labels, fontsize=8)
        ax[1].set_title(f"noise std (first differences / √2) at {row['fps']:.0f} Hz; |g| real "
                        f"{row['real']['gravity']:.3f}, sim {row['sim']['gravity']:.3f} m/s²", fontsize=9)
        ax[1].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "imu")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "imu_rest_real_vs_sim.png")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"no real data at {args.data}", file=sys.stderr)
        return 1
    rows = compare(args.data, args.seed)
    for r in rows:
        print(f"{r['name']} ({r['fps']:.0f} Hz, still {r['window'][0]:.2f}-{r['window'][1]:.2f} s)")
        print(f"  acc std real {np.round(r['real']['acc_std'], 4)}  sim {np.round(r['sim']['acc_std'], 4)} m/s²")
        print(f"  |g|     real {r['real']['gravity']:.4f}  sim {r['sim']['gravity']:.4f} m/s²")
        if r["real"]["gyro_std"] is not None:
            print(f"  gyr std real {np.round(r['real']['gyro_std'], 5)}  sim MTw {np.round(r['sim']['gyro_std'], 5)}"
                  f"  sim MTx {np.round(r['sim_mtx_gyro_std'], 5)} rad/s")
    plot(rows, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
