"""`totalcap evaluate`: the paper's table (PVH, IMU, their TSP refinements, fused) on a dataset."""
from __future__ import annotations

from totalcap.cli import options as opt


def add_arguments(p):
    p.add_argument("--data", type=opt.text, required=True, nargs="+", metavar="DIR",
                   help="dataset root(s) (TotalCapture layout, real or synthetic)")
    p.add_argument("--model", type=opt.text, default="bundled", metavar="MODEL_DIR|bundled")
    p.add_argument("--cameras", type=opt.text, metavar="LIST", help="cameras to use, e.g. 1,3,5,7 (default: all)")
    p.add_argument("--split", default="test", choices=("test", "all"),
                   help="test: walking2, freestyle3, acting3 of every subject; all: every sequence")
    p.add_argument("--subjects", type=opt.text, metavar="LIST", help="only these subjects, e.g. S4,S5")
    p.add_argument("--align", default="auto", choices=("auto", "start", "end"),
                   help="how streams of unequal length are aligned: auto (the IMU lag measured against the "
                        "ground truth), start (first frames together) or end (last frames together)")
    p.add_argument("--floor-contact", choices=("on", "off"),
                   help="put Fused-DL on the floor where a foot is down (default: the model's setting, on)")
    p.add_argument("--views", type=opt.integer(1, 8, "a number of views (1, 2, 4 or 8)"), metavar="V",
                   help="average the CNN over V symmetric views of each volume: 1, 2, 4 or 8 (default: the "
                        "model's, 1); slower, see the README")
    p.add_argument("--calibration", choices=("files", "pose", "auto"),
                   help="IMU calibration: files (calib_imu_ref/bone), pose (estimated from the recording: "
                        "calibration pose, ground-truth facing, joint axes; no files needed) or auto (files when "
                        "present, else pose); default: the model's, auto")
    p.add_argument("--gt-ori-convention", default="auto", choices=("auto", "rest-identity", "tc-solved"),
                   help="bone frames of gt_skel_gbl_ori.txt: auto (detected from its first second, warning when "
                        "it contradicts the manifest), tc-solved (the real files') or rest-identity")
    p.add_argument("--json", type=opt.text, metavar="FILE", help="also write the results as JSON")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from pathlib import Path

    from totalcap.sim.core.errors import UserError

    from totalcap.estimator.evaluate import evaluate, print_report

    for d in args.data:
        if not Path(d).is_dir():
            raise UserError(f"--data {d}: not a directory")
    subjects = args.subjects.split(",") if args.subjects else None
    doc = evaluate(args.data, args.model, cameras=args.cameras, split=args.split, subjects=subjects, align=args.align,
                   floor_contact=None if args.floor_contact is None else args.floor_contact == "on",
                   views=args.views, progress=not args.quiet, log=None if args.quiet else print,
                   calibration=args.calibration, gt_ori_convention=args.gt_ori_convention)
    print_report(doc)
    if args.json:
        import json

        from totalcap.sim.core.outputs import write_text_or_fallback

        # --json was checked before the run; should it fail now, the result goes beside it, not lost
        where, why = write_text_or_fallback(args.json, json.dumps(doc, indent=2, sort_keys=False) + "\n")
        if why is not None:
            raise UserError(f"--json {args.json}: cannot write ({why}); the results were written to {where}")
        print(f"results written to {args.json}")
    return 0
