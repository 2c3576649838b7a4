"""``totalcap motions``: write the procedural motion library as BVH files.

One ``{name}.bvh`` per sequence (rom1-3, walking1-3, freestyle1-3, acting1-3; see
:func:`totalcap.sim.studio.motions.library`), written atomically by :func:`totalcap.sim.formats.bvh.write_bvh`
(Y up, centimetres, ZXY rotation channels), on the default TotalCapture skeleton
of ``--height`` metres.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from totalcap.cli import options as opt
from totalcap.sim.core.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=opt.path, help="output folder (created if missing)")
    parser.add_argument("--seed", type=opt.seed, default=0, help="random seed (same seed -> same files)")
    parser.add_argument("--seconds", type=opt.seconds, default=30.0, help="length of each sequence, s (default 30)")
    parser.add_argument("--height", type=opt.positive, default=1.75, help="subject height, m (default 1.75)")
    parser.add_argument("--only", nargs="*", default=None, metavar="NAME",
                        help="write only these sequences (e.g. walking1 rom2)")


def run(args) -> int:
    from totalcap.sim.formats.bvh import write_bvh
    from totalcap.sim.studio.motions import library
    from totalcap.sim.core.topology import SEQUENCES, default_skeleton

    if not args.seconds > 3.0:
        raise UserError(f"--seconds must be more than 3 (the T-pose hold and blend take ~2 s), got {args.seconds}")
    if not 0.5 < args.height < 2.5:
        raise UserError(f"--height must be in metres between 0.5 and 2.5, got {args.height}")
    if args.only:
        unknown = sorted(set(args.only) - set(SEQUENCES))
        if unknown:
            raise UserError(f"unknown sequence names {unknown}; choose from {list(SEQUENCES)}")
    if args.out.exists() and not args.out.is_dir():
        raise UserError(f"--out {args.out} exists and is not a folder")
    lib = library(args.seed, args.seconds, default_skeleton(args.height), names=args.only or None)
    for name, motion in lib.items():
        path = args.out / f"{name}.bvh"
        write_bvh(path, motion)
        print(f"{path}  {motion.num_frames} frames at {motion.fps:g} fps")
    return 0
