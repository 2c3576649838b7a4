"""The ``totalcap`` command line: a thin layer over library functions.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their command runs, so
``totalcap --help`` is fast.

Errors: a bad option value (argparse) or a :class:`totalcap.sim.core.errors.UserError` prints one
line to stderr and exits with status 2, with no traceback (``totalcap --debug COMMAND ...`` shows
the traceback of a UserError too). Any other exception is a bug and keeps its traceback. The
output options named in :data:`OUTPUTS` are checked (:mod:`totalcap.sim.core.outputs`) before a
command starts its work.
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
    "capture": ("totalcap.cli.commands.capture", "the estimated motion of every sequence as files: TotalCapture "
                "text, BVH, npz, CSV (no ground truth needed)"),
    "study": ("totalcap.cli.commands.study", "ablations (cameras, PVH resolution, training volume) and noise-robustness curves"),
    "replay": ("totalcap.cli.commands.replay", "the studio plays a recording's ground truth: simulated mattes and IMUs beside the real IMU stream"),
    "fidelity": ("totalcap.cli.commands.fidelity", "real vs simulated IMU for the same motion, per sensor: table, PNG, JSON, fitted noise preset"),
    "view": ("totalcap.cli.commands.view", "a Rerun recording (.rrd) of one sequence: cameras, skeletons, IMU traces, error"),
}

# name -> ((argument dest, "dir" | "file"), ...): what each command writes, checked before it runs
# (``pvh`` checks its own .npz / .ply names, which it derives from --out)
OUTPUTS: dict[str, tuple[tuple[str, str], ...]] = {
    "demo": (("out", "dir"),),
    "motions": (("out", "dir"),),
    "generate": (("out", "dir"),),
    "import-xsens": (("out", "dir"),),
    "mattes": (("out", "dir"),),
    "train": (("out", "dir"),),
    "evaluate": (("json", "file"),),
    "capture": (("out", "dir"),),
    "study": (("out", "dir"),),
    "view": (("out", "file"),),
    "replay": (("out", "dir"),),
    "fidelity": (("json", "file"), ("fit", "file"), ("png", "file")),
}


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (no usage block): ``totalcap CMD: error: ...``."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="totalcap", description=__doc__.splitlines()[0])
    from totalcap.sim import __version__

    parser.add_argument("--version", action="version", version=f"totalcap {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an input error too")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (mod, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only is None or only == name:
            importlib.import_module(mod).add_arguments(p)
    return parser


def check_outputs(command: str, args: argparse.Namespace) -> None:
    """Check the output options of ``command`` (see :data:`OUTPUTS`); raises UserError."""
    from totalcap.sim.core.outputs import check_output_dir, check_output_file

    for dest, kind in OUTPUTS.get(command, ()):
        value = getattr(args, dest, None)
        if value is not None:
            (check_output_dir if kind == "dir" else check_output_file)(value, "--" + dest.replace("_", "-"))


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit status (0 done, 2 a user error, 130 interrupted)."""
    from totalcap.sim.core.errors import UserError

    argv = sys.argv[1:] if argv is None else list(argv)
    cmd = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only=cmd if cmd in COMMANDS else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:          # --help, --version, or a bad option (one line printed already)
        return e.code if isinstance(e.code, int) else 2
    if args.command is None:
        parser.print_help()
        return 0
    mod = importlib.import_module(COMMANDS[args.command][0])
    try:
        check_outputs(args.command, args)
        return int(mod.run(args) or 0)
    except UserError as e:
        if args.debug:
            raise
        print(f"totalcap {args.command}: error: {_one_line(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"totalcap {args.command}: interrupted; finished outputs are kept", file=sys.stderr)
        return 130


def _one_line(message: str) -> str:
    """A message on one line (a multi-line one is joined with '; ')."""
    return "; ".join(part.strip() for part in message.splitlines() if part.strip()) or "(no message)"


if __name__ == "__main__":
    sys.exit(main())
