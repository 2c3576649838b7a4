"""`totalcap train`: train the CNN, both LSTMs and the fusion layer (stage-wise, resumable)."""
from __future__ import annotations

import json

from totalcap.cli import options as opt


def add_arguments(p):
    p.add_argument("--data", nargs="+", type=opt.text, required=True, metavar="DIR",
                   help="dataset roots (TotalCapture layout)")
    p.add_argument("--out", type=opt.text, required=True, metavar="MODEL_DIR",
                   help="where model.pt, checkpoints and plots go")
    p.add_argument("--config", type=opt.text, metavar="FILE", help="JSON of TrainingConfig fields to override")
    p.add_argument("--seed", type=opt.seed, help="overrides the config's seed")
    p.add_argument("--device", type=opt.device, help="cpu, cuda or auto (default: the config's, 'auto')")
    p.add_argument("--cnn-from", type=opt.text, metavar="MODEL_DIR|bundled",
                   help="keep that model's CNN and train only the LSTMs and the fusion on its estimates")
    p.add_argument("--cnn-init", type=opt.text, metavar="MODEL_DIR|bundled",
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
    try:
        opt.check_device(cfg.device, UserError)
    except UserError as e:
        raise UserError(f"{args.config or 'the config'}: {e}") from None
    from totalcap.estimator.model import TotalCaptureModel

    for flag, src in (("--cnn-from", args.cnn_from), ("--cnn-init", args.cnn_init)):
        if src is not None:                   # a usable model, before any folder is made or data read
            TotalCaptureModel.load(src)
    train(args.data, args.out, cfg, progress=not args.quiet, cnn_from=args.cnn_from, cnn_init=args.cnn_init)
    return 0
