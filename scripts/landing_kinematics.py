"""How the reference walks land: the kinematics behind the heel-strike ratios of ``bench_physics.py --table``.

For each walk (the procedural library's walking1-3, seed 0, 6 s from 2.5 s, and the real walks in
``../shared/data/bvh`` if present, as in ``benchmarks/bench_physics.py --table``) the reference is
re-grounded as the physics playback does (:func:`totalcap.sim.studio.physics.reference_floor_shift`; its stance
feet are not planted, :func:`totalcap.sim.studio.physics.plant_stance_feet`: this is the reference as given) and each
landing is found in it: the lowest point of a foot's geoms comes within 5 mm of the floor after
at least 6 frames above (:func:`totalcap.sim.studio.physics.touchdowns`). Per landing, at 60 Hz finite differences:

* ``v_td``: the ankle's (foot body origin's) speed at the touch-down frame, m/s;
* ``a_before``: the ankle's largest |acceleration| in the 5 frames before it, m/s² (terminal swing);
* ``a_after``: the same in the touch-down frame and the 2 after it (the reference's own stop);
* ``knee``: the knee's largest angular acceleration within ±3 frames, rad/s²;
* ``reach``: the largest hip-ankle distance within ±3 frames over thigh + shank.

Printed as median (min-max) over the landings of both feet. A heel-strike ratio physics /
kinematic well above 1 needs a landing whose ``v_td`` × 60 Hz is well above both ``a_before`` and
``a_after``: a reference that reaches the floor fast but stops softly (through the floor, or
gliding along it), which the floor then stops within a frame.

Usage: ``python scripts/landing_kinematics.py [--motion procedural|FILE.bvh ...]``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)

REAL_WALKS = ("bandai_walk_normal_001.bvh", "cmu_131_01_start_walk_stop.bvh")
TOUCH_M = 0.005


def walks(paths):
    """``{name: Motion}`` on the default humanoid's skeleton: ``paths`` ('procedural' for walking1-3,
    or BVH files), default the procedural walks and the real walks that are present."""
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.sources import load_motion

    skel = compile_humanoid().skeleton
    if not paths:
        data = ROOT.parent / "shared" / "data" / "bvh"
        paths = ["procedural"] + [str(data / n) for n in REAL_WALKS if (data / n).is_file()]
    out = {}
    for p in paths:
        if p == "procedural":
            out.update({n: load_motion(f"procedural:{n}", skel, seed=0, seconds=8.5)[0].slice(150, 510)
                        for n in ("walking1", "walking2", "walking3")})   # 6 s from 2.5 s, as bench_physics.py --table
            continue
        out[Path(p).stem] = load_motion(p, skel)[0]
    return out


def landings(motion) -> dict:
    """Per-landing arrays ``v_td, a_before, a_after, knee, reach`` of ``motion`` (see the module docstring)."""
    import mujoco

    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.physics import reference_floor_shift, touchdowns
    from totalcap.sim.studio.playback import geom_lowest_z, kinematic_trajectory

    h = compile_humanoid()
    m = h.model
    d = mujoco.MjData(m)
    q, _, qacc = kinematic_trajectory(h, motion)
    q[:, 2] += reference_floor_shift(h, q)
    T = len(q)
    fps = float(motion.fps)
    sides = ("Left", "Right")
    body = {(s, b): h.body_ids[f"{s}{b}"] for s in sides for b in ("Foot", "Leg", "UpLeg")}
    geoms = {s: [g for g in h.body_geom_ids if int(m.geom_bodyid[g]) == body[s, "Foot"]] for s in sides}
    low, xpos = np.empty((T, 2)), np.empty((T, m.nbody, 3))
    for i in range(T):                          # one forward-kinematics pass over the frames
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        low[i] = [geom_lowest_z(m, d, geoms[s]).min() for s in sides]
        xpos[i] = d.xpos
    out = {k: [] for k in ("v_td", "a_before", "a_after", "knee", "reach")}
    for f, side in enumerate(sides):
        ankle, knee, hip = (xpos[:, body[side, b]] for b in ("Foot", "Leg", "UpLeg"))
        reach = np.linalg.norm(ankle - hip, axis=1) / (np.linalg.norm(knee - hip, axis=1)
                                                       + np.linalg.norm(ankle - knee, axis=1))
        vel = np.gradient(ankle, 1.0 / fps, axis=0)
        acc = np.zeros(T)
        acc[1:-1] = np.linalg.norm(ankle[2:] - 2 * ankle[1:-1] + ankle[:-2], axis=1) * fps * fps
        k = int(m.jnt_dofadr[m.joint(f"{side}Leg").id])
        knee_acc = np.linalg.norm(qacc[:, k:k + 3], axis=1)
        for t in touchdowns(low[:, f] < TOUCH_M):
            if t < 6 or t + 4 > T:
                continue
            out["v_td"].append(np.linalg.norm(vel[t]))
            out["a_before"].append(acc[t - 5:t].max())
            out["a_after"].append(acc[t:t + 3].max())
            out["knee"].append(knee_acc[t - 3:t + 4].max())
            out["reach"].append(reach[t - 3:t + 4].max())
    return {k: np.asarray(v) for k, v in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", nargs="+", default=None,
                    help="'procedural' and/or walking BVH files (default: walking1-3 and the real walks)")
    a = ap.parse_args(argv)
    print("| walk | landings | v_td (m/s) | a_before (m/s²) | a_after (m/s²) | knee (rad/s²) | reach |")
    print("|---|---:|---|---|---|---|---|")
    for name, mo in walks(a.motion).items():
        r = landings(mo)
        n = len(r["v_td"])
        if not n:
            print(f"| {name} | 0 | | | | | |")
            continue

        def f(x, p):
            return f"{np.median(x):.{p}f} ({x.min():.{p}f}-{x.max():.{p}f})"

        print(f"| {name} | {n} | {f(r['v_td'], 2)} | {f(r['a_before'], 0)} | {f(r['a_after'], 0)} | "
              f"{f(r['knee'], 0)} | {f(r['reach'], 3)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
