"""Render ``docs/bodies_subjects.png``: several subjects (shapes × garments) as silhouettes.

Five named shapes (Anny bodies fitted by ``fit_phenotype``), each in two garments drawn by
``sample_garment`` (seeded, each shape's sex), at one frame of the procedural 'walking1' motion
seen by one camera of the default rig. The garment layer is stepped through every frame up to
the one shown, so the cloth, skirt and hair springs carry the motion. White: the naked body;
blue: the clothed body's cloth (shirt, trousers, shoes, hair on the scalp); purple: a skirt;
brown: hair volumes. Each panel is cropped around the subject and titled with its garment.

    python scripts/render_garments_figure.py [--out docs] [--camera cam1] [--frame 120] [--seed 24]
"""
from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from totalcap.sim.core.errors import atomic_path  # noqa: E402
from totalcap.sim.core.skeleton import forward_kinematics  # noqa: E402
from totalcap.sim.studio.body_mesh import fit_phenotype  # noqa: E402
from totalcap.sim.studio.garments import GarmentLayer, GarmentSpec, coverage, sample_garment  # noqa: E402
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES  # noqa: E402
from totalcap.sim.studio.mesh_render import front_faces  # noqa: E402
from totalcap.sim.studio.rig import default_rig  # noqa: E402
from totalcap.sim.studio.sources import load_motion  # noqa: E402

SHAPES = ("petite_slim", "average_female", "athletic_male", "heavy_male", "tall_slim")
COLOURS = {"skin": (0.93, 0.8, 0.7), "top": (0.3, 0.5, 0.9), "bottom": (0.25, 0.3, 0.45), "shoes": (0.15, 0.15, 0.15),
           "hair": (0.45, 0.28, 0.12), "skirt": (0.6, 0.3, 0.7)}


def describe(spec: GarmentSpec) -> str:
    top = "no top" if spec.top == "none" else f"{spec.top} {spec.top_thickness * 100:.1f} cm"
    bottom = f"{spec.bottom} {spec.bottom_thickness * 100:.1f} cm, hem {spec.bottom_length:.2f}"
    hair = "no hair" if spec.hair == "none" else f"{spec.hair} hair {spec.hair_size * 100:.0f} cm"
    return f"{top}; {bottom}\n{hair}; loose {spec.top_looseness:.1f}/{spec.bottom_looseness:.1f}"


def face_colours(body, spec: GarmentSpec) -> np.ndarray:
    """``(F, 3)`` base colour of each body triangle: the garment region thickest over it (its
    corners' mean), or skin."""
    cov = coverage(body, spec)
    size = {"top": spec.top_thickness, "bottom": spec.bottom_thickness, "shoes": spec.shoe_thickness,
            "hair": max(spec.hair_size if spec.hair == "short" else 0.012, 1e-3) * (spec.hair != "none")}
    names = list(size)
    t = np.stack([cov[n][body.faces].mean(1) * size[n] for n in names], 1)
    pal = np.array([COLOURS[n] for n in names])
    return np.where((t.max(1) > 1e-3)[:, None], pal[t.argmax(1)], np.array(COLOURS["skin"]))


def shaded(cam, surfaces, colours) -> tuple[np.ndarray, np.ndarray]:
    """Front-facing triangles of all ``surfaces`` projected by ``cam``, far to near (a painter's
    order), each with its colour times a head-light Lambert term: ``(n, 3, 2)`` pixels, ``(n, 3)`` RGB."""
    polys, rgb, depth = [], [], []
    for (v, f, _), col in zip(surfaces, colours):
        keep = front_faces(cam, v, f)
        uv, _ = cam.project(v)
        a, b, c = v[f[keep, 0]], v[f[keep, 1]], v[f[keep, 2]]
        n = np.cross(b - a, c - a)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        centre = (a + b + c) / 3.0
        to_cam = cam.center - centre
        dist = np.linalg.norm(to_cam, axis=1)
        lam = np.einsum("fc,fc->f", n, to_cam) / dist
        polys.append(uv[f[keep]])
        rgb.append(np.broadcast_to(col, (len(f), 3))[keep] * (0.35 + 0.65 * lam)[:, None])
        depth.append(dist)
    order = np.argsort(-np.concatenate(depth), kind="stable")
    return np.concatenate(polys)[order], np.clip(np.concatenate(rgb)[order], 0, 1)


def panel(body, spec: GarmentSpec, gq, root, cam, frame: int):
    """The shaded triangles of ``body`` in ``spec`` at ``frame`` (the layer stepped from frame 0)."""
    layer = GarmentLayer(body, spec, fps=60.0)
    verts = body.pose(gq[:frame + 1], root[:frame + 1])
    for t in range(frame + 1):
        surfaces = layer.step(gq[t], root[t], verts[t], merge=False)
    colours = [face_colours(body, spec)] + [np.array(COLOURS["skirt"])] * (spec.bottom == "skirt")
    colours += [np.array(COLOURS["hair"])] * (len(surfaces) - len(colours))
    return shaded(cam, surfaces, colours)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs"))
    ap.add_argument("--camera", default="cam1")
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--frame", type=int, default=120)
    ap.add_argument("--seed", type=int, default=24)
    args = ap.parse_args(argv)
    cam = next(c for c in default_rig(args.width, args.height) if c.name == args.camera)
    rng = np.random.default_rng(args.seed)
    panels = []
    for name in SHAPES:
        shape = SUBJECT_SHAPES[name]
        sk = shape.skeleton()
        body = fit_phenotype(sk, shape.mass, shape.sex)
        motion, _ = load_motion("procedural:walking1", sk, seconds=args.frame / 60.0 + 0.5)
        k = min(args.frame, len(motion.root_pos) - 1)
        _, gq = forward_kinematics(sk, motion.root_pos[:k + 1], motion.local_quat[:k + 1])
        for _ in range(2):
            spec = sample_garment(rng, shape.sex)
            panels.append((name, shape, spec, panel(body, spec, gq, motion.root_pos, cam, k)))
    half = max(np.ptp(p[3][0][..., 0]) for p in panels) / 2 + 12
    fig, axes = plt.subplots(2, len(SHAPES), figsize=(3.0 * len(SHAPES), 11.0), dpi=100)
    for i, (name, shape, spec, (polys, rgb)) in enumerate(panels):
        ax = axes[i % 2, i // 2]
        ax.add_collection(PolyCollection(polys, facecolors=rgb, edgecolors="none", antialiased=False))
        c = polys[..., 0].mean()
        ax.set_xlim(c - half, c + half)
        ax.set_ylim(polys[..., 1].max() + 10, polys[..., 1].min() - 10)
        ax.set_aspect("equal")
        ax.set_facecolor("black")
        ax.set_title(f"{name} ({shape.sex}, {shape.height:.2f} m, {shape.mass:.0f} kg)\n{describe(spec)}", fontsize=7.5)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"Anny bodies in sampled garments (seed {args.seed}): skin, top (blue), bottom (slate), skirt "
                 f"(purple), shoes, hair (brown); {args.camera} at {args.width}x{args.height}, "
                 f"walking1 frame {args.frame}", fontsize=10)
    fig.tight_layout()
    path = Path(args.out) / "bodies_subjects.png"
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    buf.seek(0)
    with atomic_path(path, suffix=".png") as tmp:  # a 192-colour palette: half the bytes
        Image.open(buf).convert("RGB").quantize(192).save(tmp, format="png", optimize=True)
    plt.close(fig)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
