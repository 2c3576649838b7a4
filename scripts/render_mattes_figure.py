"""Render the README figures ``docs/mattes_clean.png`` and ``docs/mattes_noisy.png``:
the 8 mattes of one frame of the default humanoid seen by the default rig, clean and with
the 'default' matte noise. The body is what ``generate`` draws by default: the default shape's
Anny mesh in garments drawn from ``--seed`` (``--body capsules``: the capsule mannequin).

    python scripts/render_mattes_figure.py [--out docs] [--width 640 --height 360] [--seed 0] [--body mesh|capsules]

The frame is taken ~2 s into the procedural 'walking1' motion when :mod:`totalcap.sim.studio.motions` provides
it, else the humanoid is posed mid-stride by hand. Deterministic for a given seed.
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
from totalcap.sim.studio.humanoid import compile_humanoid  # noqa: E402
from totalcap.sim.studio.render import MATTE_PRESETS, MatteNoiser, SilhouetteRenderer  # noqa: E402
from totalcap.sim.studio.rig import default_rig  # noqa: E402


def _frame(hum, seed: int) -> mujoco.MjData:
    """A walking frame of the humanoid (data after mj_forward)."""
    d = mujoco.MjData(hum.model)
    try:
        from totalcap.sim.studio.playback import motion_to_qpos
        from totalcap.sim.studio.sources import load_motion

        motion = load_motion("procedural:walking1", hum.skeleton, seed=seed, seconds=4.0)[0]
        qpos = motion_to_qpos(hum, motion)
        d.qpos[:] = qpos[min(120, len(qpos) - 1)]
    except Exception as e:  # noqa: BLE001 - the motion library is optional for this figure
        print(f"(no procedural motion: {e}; posing by hand)")
        from totalcap.sim.core.conventions import rotvec_to_quat
        mujoco.mj_resetData(hum.model, d)
        pose = {"LeftUpLeg": [0, -0.35, 0], "RightUpLeg": [0, 0.3, 0], "RightLeg": [0, 0.5, 0],
                "LeftArm": [-1.2, 0.3, 0.0], "RightArm": [1.2, -0.3, 0.0], "LeftForeArm": [0, 0, 0.4],
                "RightForeArm": [0, 0, -0.3]}
        for name, rv in pose.items():
            j = mujoco.mj_name2id(hum.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j >= 0:
                a = hum.model.jnt_qposadr[j]
                d.qpos[a:a + 4] = rotvec_to_quat(np.asarray(rv, float))
    mujoco.mj_forward(hum.model, d)
    return d


def _feet(hum, d) -> np.ndarray:
    try:
        from totalcap.sim.studio.playback import foot_points
        return foot_points(hum, d)
    except Exception:  # noqa: BLE001
        return np.array([d.xpos[hum.body_ids[n]] for n in ("LeftFoot", "RightFoot")])


class _MeshRenderer:
    """:class:`totalcap.sim.studio.subject_body.MeshSilhouettes` as a context manager."""

    def __init__(self, hum, cams, seed: int):
        from totalcap.sim.studio.body_mesh import fit_phenotype
        from totalcap.sim.studio.garments import GarmentLayer, sample_garment
        from totalcap.sim.studio.subject_body import MeshSilhouettes

        shape = hum.shape
        body = fit_phenotype(hum.skeleton, shape.mass, shape.sex)
        spec = sample_garment(np.random.default_rng(seed), shape.sex)
        print(f"garment: {spec.to_json()}")
        self.r = MeshSilhouettes(hum, cams, body, GarmentLayer(body, spec, 60.0))

    def __enter__(self):
        return self.r

    def __exit__(self, *exc):
        self.r.close()


def _renderer(body: str, hum, cams, seed: int):
    if body == "capsules":
        return SilhouetteRenderer(hum.model, cams, hum.body_geom_ids)
    return _MeshRenderer(hum, cams, seed)


def _save(path: Path, mattes: np.ndarray, cams, title: str) -> None:
    fig, axes = plt.subplots(2, 4, figsize=(16, 5.4), dpi=100)
    for ax, m, c in zip(axes.ravel(), mattes, cams):
        ax.imshow(m, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_title(c.name, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs"))
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--body", choices=("mesh", "capsules"), default="mesh")
    args = ap.parse_args(argv)
    cams = default_rig(args.width, args.height)
    hum = compile_humanoid()
    d = _frame(hum, args.seed)
    with _renderer(args.body, hum, cams, args.seed) as r:
        clean = r.render(d)
    noisy = MatteNoiser(MATTE_PRESETS["default"], np.random.default_rng(args.seed), cams).apply(clean, _feet(hum, d))
    out = Path(args.out)
    size = f"{args.width}x{args.height}"
    _save(out / "mattes_clean.png", clean, cams, f"Clean silhouettes, default rig, {size}")
    _save(out / "mattes_noisy.png", noisy, cams,
          f"Mattes with the 'default' noise (soft edges, erosion/dilation, blobs, holes, foot shadows), {size}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
