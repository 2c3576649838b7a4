"""Render one frame of a retargeted walking motion from one rig camera to a PNG (for the README).

    python scripts/render_walk_frame.py [--bvh FILE.bvh | --procedural] [--cam cam1] [--frame N] [--out PNG]

The motion is a BVH walk (default: the CMU "start walk stop" clip in ``../shared/data/bvh``
when present) read with :func:`totalcap.sim.formats.bvh.read_bvh`, retargeted onto the default humanoid
with :func:`totalcap.sim.studio.retarget.prepare_motion` (60 fps, grounded) and moved horizontally so
that its mean root position is over the capture volume's centre. By default the
frame is the one with the longest stride along the direction of travel while walking
upright, and the camera the one seeing the walk most from the side. Without a BVH
file (or with ``--procedural``) the procedural gait :func:`totalcap.sim.studio.motions.walking` is used (seed 0). The image is a regular RGB
render (``mujoco.Renderer``) through the MuJoCo camera of the default 8-camera rig
(:func:`totalcap.sim.studio.rig.default_rig`; radial distortion is not rendered), IMU sites shown.
With ``--body mesh`` (the default, what ``generate`` draws) the capsules are hidden and the default
shape's Anny mesh in garments drawn from ``--seed`` is painted over the render (triangles far to
near, head-light shading, lens term included), with the IMUs on its skin as orange squares.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DEFAULT_BVH = ROOT.parent / "shared" / "data" / "bvh" / "cmu_131_01_start_walk_stop.bvh"


def walking_motion(bvh: Path | None, skeleton):
    import numpy as np

    from totalcap.sim.studio.sources import load_motion

    motion, _ = load_motion("procedural:walking" if bvh is None else bvh, skeleton, seed=0, seconds=10.0)
    shift = np.array([*motion.root_pos[:, :2].mean(0), 0.0])
    return replace(motion, root_pos=motion.root_pos - shift)


def _garment_layer(body, sex, seed: int):
    import numpy as np

    from totalcap.sim.studio.garments import GarmentLayer, sample_garment

    return GarmentLayer(body, sample_garment(np.random.default_rng(seed), sex), fps=60.0)


def _pose(hum, body, data):
    """The joints' global rotations, the root and the skinned vertices in ``data``."""
    from totalcap.sim.studio.subject_body import MeshSilhouettes

    gq, root = MeshSilhouettes(hum, [], body).global_pose(data)
    return gq, root, body.pose(gq[None], root[None])[0]


