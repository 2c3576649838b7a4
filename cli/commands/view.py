"""`totalcap view`: a Rerun recording (.rrd) of one sequence: cameras, skeletons, IMU traces, error."""
from __future__ import annotations

from totalcap.cli import options as opt

DEFAULT_OUT = "totalcap_view.rrd"
IMAGE_KINDS = ("auto", "videos", "mattes", "none")   # totalcap.cli.viewer.IMAGE_KINDS (not imported: fast --help)


def add_arguments(p):
    p.add_argument("data", type=opt.path, metavar="DIR", help="a dataset in the TotalCapture layout")
    p.add_argument("--sequence", type=opt.text, default=None, metavar="S1/walking2",
                   help="the sequence to show (default: the first one found)")
    p.add_argument("--capture", type=opt.path, default=None, metavar="DIR",
                   help="a folder written by `totalcap capture --out`: its rows are shown as estimates")
    p.add_argument("--out", type=opt.path, default=DEFAULT_OUT, metavar="FILE.rrd",
                   help=f"the recording to write (default ./{DEFAULT_OUT}); open it with `rerun FILE.rrd`")
    p.add_argument("--images", choices=IMAGE_KINDS, default="auto",
                   help="camera images: each camera's real video when present, else its matte (auto, the "
                        "default), only videos, only mattes, or none")
    p.add_argument("--align", choices=("auto", "start", "end"), default=None,
                   help="how streams of unequal length are aligned (default: what the --capture used, else auto)")
    p.add_argument("--image-step", type=opt.integer(1, 100000, "a positive number of frames"), default=1,
                   metavar="N", help="log every N-th camera image (default 1: all; the images are the bulk)")


def run(args) -> int:
    from totalcap.cli.viewer import find_sequence, read_capture, require_rerun, write_recording
    from totalcap.sim.core.errors import UserError

    if not args.data.is_dir():
        raise UserError(f"DIR {args.data}: not a folder")
    if args.capture is not None and not args.capture.is_dir():
        raise UserError(f"--capture {args.capture}: not a folder")
    subject, seq, names = find_sequence(args.data, args.sequence)
    estimates, align = read_capture(args.capture, subject, seq) if args.capture is not None else ({}, None)
    align = args.align or align or "auto"
    require_rerun()
    if args.sequence is None and len(names) > 1:
        print(f"{len(names)} sequences in {args.data}; showing {subject}/{seq} (choose with --sequence)")
    print(f"writing {args.out}: {subject}/{seq}" + (f", estimates {', '.join(estimates)}" if estimates else ""))
    doc = write_recording(args.data, subject, seq, args.out, estimates, images=args.images,
                          image_step=args.image_step, align=align)
    print(f"{doc['frames']} frames at {doc['fps']:g} Hz, {len(doc['entities'])} entities -> {args.out}")
    print(f"open it with: rerun {args.out}")
    return 0
