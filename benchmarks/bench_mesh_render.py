"""Cost per frame of the mesh body's silhouettes against the bare 8-camera segmentation render.

mesh: :meth:`totalcap.sim.studio.body_mesh.BodyMesh.pose` (one frame at a time) plus
:func:`totalcap.sim.studio.mesh_render.rasterize_silhouette` on each of the 8 default cameras.
bare: ``mujoco.Renderer`` with segmentation on, the capsule humanoid of the same shape, the same 8
cameras and the same frames (``mj_kinematics`` only), measured before and after the mesh run in
the same process to average out the load of a shared machine. No matte noise in either.

    python benchmarks/bench_mesh_render.py [--frames 60] [--resolution 480x270] [--shape default]

Prints both costs and their ratio (the issue's target for the mesh body: <= 1.5).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)
import mujoco  # noqa: E402

from totalcap.sim.core.skeleton import forward_kinematics  # noqa: E402
from totalcap.sim.studio.body_mesh import fit_phenotype  # noqa: E402
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid  # noqa: E402
from totalcap.sim.studio.mesh_render import rasterize_silhouette  # noqa: E402
from totalcap.sim.studio.playback import motion_to_qpos  # noqa: E402
from totalcap.sim.studio.rig import default_rig  # noqa: E402
from totalcap.sim.studio.sources import load_motion  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--resolution", default="480x270")
    ap.add_argument("--shape", default="default", choices=sorted(SUBJECT_SHAPES))
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.resolution.lower().split("x"))
    shape = SUBJECT_SHAPES[a.shape]
    rig = default_rig(w, h)
    hum = compile_humanoid(shape, cameras=rig)
    motion, _ = load_motion("procedural:walking1", hum.skeleton, seconds=a.frames / 60.0 + 0.5)
    n = min(a.frames, len(motion.root_pos))
    qpos = motion_to_qpos(hum, motion)[:n]
    data = mujoco.MjData(hum.model)
    r = mujoco.Renderer(hum.model, height=h, width=w)
    r.enable_segmentation_rendering()

    def bare_run() -> float:
        t0 = time.perf_counter()
        for i in range(n):
            data.qpos[:] = qpos[i]
            mujoco.mj_kinematics(hum.model, data)
            for cam in rig:
                r.update_scene(data, camera=cam.name)
                r.render()
        return (time.perf_counter() - t0) / n

    t0 = time.perf_counter()
    body = fit_phenotype(hum.skeleton, shape.mass, shape.sex)
    t_fit = time.perf_counter() - t0
    _, gq = forward_kinematics(hum.skeleton, motion.root_pos[:n], motion.local_quat[:n])
    root = motion.root_pos[:n]

    def mesh_run() -> float:
        t0 = time.perf_counter()
        for i in range(n):
            v = body.pose(gq[i:i + 1], root[i:i + 1])[0]
            for cam in rig:
                rasterize_silhouette(cam, v, body.faces)
        return (time.perf_counter() - t0) / n

    bare_run()  # warm up
    before = bare_run()
    mesh = mesh_run()
    after = bare_run()
    bare = 0.5 * (before + after)
    r.close()
    print(f"{n} frames of procedural:walking1, shape {a.shape}, 8 cameras at {w}x{h}; fit_phenotype {t_fit:.2f} s")
    print(f"mesh (pose + rasterize):            {mesh * 1e3:8.1f} ms/frame")
    print(f"bare mujoco.Renderer segmentation:  {bare * 1e3:8.1f} ms/frame  ({before * 1e3:.1f} before, "
          f"{after * 1e3:.1f} after)")
    print(f"ratio mesh / bare: {mesh / bare:.2f}  (target <= 1.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
