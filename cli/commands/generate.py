"""``totalcap generate``: write a synthetic TotalCapture-layout dataset (see :mod:`totalcap.sim.studio.generate`)."""
from __future__ import annotations

import argparse
import re
import time

from totalcap.cli import options as opt
from totalcap.sim.core.errors import UserError


def _resolution(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or not 8 <= int(m[1]) <= 16384 or not 8 <= int(m[2]) <= 16384:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 480x270 (8 to 16384 pixels each), "
                                         f"got {text!r}")
    return int(m[1]), int(m[2])


def _noise_scale(text: str) -> tuple[float, float]:
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*:\s*(\d+(?:\.\d*)?|\.\d+)\s*", text)
    if not m or not float(m[1]) <= float(m[2]) <= 100:
        raise argparse.ArgumentTypeError(f"expected LO:HI with 0 <= LO <= HI <= 100, such as 0:4, got {text!r}")
    return float(m[1]), float(m[2])


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--motions", nargs="+", type=opt.text, required=True, metavar="PATH",
                   help="BVH files, folders of BVH files, and/or 'procedural' (the built-in motion library) "
                        "and 'procedural-extra' (crouch, kneel, jump, turn, overhead, floorsit)")
    p.add_argument("--out", type=opt.text, required=True, metavar="DIR", help="output folder (rerun to resume)")
    p.add_argument("--subjects", type=opt.subjects, default=5, metavar="N", help="subjects S1..SN (default 5)")
    p.add_argument("--rig", type=opt.text, metavar="FILE.cal|random",
                   help="camera rig as a TotalCapture calibration.cal, or 'random': a rig per subject x sequence "
                        "drawn from its seed (6-12 cameras round typical studios; its calibration.cal in the "
                        "sequence folder) (default: the built-in TotalCapture-like 8-camera rig)")
    p.add_argument("--noise-scale", type=_noise_scale, metavar="LO:HI",
                   help="per subject x sequence, scale the IMU and the matte noise by two factors drawn "
                        "uniformly in [LO, HI] (e.g. 0:4; in each shard's record; the calibration.cal is then "
                        "written per sequence)")
    p.add_argument("--resolution", type=_resolution, default=(480, 270), metavar="WxH",
                   help="matte resolution (default 480x270)")
    p.add_argument("--imu-noise", type=opt.text, default="xsens", metavar="none|xsens|harsh|PRESET.json",
                   help="IMU error model: a preset name, or a preset file such as `totalcap fidelity --fit` writes "
                        "(default xsens)")
    p.add_argument("--matte-noise", choices=("none", "default", "harsh"), default="default")
    p.add_argument("--seed", type=opt.seed, default=0)
    p.add_argument("--max-frames", type=opt.frames, metavar="N", help="cap every sequence at N frames")
    p.add_argument("--seconds", type=opt.seconds, default=30.0, help="length of each procedural motion, s (default 30)")
    p.add_argument("--quat-order", choices=("xyzw", "wxyz"), default="xyzw",
                   help="quaternion order written in gt_skel_gbl_ori.txt (default xyzw; in the manifest)")
    p.add_argument("--workers", type=opt.workers, default=1, metavar="N", help="worker processes (default 1)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="where shards run: 'local' (this machine, --workers processes) or 'ray' (one Ray task "
                        "per subject x sequence; needs pip install 'totalcap[ray]')")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="with --engine ray: a running Ray cluster (HEAD:6379, or 'auto'); default: a local Ray "
                        "instance with --workers CPUs, started for the run")
    p.add_argument("--ray-output", choices=("shared", "driver"),
                   help="with --engine ray: 'shared' = workers write into --out (a folder every node sees), "
                        "'driver' = workers return the files and this process writes them (default shared)")
    p.add_argument("--first-subject", type=opt.integer(1, 999, "a subject number"), default=1, metavar="K",
                   help="number the subjects from S<K> (default 1): e.g. --first-subject 4 --subjects 2 gives S4, S5")
    p.add_argument("--sequences", type=opt.text, metavar="LIST",
                   help="only these sequences, comma-separated (e.g. walking2,freestyle3,acting3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--ground-contact", choices=("on", "off"), default="on",
                   help="plant the stance feet of mocap motions on the floor in playback (default on; "
                        "'off' in the manifest's config)")
    p.add_argument("--physics", action="store_true",
                   help="physics playback (floor contact, heel strikes; ground truth = the simulated body) "
                        "instead of kinematic; an untrackable motion falls back to kinematic with a warning")
    p.add_argument("--body", choices=("mesh", "capsules"), default="mesh",
                   help="the visible body of the mattes: 'mesh', each subject's skinned Anny mesh fitted to its "
                        "shape (in the manifest under subjects.S<n>.body), or 'capsules', the capsule mannequin "
                        "(default mesh; 'capsules' resumes a dataset made before the option)")
    p.add_argument("--garments", choices=("on", "off"), default="on",
                   help="with the mesh body, dress each subject in clothes and hair drawn from its seed "
                        "(recorded under subjects.S<n>.body.garment; default on)")


def run(args) -> int:
    from totalcap.sim.studio.generate import GenerateConfig, generate

    if args.max_frames is not None and args.max_frames < 1:
        raise UserError("--max-frames must be at least 1")
    if args.workers < 1:
        raise UserError("--workers must be at least 1")
    if args.sequences is not None and not all(s.strip() for s in args.sequences.split(",")):
        raise UserError(f"--sequences {args.sequences!r}: an empty name in the list")
    imu_noise = args.imu_noise
    if imu_noise not in ("none", "xsens", "harsh"):
        from pathlib import Path

        from totalcap.sim.studio.imu import read_imu_preset

        if not Path(imu_noise).is_file():
            raise UserError(f"--imu-noise {imu_noise!r}: neither none, xsens, harsh nor a preset file")
        imu_noise = read_imu_preset(imu_noise)
    cfg = GenerateConfig(motions=tuple(args.motions), out=args.out, subjects=args.subjects, rig=args.rig,
                         first_subject=args.first_subject,
                         sequences=tuple(s.strip().lower() for s in args.sequences.split(",")) if args.sequences else None,
                         resolution=tuple(args.resolution), imu_noise=imu_noise, matte_noise=args.matte_noise,
                         seed=args.seed, max_frames=args.max_frames, seconds=args.seconds, quat_order=args.quat_order,
                         physics=args.physics, ground_contact=args.ground_contact == "on",
                         noise_scale=args.noise_scale, body=args.body,
                         garments=args.garments == "on")
    t0 = time.perf_counter()
    from totalcap.sim.studio.engines import make_engine

    engine = make_engine(args.engine, workers=args.workers, address=args.ray_address, output=args.ray_output)
    out = generate(cfg, progress=not args.no_progress, workers=args.workers, engine=engine)
    import json

    man = json.loads((out / "manifest.json").read_text())
    frames = sum(r["frames"] for r in man["shards"].values())
    dt = time.perf_counter() - t0
    print(f"{out}: {len(man['shards'])}/{len(man['planned'])} shards, {frames} frames, "
          f"{len(man['skipped'])} skipped, {dt:.1f} s")
    return 0 if len(man["shards"]) == len(man["planned"]) else 1
