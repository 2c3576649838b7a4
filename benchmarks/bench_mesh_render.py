"""Cost per frame of the mesh body's silhouettes against the bare 8-camera segmentation render.

mesh: what ``generate --body mesh`` does per frame, :class:`totalcap.sim.studio.subject_body.MeshSilhouettes`
``.render(data)``: the global pose from MuJoCo's data, :meth:`totalcap.sim.studio.body_mesh.BodyMesh.pose`
(one frame at a time) and :func:`totalcap.sim.studio.mesh_render.rasterize_silhouette` on each of the
8 default cameras; clothed: the same with a garment layer drawn from ``--garment-seed``
(:mod:`totalcap.sim.studio.garments`: the clothed surface drawn instead of the body). bare: ``mujoco.Renderer`` with segmentation on, the capsule humanoid of the same
shape, the same 8 cameras and the same frames (``mj_kinematics`` only). capsules: what
``generate --body capsules`` does, :class:`totalcap.sim.studio.render.SilhouetteRenderer` ``.render(data)``
(segmentation, table decoding, the lens remap). The references are measured before and after the
mesh run in the same process to average out the load of a shared machine. No matte noise in any
(the same :class:`totalcap.sim.studio.render.MatteNoiser` follows each in ``generate``).

    python benchmarks/bench_mesh_render.py [--frames 60] [--resolution 480x270] [--shape default] [--garment-seed 0]

Prints the costs and the ratios (the issue's target for the mesh body: <= 1.5 x bare).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from totalcap.sim.studio.body_mesh import fit_phenotype  # noqa: E402
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid  # noqa: E402
from totalcap.sim.studio.mesh_render import rasterize_silhouette  # noqa: E402
from totalcap.sim.studio.playback import motion_to_qpos  # noqa: E402
from totalcap.sim.studio.render import SilhouetteRenderer  # noqa: E402
from totalcap.sim.studio.garments import GarmentLayer, sample_garment  # noqa: E402
from totalcap.sim.studio.subject_body import MeshSilhouettes  # noqa: E402
from totalcap.sim.studio.rig import default_rig  # noqa: E402
from totalcap.sim.studio.sources import load_motion  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--resolution", default="480x270")
    ap.add_argument("--shape", default="default", choices=sorted(SUBJECT_SHAPES))
    ap.add_argument("--garment-seed", type=int, default=0)
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.resolution.lower().split("x"))
    shape = SUBJECT_SHAPES[a.shape]
    rig = default_rig(w, h)
    hum = compile_humanoid(shape, cameras=rig)
    # the frames after the library's 1 s T-pose and the start of the walk
    motion, _ = load_motion("procedural:walking1", hum.skeleton, seconds=a.frames / 60.0 + 1.5)
    qpos = motion_to_qpos(hum, motion)[90:90 + a.frames]
    n = len(qpos)
    data = mujoco.MjData(hum.model)
    r = mujoco.Renderer(hum.model, height=h, width=w)
    r.enable_segmentation_rendering()

    def bare_run() -> np.ndarray:
        t0 = np.array([time.perf_counter(), time.process_time()])
        for i in range(n):
            data.qpos[:] = qpos[i]
            mujoco.mj_kinematics(hum.model, data)
            for cam in rig:
                r.update_scene(data, camera=cam.name)
                r.render()
        return (np.array([time.perf_counter(), time.process_time()]) - t0) / n

    t0 = time.perf_counter()
    body = fit_phenotype(hum.skeleton, shape.mass, shape.sex)
    t_fit = time.perf_counter() - t0
    mesh_r = MeshSilhouettes(hum, rig, body)
    spec = sample_garment(np.random.default_rng(a.garment_seed), shape.sex)
    clothed_r = MeshSilhouettes(hum, rig, body, GarmentLayer(body, spec, 60.0))
    caps_r = SilhouetteRenderer(hum.model, rig, hum.body_geom_ids)

    def run(renderer) -> np.ndarray:
        """(wall, CPU) seconds per frame."""
        t0 = np.array([time.perf_counter(), time.process_time()])
        for i in range(n):
            data.qpos[:] = qpos[i]
            mujoco.mj_kinematics(hum.model, data)
            renderer.render(data)
        return (np.array([time.perf_counter(), time.process_time()]) - t0) / n

    bare_run()  # warm up
    run(caps_r)
    before, caps_before = bare_run(), run(caps_r)
    mesh = run(mesh_r)
    clothed = run(clothed_r)
    caps_after, after = run(caps_r), bare_run()
    bare, caps = 0.5 * (before + after), 0.5 * (caps_before + caps_after)
    v = mesh_r.body.pose(*(x[None] for x in mesh_r.global_pose(data)))[0]
    t0 = time.perf_counter()
    for cam in rig:
        rasterize_silhouette(cam, v, body.faces)
    t_raster = time.perf_counter() - t0
    r.close()
    caps_r.close()
    print(f"{n} frames of procedural:walking1, shape {a.shape}, 8 cameras at {w}x{h}; fit_phenotype {t_fit:.2f} s; "
          f"ms/frame wall (CPU)")
    print(f"mesh (MeshSilhouettes.render):         {mesh[0] * 1e3:8.1f} ({mesh[1] * 1e3:.1f})  (rasterizing, "
          f"last frame: {t_raster * 1e3:.1f})")
    print(f"clothed ({spec.top}, {spec.bottom}, hair {spec.hair}): {clothed[0] * 1e3:8.1f} ({clothed[1] * 1e3:.1f})")
    print(f"bare mujoco.Renderer segmentation:     {bare[0] * 1e3:8.1f} ({bare[1] * 1e3:.1f})  "
          f"({before[0] * 1e3:.1f} before, {after[0] * 1e3:.1f} after)")
    print(f"capsules (SilhouetteRenderer.render):  {caps[0] * 1e3:8.1f} ({caps[1] * 1e3:.1f})  "
          f"({caps_before[0] * 1e3:.1f} before, {caps_after[0] * 1e3:.1f} after)")
    print(f"ratio mesh / bare: {mesh[0] / bare[0]:.2f} wall, {mesh[1] / bare[1]:.2f} CPU  (target <= 1.5); "
          f"mesh / capsules: {mesh[0] / caps[0]:.2f} wall, {mesh[1] / caps[1]:.2f} CPU")
    print(f"ratio clothed / bare: {clothed[0] / bare[0]:.2f} wall, {clothed[1] / bare[1]:.2f} CPU  (target <= 1.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