def _paint(rgb, cam, body, spec, surfaces, hum, data):
    """``rgb`` with the shaded clothed mesh painted over it and the IMU sites facing ``cam``."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import PolyCollection
    from PIL import Image

    sys.path.insert(0, str(ROOT / "scripts"))
    from render_garments_figure import COLOURS, face_colours, shaded

    colours = [face_colours(body, spec)] + [np.array(COLOURS["skirt"])] * (spec.bottom == "skirt")
    colours += [np.array(COLOURS["hair"])] * (len(surfaces) - len(colours))
    polys, col = shaded(cam, surfaces, colours)
    H, W = rgb.shape[:2]
    fig = plt.figure(figsize=(W / 100, H / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(rgb, interpolation="nearest")
    ax.add_collection(PolyCollection(polys, facecolors=col, edgecolors="none", antialiased=False))
    sites = np.array([data.site_xpos[i] for i in hum.site_ids.values()])
    normals = np.array([data.site_xmat[i].reshape(3, 3)[:, 2] for i in hum.site_ids.values()])
    facing = np.einsum("sc,sc->s", normals, cam.center - sites) > 0
    uv, _ = cam.project(sites[facing])
    ax.scatter(uv[:, 0], uv[:, 1], s=18, marker="s", c=[(1.0, 0.55, 0.0)], edgecolors="black", linewidths=0.5)
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.axis("off")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    buf.seek(0)
    return np.array(Image.open(buf).convert("RGB"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bvh", type=Path, default=DEFAULT_BVH if DEFAULT_BVH.is_file() else None)
    ap.add_argument("--procedural", action="store_true", help="use totalcap.sim.studio.motions.walking even if a BVH is there")
    ap.add_argument("--cam", default=None, help="rig camera (default: the one seeing the walk most from the side)")
    ap.add_argument("--frame", type=int, default=None, help="frame at 60 fps (default: the longest stride)")
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "walk_frame.png")
    ap.add_argument("--body", choices=("mesh", "capsules"), default="mesh")
    ap.add_argument("--seed", type=int, default=3, help="the garments' seed (--body mesh)")
    args = ap.parse_args(argv)
    if args.procedural:
        args.bvh = None

    import totalcap.sim  # noqa: F401  (sets MUJOCO_GL=egl before mujoco is imported)
    import cv2
    import mujoco

    from totalcap.sim.core.errors import atomic_path
    from totalcap.sim.studio.humanoid import IMU_SITE_GROUP, compile_humanoid
    from totalcap.sim.studio.playback import iter_playback
    from totalcap.sim.studio.rig import default_rig

    import numpy as np

    cams = default_rig(args.width, args.height)
    hum = compile_humanoid(cameras=cams)
    body = None
    if args.body == "mesh":
        from totalcap.sim.studio.body_mesh import fit_phenotype
        from totalcap.sim.studio.body_physics import humanoid_overrides

        body = fit_phenotype(hum.skeleton, hum.shape.mass, hum.shape.sex)
        hum = compile_humanoid(cameras=cams, **humanoid_overrides(body, hum.shape, hum.skeleton, inertials=False))
    motion = walking_motion(args.bvh, hum.skeleton)
    pos, _ = motion.fk()
    sk = motion.skeleton
    T = motion.num_frames
    k = np.arange(T)
    lo, hi = np.maximum(0, k - 10), np.minimum(T - 1, k + 10)
    vel = (motion.root_pos[hi, :2] - motion.root_pos[lo, :2]) / np.maximum(hi - lo, 1)[:, None] * motion.fps
    speed = np.linalg.norm(vel, axis=1)
    heading = vel / np.maximum(speed, 1e-9)[:, None]
    if args.frame is None:   # the longest stride along the direction of travel, walking upright
        feet = pos[:, sk.index("LeftFoot"), :2] - pos[:, sk.index("RightFoot"), :2]
        upright = motion.root_pos[:, 2] >= 0.97 * np.median(motion.root_pos[:, 2])
        stride = np.abs(np.sum(feet * heading, axis=1)) * (speed >= 0.5 * speed.max()) * upright
        frame = int(np.argmax(stride))
    else:
        frame = args.frame
    if not 0 <= frame < T:
        ap.error(f"--frame must be in [0, {T})")
    if args.cam is None:
        walk = heading[frame]
        def sideness(c):
            view = pos[frame, 0, :2] - c.center[:2]
            view = view / np.linalg.norm(view)
            return abs(walk[0] * view[1] - walk[1] * view[0])
        args.cam = max(cams, key=sideness).name
    motion = motion.slice(max(0, frame - 2), frame + 3)      # a few frames around it for the differences
    i0 = min(frame, 2)
    renderer = mujoco.Renderer(hum.model, args.height, args.width)
    opt = mujoco.MjvOption()
    opt.sitegroup[IMU_SITE_GROUP] = int(body is None)
    opt.geomgroup[1] = int(body is None)        # the capsules
    layer = None if body is None else _garment_layer(body, hum.shape.sex, args.seed)
    for i, data in iter_playback(hum, motion):
        if layer is not None:
            gq, root, verts = _pose(hum, body, data)
            surfaces = layer.step(gq, root, verts, merge=False)
        if i == i0:
            renderer.update_scene(data, camera=args.cam, scene_option=opt)
            rgb = renderer.render()
            if layer is not None:
                cam = next(c for c in cams if c.name == args.cam)
                rgb = _paint(rgb, cam, body, layer.spec, surfaces, hum, data)
            break
    renderer.close()
    with atomic_path(args.out, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise RuntimeError(f"could not write {tmp}")
    src = args.bvh.name if args.bvh else "totalcap.sim.studio.motions.walking"
    print(f"wrote {args.out} ({src}, frame {frame}, {args.cam}, {args.width}x{args.height})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
