"""Heel strikes in kinematic vs physics playback -> docs/heel_strike.png (and peak ratios on stdout).

Each walking motion (procedural ``totalcap.sim.studio.motions.walking``, seed 0, and/or BVH files retargeted with
``totalcap.sim.studio.retarget.prepare_motion``) is played kinematically (``iter_playback``: finite-difference
accelerations, nothing touches the floor) and through the physics simulation (``PhysicsPlayback``:
the floor stops the foot), and the clean accelerometer magnitude |acc| (m/s², specific force,
gravity included) of the L_Foot and L_LowLeg (shank) sensors is plotted over a few steps, one
column per motion, with the frames where the left foot touches the floor (physics) shaded and the
left foot's landings (the reference's, one per step) marked by their windows
(:func:`totalcap.sim.studio.physics.landing_windows`). The legend gives :func:`heel_strike.heel_strike_ratio` (``benchmarks/heel_strike.py``): the
mean peak in those windows, physics over kinematic.

Usage: ``python scripts/plot_heel_strike.py [--motion procedural|FILE.bvh ...] [--start 2.5]
[--seconds 3.0] [--rate HZ] [--out docs/heel_strike.png]`` (default: the procedural walk and, if
present, the CMU and Bandai walks of ``../shared/data/bvh``, from 2.5 s, at the frame rate; with
``--rate 960`` the accelerometers as the physics substeps sample them, and kinematic playback
at the same rate, :func:`heel_strike.accelerometer_traces_at`).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))      # heel_strike.py, the diagnostics
os.environ.setdefault("OMP_NUM_THREADS", "1")

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)
from totalcap.sim.core.errors import atomic_path  # noqa: E402

SENSORS = ("L_Foot", "L_LowLeg")
REAL_WALKS = [ROOT.parent / "shared" / "data" / "bvh" / n
              for n in ("cmu_131_01_start_walk_stop.bvh", "bandai_walk_normal_001.bvh")]


def traces(motion_path: str, start: float, seconds: float, rate: float | None = None):
    """``(t (N,), kin (N, 2), phys (N, 2), contact (N,) bool, windows, name)``: |acc| of
    :data:`SENSORS` for ``motion_path`` (``'procedural'`` or a BVH file) from ``start`` s for
    ``seconds`` s, per frame or at output ``rate`` (Hz, :func:`heel_strike.accelerometer_traces_at`),
    the left foot's contact (physics, that of the frame nearest each sample) and landing windows
    (spans of the samples)."""
    from totalcap.sim.studio.humanoid import compile_humanoid
    from heel_strike import accelerometer_traces_at

    from totalcap.sim.studio.sources import load_motion

    h = compile_humanoid()
    if motion_path != "procedural":
        motion, _ = load_motion(motion_path, h.skeleton)
    else:
        motion, _ = load_motion("procedural:walking", h.skeleton, seed=0, seconds=start + seconds + 3.0, stops=False)
    a = int(round(start * motion.fps))
    b = min(motion.num_frames, a + int(round(seconds * motion.fps)) + 1)
    # played from the motion's first frame (a physics playback started mid-stride has a start-up
    # transient), shown from ``start``
    tr, kin, phys, pb = accelerometer_traces_at(motion.slice(0, b), SENSORS, () if rate is None else (rate,))
    contact = np.array(pb.log.foot_contact, bool)[:, 0]
    wins = [w for w in pb.log.landing_windows()[0] if w[0] >= a]
    if rate is None:
        t = np.arange(len(kin)) / motion.fps
    else:
        x = tr[float(rate)]
        t, kin, phys = x.t, x.kinematic, x.physics
        wins = x.windows(wins, motion.fps)
        contact = contact[np.clip(np.round(t * motion.fps).astype(int), 0, len(contact) - 1)]
    s0 = int(np.searchsorted(t, start - 1e-9))
    wins = [(w0 - s0, w1 - s0) for w0, w1 in wins if w0 >= s0]
    return t[s0:], kin[s0:], phys[s0:], contact[s0:], wins, motion.name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", nargs="+", default=None,
                    help="'procedural' and/or walking BVH files (default: procedural and the CMU and Bandai walks)")
    ap.add_argument("--start", type=float, default=2.5, help="first second plotted (default 2.5: past the T-pose)")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=None,
                    help="output rate in Hz dividing 2880 (the physics substeps' rate), e.g. 960: the "
                         "accelerometers as the simulation samples them (default: the frames, 60 Hz)")
    ap.add_argument("--out", default=None,
                    help="default docs/heel_strike.png (docs/heel_strike_<rate>hz.png with --rate)")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from heel_strike import heel_strike_ratio

    motions = a.motion or (["procedural"] + [str(p) for p in REAL_WALKS if p.is_file()])
    fig, axes = plt.subplots(len(SENSORS), len(motions), figsize=(7.5 * len(motions), 5.5), squeeze=False,
                             sharex="col")
    for c, path in enumerate(motions):
        t, kin, phys, contact, wins, name = traces(path, a.start, a.seconds, a.rate)
        for k, s in enumerate(SENSORS):
            ax = axes[k, c]
            r = heel_strike_ratio(kin[:, k], phys[:, k], wins)
            ax.fill_between(t, 0, 1, where=contact, transform=ax.get_xaxis_transform(), color="0.9", step="mid",
                            label="left foot on the floor (physics)")
            for j, (w0, w1) in enumerate(wins):
                ax.axvspan(t[w0], t[w1 - 1], color="tab:orange", alpha=0.2, lw=0,
                           label="left landing of the reference: its window" if j == 0 else None)
            ax.plot(t, kin[:, k], color="tab:blue", lw=1.2, label="kinematic")
            ax.plot(t, phys[:, k], color="tab:red", lw=1.2, label=f"physics (landing peaks ×{r:.2f} kinematic)")
            ax.axhline(9.81, color="0.5", lw=0.6, ls=":")
            ax.set_ylabel(f"{s} |acc| (m/s²)")
            ax.legend(loc="upper right", fontsize=8)
            print(f"{name} {s}: landing peaks physics / kinematic = {r:.2f} "
                  f"(max |acc| kinematic {kin[:, k].max():.1f}, physics {phys[:, k].max():.1f} m/s²)")
        axes[0, c].set_title(f"{name}")
        axes[-1, c].set_xlabel("time (s)")
    rate = "60 Hz (the frames)" if a.rate is None else f"{a.rate:g} Hz (strap-down output of the physics substeps)"
    fig.suptitle(f"Heel strikes: accelerometer magnitude at {rate}, kinematic vs physics playback")
    fig.tight_layout()
    out = a.out or str(ROOT / "docs" / ("heel_strike.png" if a.rate is None else f"heel_strike_{a.rate:g}hz.png"))
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
