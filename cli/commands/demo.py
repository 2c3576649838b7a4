"""`totalcap demo`: generate a short synthetic capture, run the bundled model, print the table, draw it."""
from __future__ import annotations


def add_arguments(p):
    p.add_argument("--out", default="totalcap_demo", metavar="DIR", help="output folder (default ./totalcap_demo)")
    p.add_argument("--model", default="bundled", metavar="MODEL_DIR|bundled")
    p.add_argument("--seed", type=int, default=2026, help="seed of the subjects and motions (default 2026)")
    p.add_argument("--subjects", type=int, default=2, help="new subject shapes (default 2)")
    p.add_argument("--seconds", type=float, default=5.0, help="length of each motion, s (default 5)")
    p.add_argument("--workers", type=int, default=2, help="generator processes (default 2)")


def run(args) -> int:
    from totalcap.cli.demo import run_demo

    run_demo(args.out, args.model, args.seed, args.subjects, args.seconds, workers=args.workers)
    return 0
