"""`totalcap capture`: the estimated motion of every sequence as files (TotalCapture text, BVH, npz, CSV).

A thin layer over :func:`totalcap.estimator.capture.capture_dataset`.
"""
from __future__ import annotations

import argparse

from totalcap.cli import options as opt


def _list(value: str) -> list[str]:
    """A comma-separated list of names ('walking2,acting3')."""
    items = [v.strip() for v in opt.text(value).split(",") if v.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {value!r}")
    return items


def add_arguments(p):
    p.add_argument("--data", type=opt.text, required=True, metavar="DIR",
                   help="dataset root (TotalCapture layout, real or synthetic; ground truth not needed)")
    p.add_argument("--out", type=opt.text, required=True, metavar="DIR",
                   help="where OUT/S<n>/<seq>/<row>/ and OUT/S<n>/<seq>/summary.json go")
    p.add_argument("--model", type=opt.text, default="bundled", metavar="MODEL_DIR|bundled")
    p.add_argument("--subjects", type=_list, metavar="LIST", help="only these subjects, e.g. S4,S5")
    p.add_argument("--sequences", type=_list, metavar="LIST",
                   help="only these sequences, e.g. walking2,acting3 or S4/walking2 (default: every one)")
    p.add_argument("--rows", type=_list, metavar="LIST",
                   help="rows to write: pvh, pvh_tsp, imu, imu_tsp, fused_mean, fused_dl (default: all)")
    p.add_argument("--format", type=_list, metavar="LIST", dest="formats",
                   help="tc (gt_skel_gbl_pos/ori.txt), bvh, npz, csv (default: all)")
    p.add_argument("--cameras", type=opt.text, metavar="LIST", help="cameras to use, e.g. 1,3,5,7 (default: all)")
    p.add_argument("--align", default="auto", choices=("auto", "start", "end"),
                   help="how streams of unequal length are aligned (as in evaluate)")
    p.add_argument("--live", action="store_true",
                   help="stream the frames one by one through the causal estimator and report latency and "
                        "frames per second (the same files)")
    p.add_argument("--device", type=opt.device, default="cpu", help="where --live computes (cpu, cuda)")
    p.add_argument("--video", type=opt.text, metavar="CAM",
                   help="also write OUT/S<n>/<seq>/skeleton_CAM.mp4: the estimate (fused_dl, else the best row "
                        "written) over that camera's video or matte, the ground truth in green when present, and "
                        "a side view")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from pathlib import Path

    from totalcap.sim.core.errors import UserError

    from totalcap.estimator.capture import FORMATS, capture_dataset
    from totalcap.estimator.metrics import ROWS

    device = args.device
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    if not Path(args.data).is_dir():
        raise UserError(f"--data {args.data}: not a directory")
    cam = None
    if args.video:
        cam = f"cam{args.video}" if args.video.isdigit() else args.video
    docs = capture_dataset(args.data, args.out, args.model, subjects=args.subjects, sequences=args.sequences,
                           rows=tuple(args.rows or ROWS), formats=tuple(args.formats or FORMATS), live=args.live,
                           cameras=args.cameras, align=args.align, device=device,
                           log=None if args.quiet else print,
                           extra=None if cam is None else _video_writer(cam, None if args.quiet else print),
                           extra_request=None if cam is None else {"video": cam})
    print(f"{len(docs)} sequence(s) in {args.out} (summary.json beside each sequence's rows)")
    return 0


VIDEO_ROWS = ("fused_dl", "fused_mean", "pvh_tsp", "imu_tsp", "pvh", "imu")
"""The row a ``--video`` shows: the first of these that was written."""


def _video_writer(cam: str, log):
    """``extra(seq, cap, folder) -> dict`` for :func:`~totalcap.estimator.capture.capture_dataset`: the
    skeleton video of one camera (:func:`totalcap.cli.video.write_skeleton_video`)."""
    from totalcap.sim.formats.layout import capture_video_name

    def extra(seq, cap, folder) -> dict:
        from totalcap.cli.video import write_skeleton_video

        row = next((r for r in VIDEO_ROWS if r in cap.rows), None)
        cams = {c.name: c for c in seq.cameras or []}
        background = seq.video_paths.get(cam) or seq.matte_paths.get(cam)
        why = ("no row was written" if row is None else f"no camera {cam} in the calibration" if cam not in cams
               else f"no video or matte of {cam}" if background is None else None)
        if why is not None:
            if log:
                log(f"  --video {cam}: not written ({why})")
            return {"video": {"absent": why}}
        name = capture_video_name(cam)
        n = write_skeleton_video(folder / name, cap.rows[row].joints, cams[cam], background, fps=seq.fps,
                                 gt=seq.gt_pos, start=seq.offsets.get("video", 0),
                                 title=f"{seq.subject}/{seq.seq} {cam}", row=row)
        return {"video": {"file": name, "row": row, "camera": cam, "frames": int(n)}}

    return extra
