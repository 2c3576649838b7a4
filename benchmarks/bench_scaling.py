"""Scaling of dataset generation with the number of workers (frames/s), Ray or local pool.

For each worker count N: a local Ray instance with N CPUs (loopback, no dashboard; its start is
timed apart), then the same shards (subjects × procedural sequences, capped at --max-frames)
run through :class:`totalcap.sim.studio.engines.RayEngine` into a temporary folder. frames/s = frames written /
wall time of the run (per-shard set-up: model compile, GL context, worker imports included).
``--engine local`` measures the local process pool instead.

    python benchmarks/bench_scaling.py [--workers 1,2] [--subjects 2] [--sequences walking1,acting1]
                                       [--max-frames 120] [--resolution 480x270] [--engine ray|local]

Prints one line per worker count and the speed-up over the first, with the load average at the
start and the end of each run (the figure is only as quiet as the machine).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import totalcap.sim  # noqa: E402,F401  (MUJOCO_GL before mujoco)
from totalcap.sim.studio.engines import LocalEngine, RayEngine, import_ray  # noqa: E402
from totalcap.sim.studio.generate import GenerateConfig, plan_shards, run_shard  # noqa: E402


def _run(engine, cfg, shards) -> tuple[float, int]:
    frames, failed = [], []
    t0 = time.perf_counter()
    engine.run(cfg, shards, frames.append, lambda s, e=None: failed.append((s, e)) if e is not None else None,
               run_shard=run_shard)
    dt = time.perf_counter() - t0
    if failed:
        raise SystemExit(f"shards failed: {failed}")
    return dt, sum(frames)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    ap.add_argument("--subjects", type=int, default=2)
    ap.add_argument("--sequences", default="walking1,acting1", help="procedural library sequences")
    ap.add_argument("--max-frames", type=int, default=120)
    ap.add_argument("--resolution", default="480x270")
    ap.add_argument("--engine", choices=("ray", "local"), default="ray")
    ap.add_argument("--output", choices=("shared", "driver"), default="shared", help="RayEngine output mode")
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.resolution.lower().split("x"))
    counts = [int(x) for x in a.workers.split(",")]
    seqs = a.sequences.split(",")
    ray = import_ray() if a.engine == "ray" else None
    os.environ.pop("RAY_ADDRESS", None)   # a local instance only
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = GenerateConfig(motions=("procedural",), subjects=a.subjects, resolution=(w, h), seed=0,
                              max_frames=a.max_frames, seconds=max(2.0, a.max_frames / 60.0 + 0.5))
        shards = [s for s in plan_shards(base)[0] if s.seq in seqs]
        if len(shards) != a.subjects * len(seqs):
            raise SystemExit(f"unknown sequence in {seqs}")
        for n in counts:
            cfg = replace(base, out=str(Path(tmp) / f"w{n}"))
            load0 = os.getloadavg()[0]
            start = 0.0
            if ray is not None:
                t0 = time.perf_counter()
                ray.init(address="local", num_cpus=n, include_dashboard=False, _node_ip_address="127.0.0.1",
                         log_to_driver=False)
                start = time.perf_counter() - t0
                engine = RayEngine(output=a.output)
            else:
                engine = LocalEngine(n)
            try:
                dt, frames = _run(engine, cfg, shards)
            finally:
                if ray is not None:
                    ray.shutdown()
            rows.append((n, dt, frames, start, load0, os.getloadavg()[0]))
    print(f"{a.engine} engine{' (' + a.output + ' output)' if ray else ''}: {len(shards)} shards "
          f"({a.subjects} subjects x {','.join(seqs)}), {a.max_frames} frames each, {w}x{h}, 8 cameras, "
          f"{os.cpu_count()} cores")
    f1 = rows[0][2] / rows[0][1]
    for n, dt, frames, start, l0, l1 in rows:
        fps = frames / dt
        extra = f", ray start {start:.1f} s" if ray else ""
        print(f"workers {n}: {frames} frames in {dt:6.1f} s = {fps:6.1f} frames/s, speed-up x{fps / f1:.2f}"
              f"{extra}, load average {l0:.1f} -> {l1:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
