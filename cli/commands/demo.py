"""`totalcap demo`: generate a short synthetic capture, run the bundled model, print the table, draw it."""
from __future__ import annotations

from totalcap.cli import options as opt


def add_arguments(p):
    p.add_argument("--out", type=opt.text, default="totalcap_demo", metavar="DIR",
                   help="output folder (default ./totalcap_demo)")
    p.add_argument("--model", type=opt.text, default="bundled", metavar="MODEL_DIR|bundled")
    p.add_argument("--seed", type=opt.seed, default=2026, help="seed of the subjects and motions (default 2026)")
    p.add_argument("--subjects", type=opt.subjects, default=2, help="new subject shapes (default 2)")
    p.add_argument("--seconds", type=opt.seconds, default=5.0, help="length of each motion, s (default 5)")
    p.add_argument("--workers", type=opt.workers, default=2, help="generator processes (default 2)")


def run(args) -> int:
    from totalcap.cli.demo import run_demo

    run_demo(args.out, args.model, args.seed, args.subjects, args.seconds, workers=args.workers)
    return 0
