"""Timings kept out of the test suite, each as a ratio against a baseline run in the same process.

- silhouettes: ``SilhouetteRenderer.render`` (8 cameras, body masks) against a bare
  ``mujoco.Renderer`` segmentation render of the same model, cameras and pose;
- BVH read: ``read_bvh`` of the CMU walk (parse, unit and up-axis detection, FK-ready motion)
  against ``numpy.loadtxt`` of the same MOTION numbers.

    python benchmarks/bench_timings.py [--repeats 5] [--resolution 480x270] [--bvh FILE.bvh]

Prints milliseconds and ratios; asserts nothing (a shared machine's load moves both sides of a
ratio together, not its absolute numbers).
"""
from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from totalcap.sim.formats.bvh import read_bvh  # noqa: E402
from totalcap.sim.studio.humanoid import compile_humanoid  # noqa: E402
from totalcap.sim.studio.render import SilhouetteRenderer  # noqa: E402
from totalcap.sim.studio.rig import default_rig  # noqa: E402

CMU = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh" / "cmu_131_01_start_walk_stop.bvh"


def _best(fn, repeats: int) -> float:
    """Least wall time of ``repeats`` calls of ``fn`` after one warm-up call (seconds)."""
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def render_timing(w: int, h: int, repeats: int) -> tuple[float, float]:
    """(SilhouetteRenderer, bare segmentation render) seconds per camera for one pose."""
    cams = default_rig(w, h)
    hum = compile_humanoid(cameras=cams)
    data = mujoco.MjData(hum.model)
    mujoco.mj_forward(hum.model, data)
    with SilhouetteRenderer(hum.model, cams, list(hum.body_geom_ids)) as sil:
        ours = _best(lambda: sil.render(data), repeats) / len(cams)
    bare_r = mujoco.Renderer(hum.model, height=h, width=w)
    bare_r.enable_segmentation_rendering()

    def bare():
        for c in cams:
            bare_r.update_scene(data, camera=c.name)
            bare_r.render()
    bare_s = _best(bare, repeats) / len(cams)
    bare_r.close()
    return ours, bare_s


def bvh_timing(path: Path, repeats: int) -> tuple[float, float]:
    """(read_bvh, numpy.loadtxt of the MOTION block) seconds for one file."""
    lines = path.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip().upper().startswith("FRAME TIME")) + 1
    numbers = "\n".join(lines[start:])
    ours = _best(lambda: read_bvh(path), repeats)
    base = _best(lambda: np.loadtxt(io.StringIO(numbers)), repeats)
    return ours, base


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--resolution", default="480x270")
    ap.add_argument("--bvh", type=Path, default=CMU)
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.resolution.lower().split("x"))
    ours, bare = render_timing(w, h, a.repeats)
    print(f"silhouettes {w}x{h}: SilhouetteRenderer {ours * 1e3:7.2f} ms/camera, bare mujoco.Renderer "
          f"segmentation {bare * 1e3:7.2f} ms/camera, ratio {ours / bare:.2f}")
    if a.bvh.is_file():
        ours, base = bvh_timing(a.bvh, a.repeats)
        print(f"BVH read {a.bvh.name}: read_bvh {ours * 1e3:7.1f} ms, numpy.loadtxt of its numbers "
              f"{base * 1e3:7.1f} ms, ratio {ours / base:.2f}")
    else:
        print(f"BVH read: skipped, {a.bvh} not found (../shared/data absent)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
