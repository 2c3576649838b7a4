"""Kinematic ground contact on stress cases: penetration and skate before and after planting.

    python scripts/ground_contact_stress.py clips        # the shared BVH clips, default shape
    python scripts/ground_contact_stress.py shapes       # ... on the other SUBJECT_SHAPES
    python scripts/ground_contact_stress.py dance        # a synthetic 51 s 'dance' (below)
    python scripts/ground_contact_stress.py procedural   # the procedural library, 20 s, seed 0

One line per case: frames, deepest penetration of any body geom (mm; also outside the stretches
where the motion sits or kneels, which are not planted), foot skate (of the points touching the
floor, :func:`totalcap.sim.studio.playback.contact_foot_skate`) and the low-foot slide (the 3 cm
heuristic, :func:`~totalcap.sim.studio.playback.foot_skate`), mm per contact phase, before -> after
:func:`totalcap.sim.studio.ground_contact.plant_motion`, and the sit/kneel stretches (s). The
synthetic dance is the shared clips twice, each time-warped (0.7-1.5x its speed), joined by
0.3 s crossfades (each clip's last 0.3 s blended with the next one's first, root and pose, so the
root's velocity changes smoothly). ``TOTALCAP_SHARED`` names the shared folder (default: beside the repository).
Figures: docs/motion_intake.md.
"""
from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.ground_contact import plant_motion
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid
from totalcap.sim.studio.motions import library
from totalcap.sim.studio.playback import (contact_foot_skate, foot_points, foot_skate, ground_penetration,
                                          iter_playback)
from totalcap.sim.studio.retarget import resample
from totalcap.sim.studio.sources import load_motion

SHARED_BVH = Path(os.environ.get("TOTALCAP_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "data" / "bvh"
WARPS = ((1.3, 0.8, 1.5, 1.0), (0.7, 1.4, 1.0, 1.2))


def quality(hum, m) -> tuple[np.ndarray, float, float]:
    """``(penetration (T,) mm, foot skate mm, low-foot slide mm)`` of the kinematic playback."""
    pen, feet = np.empty(m.num_frames), np.empty((m.num_frames, 4, 3))
    for i, d in iter_playback(hum, m):
        pen[i] = ground_penetration(hum, d)
        feet[i] = foot_points(hum, d)
    return pen, contact_foot_skate(feet, m.fps), foot_skate(feet, m.fps)


def row(label: str, hum, m) -> None:
    p0, s0, t0 = quality(hum, m)
    pm = plant_motion(hum, m)
    p1, s1, t1 = quality(hum, pm)
    g = pm.meta["ground_contact"]
    rest = np.zeros(m.num_frames, bool)
    for r in g["floor_contact"]:
        rest[int(round(r["start_s"] * m.fps)):int(round(r["end_s"] * m.fps)) + 1] = True
    elsewhere = p1[~rest].max() if (~rest).any() else 0.0
    stretches = [(r["part"], r["start_s"], r["end_s"]) for r in g["floor_contact"]]
    print(f"{label:40s} {m.num_frames:5d}  penetration {p0.max():5.1f} -> {p1.max():5.1f} (elsewhere "
          f"{elsewhere:4.1f})  foot skate {s0:5.1f} -> {s1:5.1f}  low-foot slide {t0:5.1f} -> {t1:5.1f}  "
          f"swing lift {g['swing_lift_max_mm']:4.1f}  {stretches}",
          flush=True)


def clips() -> list[Path]:
    out = sorted(SHARED_BVH.glob("*.bvh"))
    if not out:
        sys.exit(f"no BVH files in {SHARED_BVH}")
    return out


def dance(hum):
    """The synthetic dance on ``hum``'s skeleton, 60 fps."""
    parts = []
    for warps in WARPS:
        for c, w in zip(clips(), warps):
            m, _ = load_motion(c, hum.skeleton)
            parts.append(resample(replace(m, fps=60.0 * w), 60.0))
    root, lq = parts[0].root_pos, parts[0].local_quat
    n = 18                                                   # 0.3 s crossfades
    w = np.linspace(0.0, 1.0, n)
    w = w * w * (3.0 - 2.0 * w)
    for p in parts[1:]:
        # overlap the last n frames with the next part's first n, the next part moved so that
        # its first frame stands where the overlap starts: positions and velocities blend
        r = p.root_pos - [p.root_pos[0, 0] - root[-n, 0], p.root_pos[0, 1] - root[-n, 1], 0.0]
        blend_r = (1 - w[:, None]) * root[-n:] + w[:, None] * r[:n]
        blend_q = np.stack([cv.quat_slerp(a, b, np.full(len(a), x))
                            for a, b, x in zip(cv.quat_fix_sign(lq[-n:], axis=0), p.local_quat[:n], w)])
        root = np.concatenate([root[:-n], blend_r, r[n:]])
        lq = np.concatenate([lq[:-n], blend_q, p.local_quat[n:]])
    return replace(parts[0], root_pos=root, local_quat=cv.quat_fix_sign(lq, axis=0),
                   name="synthetic_dance", meta={})


def main(what: str) -> None:
    if what in ("clips", "shapes"):
        for name in (["default"] if what == "clips" else [s for s in SUBJECT_SHAPES if s != "default"]):
            hum = compile_humanoid(SUBJECT_SHAPES[name], floor=True)
            for c in clips():
                row(f"{name} {c.stem[:28]}", hum, load_motion(c, hum.skeleton)[0])
    elif what == "dance":
        for name in ("default", "petite_slim", "tall_slim", "heavy_male"):
            hum = compile_humanoid(SUBJECT_SHAPES[name], floor=True)
            row(f"synthetic dance on {name}", hum, dance(hum))
    elif what == "procedural":
        hum = compile_humanoid(floor=True)
        for name, m in library(0, 20.0, hum.skeleton).items():
            row(f"procedural:{name} (20 s, seed 0)", hum, m)
    else:
        sys.exit(f"expected clips, shapes, dance or procedural, not {what!r}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "clips")
