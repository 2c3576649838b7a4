"""`totalcap train`: train the CNN, both LSTMs and the fusion layer (stage-wise, resumable)."""
from __future__ import annotations

import json


def add_arguments(p):
    p.add_argument("--data", nargs="+", required=True, metavar="DIR", help="dataset roots (TotalCapture layout)")
    p.add_argument("--out", required=True, metavar="MODEL_DIR", help="where model.pt, checkpoints and plots go")
    p.add_argument("--config", metavar="FILE", help="JSON of TrainingConfig fields to override")
    p.add_argument("--seed", type=int, help="overrides the config's seed")
    p.add_argument("--device", help="cpu, cuda or auto (default: the config's, 'auto')")
    p.add_argument("--cnn-from", metavar="MODEL_DIR|bundled",
                   help="keep that model's CNN and train only the LSTMs and the fusion on its estimates")
    p.add_argument("--cnn-init", metavar="MODEL_DIR|bundled",
                   help="train the CNN too, starting from that model's CNN (fine-tuning)")
    p.add_argument("--print-config", action="store_true", help="print the effective config as JSON and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    from totalcap.sim.core.errors import UserError

    from totalcap.estimator.train import load_config, train

    cfg = load_config(args.config)
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    if args.device:
        cfg = replace(cfg, device=args.device)
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=2))
        return 0
    for d in args.data:
        if not Path(d).is_dir():
            raise UserError(f"--data {d}: not a directory")
    train(args.data, args.out, cfg, progress=not args.quiet, cnn_from=args.cnn_from, cnn_init=args.cnn_init)
    return 0
