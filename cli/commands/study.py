"""`totalcap study`: an ablation or noise-robustness curve (table + JSON + Markdown + PNG), see :mod:`totalcap.cli.study`."""
from __future__ import annotations

import math

from totalcap.cli import options as opt

WHAT_HELP = "cameras | pvh-resolution | train-volume | imu-noise | matte-noise"


def add_arguments(p):
    p.add_argument("--data", type=opt.text, required=True, metavar="DIR",
                   help="dataset root whose test split is evaluated "
                   "(the noise studies regenerate it from its manifest.json)")
    p.add_argument("--model", type=opt.text, default="bundled", metavar="MODEL_DIR|bundled", help="the model to study")
    p.add_argument("--what", type=opt.text, required=True, metavar="STUDY", help=WHAT_HELP)
    p.add_argument("--out", type=opt.text, required=True, metavar="DIR", help="where results go (rerun to resume)")
    p.add_argument("--levels", type=opt.text, metavar="LIST",
                   help="comma-separated levels instead of the defaults: camera counts "
                   "(default N/2,3N/4,N), grid sizes (16,30,48), training fractions (0.2,...,1), "
                   "noise scales (imu 0,0.5,1,2,4; matte 0,0.5,1,2,3)")
    p.add_argument("--epochs-scale", type=opt.number(0.0, 1000.0, lo_open=True, what="an epoch factor"),
                   default=1.0, metavar="F",
                   help="pvh-resolution/train-volume: multiply every stage's epochs by F (default 1)")
    p.add_argument("--train-data", nargs="+", type=opt.text, metavar="DIR",
                   help="pvh-resolution/train-volume: training roots (default: the model's own, else --data)")
    p.add_argument("--device", type=opt.device, help="pvh-resolution/train-volume: training device (cpu, cuda)")
    p.add_argument("--max-frames", type=opt.frames, metavar="N", help="noise studies: cap the regenerated sequences")
    p.add_argument("--split", default="test", choices=("test", "all"), help="sequences evaluated (default test)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or messages, just the table")


def _levels(text: str | None):
    from totalcap.sim.core.errors import UserError

    if text is None:
        return None
    try:
        levels = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UserError(f"--levels: expected comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) and 0 <= v <= 1e6 for v in levels):
        raise UserError(f"--levels: expected finite numbers from 0 to 1e6, got {text!r}")
    return levels


def run(args) -> int:
    from totalcap.sim.core.errors import UserError

    from totalcap.cli.study import format_markdown, run_study

    if args.max_frames is not None and args.max_frames < 1:
        raise UserError("--max-frames must be at least 1")
    from pathlib import Path

    for d in args.train_data or ():
        if not Path(d).is_dir():
            raise UserError(f"--train-data {d}: not a directory")
    log = (lambda *a, **k: None) if args.quiet else print
    summary = run_study(args.what, args.data, args.model, args.out, levels=_levels(args.levels),
                        epochs_scale=args.epochs_scale, device=args.device, train_data=args.train_data,
                        max_frames=args.max_frames, split=args.split, progress=not args.quiet, log=log)
    if args.quiet:
        print(format_markdown(summary))
    return 0
