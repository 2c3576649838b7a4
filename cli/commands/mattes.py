"""``totalcap mattes``: matte videos from real TotalCapture camera videos (see :mod:`totalcap.sim.preprocess.bgsub`).

Finds ``TC_S{n}_{seq}_cam{k}.mp4`` (any case; also ``.mkv`` / ``.avi``) under ``--video``
and writes ``TC_S{n}_{seq}_cam{k}_matte.mkv`` (lossless FFV1, value = foreground
probability × 255, frame ``i`` = video frame ``i``) under ``--out``, mirroring the videos'
sub-folders, so ``--out`` inside the dataset root makes the mattes part of the dataset.
Existing mattes are kept (rerun to resume) unless ``--overwrite``. A ``mattes.json`` in
``--out`` records the parameters and, per video, the background used and frame counts.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import asdict
from pathlib import Path

from totalcap.cli import options as opt
from totalcap.sim.core.errors import FormatError, UserError, atomic_write_text
from totalcap.sim.formats import layout

_RANGE = re.compile(r"^(\d*):(\d*)$")
_IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".exr", ".webp"}
_VIDEO_EXT = {".mp4", ".mkv", ".avi", ".mov"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--video", type=opt.text, required=True, metavar="DIR",
                   help="folder searched (recursively) for TC_S{n}_{seq}_cam{k}.mp4, or one such video file")
    p.add_argument("--out", type=opt.text, required=True, metavar="DIR", help="output folder (rerun to resume)")
    p.add_argument("--background", type=opt.text, default="median", metavar="median|session|FILE|DIR|A:B",
                   help="background model: 'median' (default: temporal median over frames sampled across each "
                        "video; needs a subject who moves about), 'session' (median over frames of every video "
                        "of the same camera under --video: for takes where the subject stays put), 'A:B' "
                        "(median of video frames A..B-1, a stretch without the subject), a clean-plate image or "
                        "video (one camera only), a folder of clean plates named with cam{k}, or a path "
                        "template with {cam} (and {subject}, {seq})")
    p.add_argument("--subject", type=opt.text, metavar="S", help="only this subject (S1, s1 or 1)")
    p.add_argument("--seq", type=opt.text, metavar="SEQ", help="only this sequence (e.g. walking2; any case)")
    p.add_argument("--cameras", type=opt.text, metavar="LIST", help="only these cameras, e.g. 1,3,5,7")
    p.add_argument("--samples", type=opt.integer(1, 100000, "a number of frames"), default=25, metavar="N",
                   help="frames sampled for a median background (default 25)")
    p.add_argument("--scale", type=opt.number(0.0, 1.0, lo_open=True, what="a fraction"), default=1.0, metavar="F",
                   help="process at this fraction of the video resolution (faster; mattes keep the full size)")
    p.add_argument("--threshold", type=opt.positive, default=4.0, metavar="K",
                   help="chromaticity threshold in units of the estimated background noise (default 4)")
    p.add_argument("--shadow-min", type=opt.number(0.0, 1.0, what="a brightness ratio"), default=0.45, metavar="A",
                   help="darkest brightness ratio a cast shadow gives the background (default 0.45)")
    p.add_argument("--workers", type=opt.workers, default=1, metavar="N",
                   help="videos processed in parallel (default 1)")
    p.add_argument("--overwrite", action="store_true", help="recompute mattes that exist already")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _subject(s: str) -> str:
    s = s.strip().upper()
    return s if s.startswith("S") else f"S{s}"


def _find_videos(src: Path) -> list[tuple[str, str, str, Path, Path]]:
    """(subject, seq, cam, video, folder relative to src) for every camera video under ``src``."""
    from totalcap.sim.formats.totalcapture import discover

    if not src.exists():
        raise UserError(f"--video {src}: no such file or folder")
    root = src.parent if src.is_file() else src
    out = []
    for ref in discover(root):
        for cam, path in ref.videos.items():
            if src.is_file() and path.resolve() != src.resolve():
                continue
            out.append((ref.subject, ref.seq, cam, path, path.parent.relative_to(root)))
    if src.is_file() and not out:
        raise UserError(f"{src}: not named like a TotalCapture camera video (TC_S<n>_<seq>_cam<k>.mp4)")
    return out


def _plate_for(spec: str, subject: str, seq: str, cam: str, n_videos: int) -> Path:
    k = int(cam[3:])
    if "{" in spec:
        try:
            return Path(spec.format(cam=k, subject=subject, seq=seq))
        except (KeyError, IndexError, ValueError) as e:
            raise UserError(f"--background {spec!r}: bad template ({e}); use {{cam}}, {{subject}}, {{seq}}") from None
    p = Path(spec)
    if p.is_dir():
        pat = re.compile(rf"cam0*{k}(?!\d)")
        cands = sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith(".")
                       and f.suffix.lower() in _IMAGE_EXT | _VIDEO_EXT and pat.search(f.name.lower()))
        if not cands:
            raise UserError(f"--background {p}: no clean plate named with {cam} in this folder")
        best = [f for f in cands if subject.lower() in f.name.lower() and seq in f.name.lower()]
        return (best or cands)[0]
    if not p.exists():
        raise UserError(f"--background {spec!r}: not 'median', a frame range A:B, a file or a folder")
    if n_videos > 1:
        raise UserError(f"--background {p}: one clean plate for {n_videos} videos; give a folder of plates "
                        "named with cam<k> or a template with {cam}")
    return p


def _one(job: dict) -> dict:
    """Process one video (also the unit of a worker process)."""
    from totalcap.sim.preprocess import bgsub

    params = bgsub.BgSubParams(**job["params"])
    video, out, bg = Path(job["video"]), Path(job["out"]), job["background"]
    if isinstance(bg, bgsub.BackgroundModel):
        model = bg
    elif bg == "median":
        model = bgsub.background_from_video(video, params)
    elif (m := _RANGE.match(bg)):
        a, b = int(m[1] or 0), (int(m[2]) if m[2] else None)
        model = bgsub.background_from_video(video, params, start=a, stop=b)
    else:
        with bgsub.open_video(video) as (_, _, _, size):
            pass
        model = bgsub.background_from_image(bg, params, size=size)
    return bgsub.subtract_video(video, out, model, params, progress=job["progress"])


def run(args) -> int:
    from totalcap.sim.preprocess.bgsub import BgSubParams

    try:
        params = BgSubParams(cd_threshold=args.threshold, shadow_min=args.shadow_min, samples=args.samples,
                             scale=args.scale)
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.workers < 1:
        raise UserError("--workers must be at least 1")
    src, out_root = Path(args.video), Path(args.out)
    videos = _selected_videos(args, src)
    session = _session_backgrounds(args, src, out_root, videos, params) if args.background == "session" else {}
    jobs, skipped = [], []
    for subject, seq, cam, video, rel in videos:
        out = out_root / rel / layout.matte_name(subject, seq, cam)
        if out.exists() and not args.overwrite:
            skipped.append(str(out))
            continue
        bg = args.background
        if bg == "session":
            bg = session[cam]
        elif bg != "median" and not _RANGE.match(bg):
            bg = str(_plate_for(bg, subject, seq, cam, len(videos)))
        jobs.append({"video": str(video), "out": str(out), "background": bg, "params": asdict(params),
                     "progress": not args.no_progress and args.workers == 1, "key": f"{subject}/{seq}/{cam}"})
    done, failed = _run_jobs(jobs, args.workers, not args.no_progress)
    _write_report(out_root, done, params)
    for key, r in sorted(done.items()):
        warn = "" if r["frames_in_header"] in (0, r["frames"]) else \
            f"  (the container said {r['frames_in_header']} frames)"
        print(f"{r['matte']}: {r['frames']} frames, foreground {100 * r['mean_foreground']:.1f} %, "
              f"background {r['background']}{warn}")
    if skipped:
        print(f"{len(skipped)} matte(s) already there, kept (--overwrite recomputes them)")
    for key, msg in sorted(failed.items()):
        print(f"totalcap mattes: error: {msg}", file=sys.stderr)
    if failed:
        raise UserError(f"{len(failed)} of {len(jobs)} video(s) could not be processed (listed above)")
    return 0


def _selected_videos(args, src: Path) -> list:
    """The camera videos under ``src`` that ``--subject``, ``--seq`` and ``--cameras`` select
    (as :func:`_find_videos` lists them); a :class:`UserError` when none is left."""
    videos = _find_videos(src)
    if args.subject:
        videos = [v for v in videos if v[0] == _subject(args.subject)]
    if args.seq:
        videos = [v for v in videos if v[1] == args.seq.lower()]
    if args.cameras:
        try:
            want = {f"cam{int(c)}" for c in args.cameras.split(",") if c.strip()}
        except ValueError:
            raise UserError(f"--cameras {args.cameras!r}: expected numbers such as 1,3,5,7") from None
        videos = [v for v in videos if v[2] in want]
    if not videos:
        raise UserError(f"no camera videos (TC_S<n>_<seq>_cam<k>.mp4) under {src} match the selection")
    return videos


def _session_backgrounds(args, src: Path, out_root: Path, videos: list, params) -> dict:
    """``--background session``: per camera with a matte to write, the background model of
    every take of that camera under ``src`` (not only the selection)."""
    from totalcap.sim.preprocess.bgsub import background_from_videos

    session: dict = {}
    every = _find_videos(src)                    # every take of each camera, not only the selection
    todo = {cam for subject, seq, cam, _, rel in videos
            if args.overwrite or not (out_root / rel / layout.matte_name(subject, seq, cam)).exists()}
    for cam in sorted(todo, key=lambda c: int(c[3:])):
        takes = [v[3] for v in every if v[2] == cam]
        try:
            session[cam] = background_from_videos(takes, params)
        except FormatError as e:
            raise UserError(f"--background session, {cam}: {e}") from None
        if not args.no_progress:
            print(f"{cam}: background = {session[cam].source}", file=sys.stderr)
    return session


def _run_jobs(jobs: list, workers: int, progress: bool) -> tuple[dict, dict]:
    """Run :func:`_one` on every job, in this process or in ``workers`` spawned ones;
    ``(done, failed)``: per job key, its result or the :class:`FormatError` message."""
    done, failed = {}, {}
    bar = None
    if progress and len(jobs) > 1:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), desc="videos", unit="video")
    if workers == 1:
        for job in jobs:
            try:
                done[job["key"]] = _one(job)
            except FormatError as e:
                failed[job["key"]] = str(e)
            if bar is not None:
                bar.update(1)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_one, job): job for job in jobs}
            for f in as_completed(futs):
                job = futs[f]
                try:
                    done[job["key"]] = f.result()
                except FormatError as e:
                    failed[job["key"]] = str(e)
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    return done, failed


def _write_report(out_root: Path, done: dict, params) -> None:
    """Merge the finished videos into ``out_root/mattes.json`` (kept when nothing was done)."""
    report_path = out_root / "mattes.json"
    report = {}
    if report_path.is_file():
        try:
            report = json.loads(report_path.read_text())
        except json.JSONDecodeError:
            report = {}
    report.setdefault("videos", {}).update(done)
    report["params"] = asdict(params)
    report["method"] = ("background subtraction: Horprasert, Harwood & Davis 1999 brightness/chromaticity "
                        "distortion with noise-adaptive thresholds and shadow suppression (totalcap.sim.preprocess.bgsub)")
    if done:
        atomic_write_text(report_path, json.dumps(report, indent=1, sort_keys=True) + "\n")
