"""Cost per frame of physics playback against kinematic playback, inside the generator's loop.

Both loops do the same per-frame work as ``totalcap generate`` minus the file writing:
playback (kinematic: ``iter_playback``; physics: ``PhysicsPlayback``), the 8-camera
silhouette render (``SilhouetteRenderer`` with ``totalcap.sim.studio.rig.default_rig()`` at the given
resolution, default 480x270) and the clean IMU readout (``totalcap.sim.studio.imu.read_clean``), on the
same motion, in the same process. Prints both costs (ms per frame, median of ``--repeats``)
and the ratio physics / kinematic (target <= 1.5).

    python benchmarks/bench_physics.py [--frames 240] [--resolution 480x270] [--motion FILE.bvh] [--repeats 3]

``--table`` instead prints the issue's figures per walk (the procedural library's walking1-3, seed 0,
6 s from 2.5 s, and the real walks in ``../shared/data/bvh`` if present, whole): tracking error,
fall, stance-foot skate, floor penetration, mean residual force (N and % of body weight), and the
heel-strike peak ratios physics / kinematic of the foot and shank accelerometers over the
reference's landings (:func:`heel_strike.heel_strike_ratios`, mean of the two sides), the number
of landings, the simulated touchdowns outside them (``extra_touchdowns``: bounces, brushes) and
the frames with neither simulated foot on the floor (``airborne_frames``).
``--table --root-weight W`` plays with ``PhysicsConfig(root_weight=W)`` (0: the plain
kinetic-energy contact correction). ``--table --landings`` also lists every landing: its frame and
foot, how deep the reference's foot goes below the floor in the 10 frames from it and how fast it
comes down (m/s, the lowest point's descent over the frames either side), and the foot and shank
peak ratios; in how many of the airborne frames the reference has a foot within 5 mm of the
floor, and the residual force the controller asks for in them; the shank accelerometers'
median, 99th percentile and largest reading in both playbacks (``scripts/gait_imu_real_vs_sim.py``
compares them with a real Xsens tibia sensor); and the peaks outside every landing window
(:func:`outside_landings`: physics spikes, most of them at toe-offs on the mocap walks).
``--shapes`` prints the same figures on the other subject shapes (:func:`shapes_table`).
``--table --rates`` adds a table of the heel-strike ratios at output rates of 60-960 Hz
(:func:`heel_strike.accelerometer_traces_at`, ``benchmarks/heel_strike.py``: physics as the strap-down output of its substeps,
kinematic playback as that of the C² spline through its frames); ``--substeps N`` plays with
``PhysicsConfig(substeps=N)`` (the default is 48 at 60 fps; 16: the timestep of the controller,
960 Hz), to see which figures depend on it.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))      # heel_strike.py, the diagnostics

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)
import numpy as np  # noqa: E402


def _motion(path, skel, frames):
    from totalcap.sim.studio.sources import load_motion

    if path:
        m, _ = load_motion(path, skel)
    else:
        m, _ = load_motion("procedural:walking", skel, seed=0, seconds=frames / 60.0 + 3.0)
        m = m.slice(m.num_frames - frames, m.num_frames)     # past the T-pose hold: walking
    return m.slice(0, min(frames, m.num_frames))


def _loop(frames_iter, renderer, hum):
    from totalcap.sim.studio.imu import read_clean

    t0 = time.perf_counter()
    n = 0
    for _, d in frames_iter:
        renderer.render(d)
        read_clean(hum, d)
        n += 1
    return (time.perf_counter() - t0) / max(n, 1)


REAL_WALKS = ("bandai_walk_normal_001.bvh", "cmu_131_01_start_walk_stop.bvh")


SENSORS = ("L_Foot", "L_LowLeg", "R_Foot", "R_LowLeg")
"""The accelerometers of the tables (the heel-strike ratios' feet: 0, 0, 1, 1)."""

RATES = (60.0, 120.0, 240.0, 480.0, 960.0)
"""Output rates of ``--table --rates`` (Hz; each must divide the substep rate: 2880 Hz by default, 960 with ``--substeps 16``)."""


def table(landings: bool = False, root_weight: float | None = None, rates: bool = False,
          substeps: int | None = None) -> None:
    from heel_strike import accelerometer_traces_at
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.sources import load_motion
    from totalcap.sim.studio.physics import PhysicsConfig, PhysicsTrackingError, landing_windows, reference_landings

    skel = compile_humanoid().skeleton
    walks = {n: load_motion(f"procedural:{n}", skel, seed=0, seconds=8.5)[0].slice(150, 510)
             for n in ("walking1", "walking2", "walking3")}
    data = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh"
    for name in REAL_WALKS:
        if (data / name).is_file():
            walks[name[:-4]] = load_motion(data / name, skel)[0]
    print("| walk | frames | tracking_error_mm | fell | foot_skate_mm | ground_penetration_max_mm | "
          "residual_force_mean_n (% weight) | heel strike foot / shank | landings | extra touchdowns | "
          "airborne frames | heel lift frames |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    kw = {k: v for k, v in (("root_weight", root_weight), ("substeps", substeps)) if v is not None}
    cfg = PhysicsConfig(**kw)
    by_rate = []
    for name, mo in walks.items():
        try:
            traces, kin, phys, pb = accelerometer_traces_at(mo, SENSORS, RATES if rates else (), cfg=cfg)
        except PhysicsTrackingError as e:
            print(f"| {name} | {mo.num_frames} | NOT TRACKED: {e} |")
            continue
        if rates:
            hr = [traces[r].heel_strike_ratios(pb.log, (0, 0, 1, 1), mo.fps) for r in RATES]
            by_rate.append((name, [(np.nanmean(h[[0, 2]]), np.nanmean(h[[1, 3]])) for h in hr]))
        r = pb.log.summary(mo.fps, pb.cfg.fall_height_m)
        print(f"| {name} | {r['frames']} | {_issue_cells(r, kin, phys, pb)} | {r['airborne_frames']} | "
              f"{r['heel_lift_frames']} |")
        if landings:
            print(f"|   shank |acc| (m/s², both sides): kinematic {_spread(kin[:, [1, 3]])}; "
                  f"physics {_spread(phys[:, [1, 3]])} |")
            low = np.array(pb.log.reference_foot_low_m)
            c = np.array(pb.log.foot_contact, bool)
            air = ~c.any(axis=1)
            req = np.array(pb.log.requested_force_n)[air]
            print(f"|   airborne frames: {air.sum()}, in {np.count_nonzero(low[air].min(axis=1) < 0.005)} of them "
                  "the reference has a foot within 5 mm of the floor"
                  + (f"; residual force asked for in them {req.min():.0f}-{req.max():.0f} N" if air.any() else "")
                  + " |")
            print(outside_landings(kin, phys, pb.log))
            for f in (0, 1):
                for i in reference_landings(low[:, f]):                # the reference's touch-down frames
                    w = landing_windows([i], c[:, f])
                    if not w:                                          # its window leaves the clip
                        continue
                    a, b = w[0]
                    depth = 1000 * max(-low[i:i + 10, f].min(), 0.0)
                    speed = (low[i - 1, f] - low[i + 1, f]) * mo.fps / 2
                    rf, rs = (phys[a:b, 2 * f + k].max() / kin[a:b, 2 * f + k].max() for k in (0, 1))
                    print(f"|   {'LR'[f]} landing, frame {i} | reference foot {depth:.1f} mm into the floor, "
                          f"coming down at {speed:.2f} m/s | foot {rf:.2f} / shank {rs:.2f} |")
    if by_rate:
        print(f"\nheel strike foot / shank at other output rates ({cfg.substeps or 'default'} substeps a frame; "
              "physics: strap-down means of the substeps' readings, kinematic: the spline through the frames)\n")
        print("| walk | " + " | ".join(f"{r:g} Hz" for r in RATES) + " |")
        print("|---|" + "---:|" * len(RATES))
        for name, rr in by_rate:
            print(f"| {name} | " + " | ".join(f"{f:.2f} / {k:.2f}" for f, k in rr) + " |")


def shapes_table(substeps: int | None = None) -> None:
    """The issue's figures on other subject shapes: the fast walk (walking3 of seed 7, 8 s, on each
    shape's own skeleton, for tall_slim, heavy_male and petite_slim) and the real walks retargeted
    onto every shape of :data:`totalcap.sim.studio.humanoid.SUBJECT_SHAPES` (what the slow tests
    ``-k "fast_walk or other_shapes"`` assert)."""
    from heel_strike import accelerometer_traces
    from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid
    from totalcap.sim.studio.physics import PhysicsConfig, PhysicsTrackingError
    from totalcap.sim.studio.sources import load_motion

    cfg = PhysicsConfig(**({} if substeps is None else {"substeps": substeps}))
    data = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh"
    runs = [("walking3 (seed 7)", s, None) for s in ("tall_slim", "heavy_male", "petite_slim")]
    runs += [(n[:-4], s, data / n) for n in REAL_WALKS if (data / n).is_file() for s in SUBJECT_SHAPES]
    print("| walk | shape | tracking_error_mm | fell | foot_skate_mm | ground_penetration_max_mm | "
          "residual_force_mean_n (% weight) | heel strike foot / shank | landings | extra touchdowns |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, shape, path in runs:
        sh = SUBJECT_SHAPES[shape]
        skel = compile_humanoid(sh).skeleton
        mo = load_motion("procedural:walking3" if path is None else path, skel, seed=7, seconds=8.0)[0]
        try:
            kin, phys, pb = accelerometer_traces(mo, SENSORS, sh, cfg)
        except PhysicsTrackingError as e:
            print(f"| {name} | {shape} | NOT TRACKED: {e} |")
            continue
        r = pb.log.summary(mo.fps, pb.cfg.fall_height_m)
        print(f"| {name} | {shape} | {_issue_cells(r, kin, phys, pb)} |", flush=True)


def _issue_cells(r: dict, kin: np.ndarray, phys: np.ndarray, pb) -> str:
    """The table cells both tables share, from the summary ``r`` and the :data:`SENSORS` traces:
    tracking, fell, skate, penetration, residual (N and % weight), heel strike foot / shank (mean
    of the two sides), landings, extra touchdowns."""
    from heel_strike import heel_strike_ratios

    hs = heel_strike_ratios(kin, phys, pb.log, (0, 0, 1, 1))
    return (f"{r['tracking_error_mm']:.1f} | {'yes' if r['fell'] else 'no'} | {r['foot_skate_mm']:.1f} | "
            f"{r['ground_penetration_max_mm']:.1f} | {r['residual_force_mean_n']:.0f} "
            f"({100 * r['residual_force_mean_n'] / pb.weight:.0f} %) | {np.nanmean(hs[[0, 2]]):.2f} / "
            f"{np.nanmean(hs[[1, 3]]):.2f} | {r['landings']} | {r['extra_touchdowns']}")


def _spread(x: np.ndarray) -> str:
    return f"median {np.median(x):.1f}, 99th percentile {np.percentile(x, 99):.1f}, largest {x.max():.1f}"


def outside_landings(kin: np.ndarray, phys: np.ndarray, log) -> str:
    """One table row on the peaks outside every landing window (``kin, phys (T, 4)``: the
    accelerometer magnitudes of L foot, L shank, R foot, R shank): the largest reading of each
    playback at the foot and the shank (both sides), and the frames where physics reads more than
    twice kinematic playback's largest reading anywhere in the clip, of them how many within
    2 frames of the simulated foot leaving the floor (a toe-off)."""
    c = np.array(log.foot_contact, bool)
    wins = log.landing_windows()
    T = len(c)
    peaks, spikes, toe_off = [[0.0, 0.0], [0.0, 0.0]], 0, 0
    for f in (0, 1):
        free = np.ones(T, bool)
        for a, b in wins[f]:
            free[a:b] = False
        offs = np.flatnonzero(c[:-1, f] & ~c[1:, f]) + 1              # frames the foot leaves the floor
        for k in (0, 1):
            s = 2 * f + k
            peaks[0][k] = max(peaks[0][k], float(kin[free, s].max(initial=0.0)))
            peaks[1][k] = max(peaks[1][k], float(phys[free, s].max(initial=0.0)))
            big = np.flatnonzero(free & (phys[:, s] > 2.0 * kin[:, s].max()))
            spikes += len(big)
            toe_off += sum(int(np.any(np.abs(offs - i) <= 2)) for i in big)
    return (f"|   outside the landing windows: largest reading foot / shank {peaks[1][0]:.0f} / {peaks[1][1]:.0f} "
            f"m/s² physics, {peaks[0][0]:.0f} / {peaks[0][1]:.0f} kinematic; {spikes} sensor frames where physics "
            f"reads over twice the kinematic clip maximum, {toe_off} of them within 2 frames of a toe-off |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--resolution", default="480x270")
    ap.add_argument("--motion", default=None, help="a BVH file (default: procedural walking)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--table", action="store_true", help="print the issue's figures per walk instead")
    ap.add_argument("--landings", action="store_true", help="with --table: every landing's figures too")
    ap.add_argument("--root-weight", type=float, default=None,
                    help="with --table: PhysicsConfig.root_weight (default: the config's default)")
    ap.add_argument("--rates", action="store_true",
                    help="with --table: the heel-strike ratios at output rates from 60 to 960 Hz too")
    ap.add_argument("--shapes", action="store_true",
                    help="print the issue's figures on the other subject shapes instead (fast walk, real walks)")
    ap.add_argument("--substeps", type=int, default=None,
                    help="with --table or --shapes: PhysicsConfig.substeps (default: 48 at 60 fps)")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if a.shapes:
        shapes_table(a.substeps)
        return 0
    if a.table:
        table(a.landings, a.root_weight, a.rates, a.substeps)
        return 0
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.physics import PhysicsPlayback
    from totalcap.sim.studio.playback import iter_playback
    from totalcap.sim.studio.render import SilhouetteRenderer
    from totalcap.sim.studio.rig import default_rig

    w, h = (int(x) for x in a.resolution.lower().split("x"))
    rig = default_rig(w, h)
    kin = compile_humanoid(cameras=rig)
    motion = _motion(a.motion, kin.skeleton, a.frames)
    renderer = SilhouetteRenderer(kin.model, rig, kin.body_geom_ids)
    t_kin, t_phys = [], []
    try:
        for _ in range(a.repeats):
            t_kin.append(_loop(iter_playback(kin, motion), renderer, kin))
            phys = compile_humanoid(cameras=rig)       # its own model: physics changes the timestep
            t0 = time.perf_counter()
            pb = PhysicsPlayback(phys, motion)          # its set-up (re-grounding, planting) counts too
            setup = (time.perf_counter() - t0) / max(motion.num_frames, 1)
            t_phys.append(setup + _loop(pb, renderer, phys))
    finally:
        renderer.close()
    k, p = float(np.median(t_kin)) * 1e3, float(np.median(t_phys)) * 1e3
    print(f"motion: {motion.name}, {motion.num_frames} frames at {motion.fps:g} fps, {len(rig)} cameras {w}x{h}")
    print(f"kinematic playback + render + IMU: {k:.2f} ms/frame")
    print(f"physics   playback + render + IMU: {p:.2f} ms/frame  (physics alone adds {p - k:.2f} ms)")
    print(f"ratio physics / kinematic: {p / k:.3f}  (target <= 1.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
