"""``totalcap fidelity``: real vs simulated IMU for the same motion, per sensor (see :mod:`totalcap.cli.fidelity`)."""
from __future__ import annotations

from totalcap.cli import options as opt


def add_arguments(p) -> None:
    p.add_argument("--data", type=opt.text, required=True, metavar="DIR",
                   help="the recording: IMU stream and ground truth (or a `totalcap replay` output)")
    p.add_argument("--sim", type=opt.text, metavar="DIR",
                   help="take the simulated stream from this dataset's IMU files (same subjects and sequences) "
                        "instead of replaying the ground truth")
    p.add_argument("--json", type=opt.text, metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--png", type=opt.text, default="fidelity.png", metavar="FILE",
                   help="the figure: spectra and |a| percentiles (default fidelity.png)")
    p.add_argument("--fit", type=opt.text, metavar="OUT.json",
                   help="fit the IMU error model to the real stream and write a preset for generate --imu-noise")
    p.add_argument("--physics", action="store_true", help="replay with physics (floor contact) instead of kinematic")
    p.add_argument("--subjects", type=opt.text, metavar="LIST", help="only these subjects, e.g. S5")
    p.add_argument("--sequences", type=opt.text, metavar="LIST", help="only these sequences, e.g. acting3")


def run(args) -> int:
    from pathlib import Path

    from totalcap.sim.core.errors import UserError

    from totalcap.cli import fidelity as fd

    for opt_, d in (("--data", args.data), ("--sim", args.sim)):
        if d is not None and not Path(d).is_dir():
            raise UserError(f"{opt_} {d}: not a directory")

    def names(t):
        return None if t is None else tuple(s.strip().lower() for s in t.split(",") if s.strip())

    results = fd.run_fidelity(args.data, args.sim, names(args.subjects), names(args.sequences), args.physics)
    print(fd.table(results))
    fd.figure(results, args.png)
    print(f"figure written to {args.png}")
    if args.json:
        fd.write_json(args.json, fd.json_document(results))
        print(f"figures written to {args.json}")
    if args.fit:
        fd.write_json(args.fit, fd.fitted_preset(results))
        print(f"fitted preset written to {args.fit} (use: totalcap generate --imu-noise {args.fit} ...)")
    return 0
