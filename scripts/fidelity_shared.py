"""The fidelity figure of the shared real Xsens recordings (docs/real_data.md, docs/fidelity_shared_xsens.png).

The shared MT Manager exports (``../shared/data/imu``: a pelvis and a right tibia during gait at
100 Hz) have no motion capture beside them, so no sample-by-sample comparison is possible: this
compares distributions, the real sensor against the simulated one on the same body part during a
physics-mode procedural walk (``totalcap generate --physics``, ``xsens`` noise): ``|a|``
percentiles and the Welch spectra of ``|a|`` (each at its own rate).

    .venv/bin/python scripts/fidelity_shared.py --sim DATASET_WITH_PHYSICS_WALKS --out docs/fidelity_shared_xsens.png
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.signal import welch

PAIRS = (("xsens_mtmanager_pelvis_100hz.txt", "Pelvis"), ("xsens_mtmanager_tibia_r_100hz.txt", "R_LowLeg"))
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "imu"


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from totalcap.sim.formats.totalcapture import discover, read_sensors
    from totalcap.sim.formats.xsens import read_xsens_export

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", required=True, help="a generated dataset with physics-mode walking sequences")
    ap.add_argument("--out", default="docs/fidelity_shared_xsens.png")
    a = ap.parse_args()
    sims = [r for r in discover(a.sim) if r.seq.startswith("walking") and "sensors_aux" in r.files]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    rows = {}
    for ax, (fname, sensor) in zip(axes, PAIRS):
        rec = read_xsens_export(SHARED / fname)
        real = np.linalg.norm(rec.acc, axis=-1)
        real = real[np.isfinite(real)]
        sim = np.concatenate([np.linalg.norm(read_sensors(r.files["sensors_aux"]).acc[:, list(
            read_sensors(r.files["sensors_aux"]).names).index(sensor)], axis=-1) for r in sims])
        for x, fps, lab in ((real, rec.fps, f"real {fname.split('_')[2]} ({rec.fps:.0f} Hz)"),
                            (sim, 60.0, f"simulated {sensor} (60 Hz)")):
            f, p = welch(x - x.mean(), fs=fps, nperseg=256)
            ax.semilogy(f, p, label=lab, lw=1)
        ax.set_xlabel("Hz")
        ax.set_title(f"|a| spectrum: {sensor}", fontsize=9)
        ax.legend(fontsize=7)
        rows[sensor] = {"real_p50_p90_p99": np.percentile(real, [50, 90, 99]).round(1).tolist(),
                        "sim_p50_p90_p99": np.percentile(sim, [50, 90, 99]).round(1).tolist()}
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
