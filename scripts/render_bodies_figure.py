"""Render ``docs/bodies_mesh_vs_capsules.png``: the Anny mesh body against the capsule mannequin.

For five named shapes, one frame ~2 s into the procedural 'walking1' motion seen by one camera of
the default rig: white where both silhouettes cover the pixel, red where only the mesh does, blue
where only the capsules do. Each panel is cropped around the subject and titled with the
fitted phenotype and the mesh's volume per kilogram.

    python scripts/render_bodies_figure.py [--out docs] [--camera cam1] [--width 960 --height 540]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import totalcap.sim  # noqa: E402,F401  - first: headless GL before MuJoCo loads
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from totalcap.sim.core.errors import atomic_path  # noqa: E402
from totalcap.sim.core.skeleton import forward_kinematics  # noqa: E402
from totalcap.sim.studio.body_mesh import fit_phenotype  # noqa: E402
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid  # noqa: E402
from totalcap.sim.studio.mesh_render import rasterize_silhouette  # noqa: E402
from totalcap.sim.studio.playback import motion_to_qpos  # noqa: E402
from totalcap.sim.studio.render import SilhouetteRenderer  # noqa: E402
from totalcap.sim.studio.rig import default_rig  # noqa: E402
from totalcap.sim.studio.sources import load_motion  # noqa: E402

SHAPES = ("petite_slim", "average_female", "athletic_male", "heavy_male", "tall_slim")


def panel(name: str, cam, frame: int) -> tuple[np.ndarray, str]:
    """The RGB comparison image of shape ``name`` (cropped) and its title."""
    shape = SUBJECT_SHAPES[name]
    hum = compile_humanoid(shape, cameras=[cam])
    motion, _ = load_motion("procedural:walking1", hum.skeleton, seconds=4.0)
    k = min(frame, len(motion.root_pos) - 1)
    d = mujoco.MjData(hum.model)
    d.qpos[:] = motion_to_qpos(hum, motion)[k]
    mujoco.mj_forward(hum.model, d)
    with SilhouetteRenderer(hum.model, [cam], hum.body_geom_ids) as r:
        caps = r.render(d)[0] > 127
    body = fit_phenotype(hum.skeleton, shape.mass, shape.sex)
    _, gq = forward_kinematics(hum.skeleton, motion.root_pos[k:k + 1], motion.local_quat[k:k + 1])
    mesh = rasterize_silhouette(cam, body.pose(gq, motion.root_pos[k:k + 1])[0], body.faces)
    img = np.zeros(mesh.shape + (3,))
    img[mesh & caps] = 1.0
    img[mesh & ~caps] = (0.9, 0.2, 0.2)
    img[~mesh & caps] = (0.2, 0.4, 0.95)
    rows, cols = np.nonzero(mesh | caps)
    pad = 6
    crop = img[max(rows.min() - pad, 0):rows.max() + pad, max(cols.min() - pad, 0):cols.max() + pad]
    ph = body.phenotype
    title = (f"{name} ({shape.height:.2f} m, {shape.mass:.0f} kg)\nmesh {body.volume_l() / shape.mass:.2f} L/kg; "
             f"weight {ph['weight']:.2f} muscle {ph['muscle']:.2f} height {ph['height']:.2f}")
    return crop, title


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs"))
    ap.add_argument("--camera", default="cam1")
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--frame", type=int, default=120)
    args = ap.parse_args(argv)
    cam = next(c for c in default_rig(args.width, args.height) if c.name == args.camera)
    fig, axes = plt.subplots(1, len(SHAPES), figsize=(3.2 * len(SHAPES), 5.2), dpi=100)
    for ax, name in zip(axes, SHAPES):
        img, title = panel(name, cam, args.frame)
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"Anny mesh (red) vs capsule mannequin (blue), both white; {args.camera} at "
                 f"{args.width}x{args.height}, walking1 frame {args.frame}", fontsize=10)
    fig.tight_layout()
    path = Path(args.out) / "bodies_mesh_vs_capsules.png"
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
