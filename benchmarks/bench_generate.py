"""Cost per frame of ``totalcap generate`` against a bare MuJoCo segmentation render.

generate: one shard (8 noisy mattes encoded to FFV1, 13 IMUs with the error model, ground
truth, all written to disk), marginal cost per frame = (t(N2) - t(N1)) / (N2 - N1) so the
fixed setup (retargeting, model compile, GL context) is not counted.
bare: ``mujoco.Renderer`` with segmentation on, the same model and the same 8 cameras, the same
frames (``mj_kinematics`` only), in the same process.

    python benchmarks/bench_generate.py [--frames 120] [--resolution 480x270] [--motion FILE.bvh]

Prints both costs and their ratio (target <= 1.5).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from totalcap.sim.studio.generate import (
    GenerateConfig,
    _load_motion,
    _rig,
    plan_shards,
    run_shard,
    subject_shape,
)  # noqa: E402
from totalcap.sim.studio.humanoid import compile_humanoid  # noqa: E402
from totalcap.sim.studio.playback import motion_to_qpos  # noqa: E402


def _default_motion(tmp: Path) -> str:
    data = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh" / "cmu_131_01_start_walk_stop.bvh"
    if data.is_file():
        return str(data)
    return "procedural"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--resolution", default="480x270")
    ap.add_argument("--motion", default=None)
    ap.add_argument("--imu-noise", default="xsens")
    ap.add_argument("--matte-noise", default="default")
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.resolution.lower().split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        motion = a.motion or _default_motion(tmp)
        base = GenerateConfig(motions=(motion,), subjects=1, resolution=(w, h), imu_noise=a.imu_noise,
                              matte_noise=a.matte_noise, seed=0)
        n1, n2 = max(2, a.frames // 4), a.frames

        # the bare render: same model, same cameras, same frames (measured before and after
        # generate, to average out the load of a shared machine)
        cfg = replace(base, out=str(tmp / "bare"), max_frames=n2)
        shard = plan_shards(cfg)[0][0]
        shape = subject_shape(cfg, 1)
        m, _ = _load_motion(cfg, shard, shape.skeleton())
        rig = _rig(cfg)
        hum = compile_humanoid(shape, cameras=rig)
        qpos = motion_to_qpos(hum, m)
        data = mujoco.MjData(hum.model)
        r = mujoco.Renderer(hum.model, height=h, width=w)
        r.enable_segmentation_rendering()
        names = [c.name for c in rig]

        def bare_run() -> float:
            t0 = time.perf_counter()
            for i in range(len(qpos)):
                data.qpos[:] = qpos[i]
                mujoco.mj_kinematics(hum.model, data)
                for nm in names:
                    r.update_scene(data, camera=nm)
                    r.render()
            return (time.perf_counter() - t0) / len(qpos)

        bare_run()  # warm up
        bare_before = bare_run()
        times = {}
        for n in (n1, n2):
            cfg = replace(base, out=str(tmp / f"o{n}"), max_frames=n)
            shard = plan_shards(cfg)[0][0]
            t0 = time.perf_counter()
            rec = run_shard(cfg, shard)
            times[n] = (time.perf_counter() - t0, rec["frames"])
        (t1, f1), (t2, f2) = times[n1], times[n2]
        gen = (t2 - t1) / (f2 - f1)
        bare_after = bare_run()
        bare = 0.5 * (bare_before + bare_after)
        r.close()
    print(f"frames {f1}/{f2}, {len(rig)} cameras at {w}x{h}, imu {a.imu_noise}, mattes {a.matte_noise}")
    print(f"generate (marginal, written to disk): {gen * 1e3:8.1f} ms/frame  ({1 / gen:.1f} frames/s)")
    print(f"bare mujoco.Renderer segmentation:   {bare * 1e3:8.1f} ms/frame  ({1 / bare:.1f} frames/s; "
          f"{bare_before * 1e3:.1f} before, {bare_after * 1e3:.1f} after)")
    print(f"ratio generate / bare: {gen / bare:.2f}  (target <= 1.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
