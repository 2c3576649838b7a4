"""The ``totalcap`` command line: a thin layer over library functions.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their command runs, so
``totalcap --help`` is fast. A :class:`totalcap.sim.core.errors.UserError` prints its message to
stderr and exits with status 2, with no traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("totalcap.cli.commands.demo", "the main job: synthetic capture -> bundled model -> table, picture, video"),
    "motions": ("totalcap.cli.commands.motions", "write a library of procedural motions as BVH"),
    "inspect": ("totalcap.cli.commands.inspect", "describe a BVH file: joints, unit, mapping, playback quality"),
    "generate": ("totalcap.cli.commands.generate", "write a synthetic dataset (mattes, IMUs, ground truth) in the TotalCapture layout"),
    "import-xsens": ("totalcap.cli.commands.import_xsens", "Xsens MT Manager exports + sensor map -> a TotalCapture .sensors stream"),
    "pvh": ("totalcap.cli.commands.pvh", "probabilistic visual hull of one frame: volume (.npz) + mesh (.ply)"),
    "mattes": ("totalcap.cli.commands.mattes", "matte videos from real TotalCapture camera videos by background subtraction"),
    "train": ("totalcap.cli.commands.train", "train the CNN, both TSP LSTMs and the fusion layer on a dataset"),
    "evaluate": ("totalcap.cli.commands.evaluate", "the paper's table (PVH, IMU, TSP, fused) on a dataset, in mm"),
    "study": ("totalcap.cli.commands.study", "ablations (cameras, PVH resolution, training volume) and noise-robustness curves"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="totalcap", description=__doc__.splitlines()[0])
    from totalcap.sim import __version__

    parser.add_argument("--version", action="version", version=f"totalcap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (mod, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only is None or only == name:
            importlib.import_module(mod).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    from totalcap.sim.core.errors import UserError

    argv = sys.argv[1:] if argv is None else list(argv)
    cmd = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only=cmd if cmd in COMMANDS else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    mod = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(mod.run(args) or 0)
    except UserError as e:
        print(f"totalcap {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"totalcap {args.command}: interrupted; finished outputs are kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
