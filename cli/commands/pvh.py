"""``totalcap pvh``: the probabilistic visual hull of one frame, as a volume and a mesh.

Reads the dataset through :func:`totalcap.sim.formats.totalcapture.load_sequence` and
:func:`~totalcap.sim.formats.totalcapture.iter_mattes`. The region is a cube of ``--size``
metres centred on the subject (the occupancy centroid of a coarse hull, in all three
axes), or one you give with ``--center``. Writes ``--out`` (``.npz``: ``volume (nx, ny, nz) uint8``
occupancy x 255 indexed along world X, Y, Z; ``center``, ``size``, ``n``, ``voxel``
in metres, world Z-up; ``cameras``; ``config`` JSON) and beside it a ``.ply`` of the
occupancy >= 0.5 voxels' surface (blocky, no scikit-image needed) for viewing.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from totalcap.cli import options as opt
from totalcap.sim.core.errors import UserError, atomic_path, atomic_write_bytes


MAX_N = 1024
"""Most voxels per edge of the region (``--size / --voxel``): 1024³ bytes is 1 GiB per volume."""


def _npz_path(out) -> Path:
    """The volume's file: ``--out`` with the suffix ``.npz``."""
    out = Path(out)
    try:
        return out if out.suffix == ".npz" else out.with_suffix(".npz")
    except ValueError:                      # '' or '..': no file name to give a suffix
        raise UserError(f"--out {str(out)!r}: not a file name") from None


def add_arguments(p) -> None:
    p.add_argument("--data", type=opt.text, required=True, help="dataset root (TotalCapture layout)")
    p.add_argument("--subject", type=opt.text, required=True, help="e.g. S1")
    p.add_argument("--seq", type=opt.text, required=True, help="e.g. walking2")
    p.add_argument("--frame", type=opt.integer(0, None, "a frame index (0 or more)"), required=True,
                   help="0-based frame index")
    p.add_argument("--out", type=opt.text, required=True, help="output .npz (the mesh goes to the same name with .ply)")
    p.add_argument("--voxel", type=opt.positive, default=0.01,
                   help="voxel edge in metres (default 0.01, the paper's 1 cm)")
    p.add_argument("--size", type=opt.positive, default=2.4, help="edge of the cubic region, metres (default 2.4)")
    p.add_argument("--center", type=opt.number(what="a coordinate in metres"), nargs=3, metavar=("X", "Y", "Z"),
                   help="region centre, metres, world Z-up (default: the subject's hull centroid)")
    p.add_argument("--cameras", type=opt.text, nargs="+", help="camera names to use (default: all)")
    p.add_argument("--min-views", type=opt.count, help="a voxel seen by fewer cameras is 0 (default ceil(0.75 C))")
    p.add_argument("--drop-worst", type=opt.integer(0, None, "a camera count (0 or more)"), default=0,
                   help="ignore the k lowest camera probabilities (default 0)")
    p.add_argument("--device", type=opt.device, default="cpu", help="torch device (default cpu)")


def run(args) -> int:
    import torch

    from totalcap.estimator import pvh as P

    from totalcap.sim.core.outputs import check_output_file

    if args.voxel <= 0 or args.size <= 0:
        raise UserError("--voxel and --size must be positive")
    if round(args.size / args.voxel) > MAX_N:
        raise UserError(f"--size {args.size:g} / --voxel {args.voxel:g} gives {args.size / args.voxel:.0f} voxels "
                        f"per edge; at most {MAX_N}")
    if args.voxel > args.size:
        raise UserError(f"--voxel {args.voxel:g} m is larger than the region (--size {args.size:g} m)")
    if Path(args.out).is_dir():
        raise UserError(f"--out {args.out}: a folder; give the volume's file name (e.g. {Path(args.out) / 'v.npz'})")
    out = _npz_path(args.out)
    for path in (out, out.with_suffix(".ply")):     # what is written, checked before the work
        check_output_file(path, "--out")
    cams, frame = _cameras_and_frame(args)
    m = torch.from_numpy(np.asarray(frame)[None]).to(args.device)
    cfg = P.PVHConfig(min_views=args.min_views, drop_worst=args.drop_worst)
    cams = P.cameras_for_mattes(cams, m.shape[-1], m.shape[-2])
    arr = P.CameraArray(cams, device=args.device)
    n = max(1, int(round(args.size / args.voxel)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if args.center is None:
            g = P.place_grids(m, arr, P.capture_region(cams, cfg=cfg), args.size, n, cfg, floor=None)[0]
            if g is None:
                raise UserError(f"frame {args.frame}: no visual hull found (mattes empty or inconsistent); "
                                "give --center to compute the volume anyway")
        else:
            g = P.Grid(args.center, args.size, n)
        vol, info = P.pvh(m, arr, g, cfg, return_info=True)
    for w in caught:
        print(f"warning: {w.message}")
    vol8 = P.to_uint8(vol[0])
    _save_volume(out, vol8, g, cams, info, cfg, args)
    ply, F = _save_mesh(out, vol8, g)
    occ = float((vol8 >= 128).sum()) * float(np.prod(g.voxel))
    print(f"{out}: {n}^3 voxels of {args.voxel * 100:.1f} cm around "
          f"({g.center[0]:.2f}, {g.center[1]:.2f}, {g.center[2]:.2f}) m, {len(cams)} cameras, "
          f"hull volume {occ * 1000:.1f} L; mesh {ply} ({len(F)} triangles)")
    return 0


def _cameras_and_frame(args) -> tuple[list, np.ndarray]:
    """The cameras of ``--data --subject --seq`` with a matte video (those of ``--cameras``) and
    their mattes ``(C, H, W)`` of ``--frame``; a :class:`UserError` for what is missing."""
    from totalcap.sim.formats.totalcapture import iter_mattes, load_sequence

    seq = load_sequence(args.data, args.subject, args.seq)
    if not seq.cameras:
        raise UserError(f"{args.data}: no calibration.cal found")
    cams = [c for c in seq.cameras if c.name in seq.matte_paths]
    if not cams:
        raise UserError(f"{args.subject} {args.seq}: no matte videos found")
    if args.cameras:
        names = {c.name for c in cams}
        bad = [c for c in args.cameras if c not in names]
        if bad:
            raise UserError(f"--cameras: not in the calibration: {', '.join(bad)} (have {', '.join(sorted(names))})")
        cams = [c for c in cams if c.name in set(args.cameras)]
    if args.drop_worst >= len(cams):
        raise UserError(f"--drop-worst {args.drop_worst}: must be less than the {len(cams)} cameras used")
    if args.min_views is not None and args.min_views > len(cams):
        raise UserError(f"--min-views {args.min_views}: more than the {len(cams)} cameras used")
    if args.frame < 0:
        raise UserError("--frame must be >= 0")
    frames = list(iter_mattes(seq, cams=[c.name for c in cams], start=args.frame, stop=args.frame + 1))
    if not frames:
        raise UserError(f"--frame {args.frame}: the sequence {args.subject} {args.seq} has fewer frames")
    return cams, frames[0]


def _save_volume(out: Path, vol8: np.ndarray, g, cams, info, cfg, args) -> None:
    """The ``.npz``: uint8 volume, its grid (metres), the cameras and the settings."""
    from totalcap.estimator import pvh as P

    with atomic_path(out, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, volume=vol8, center=np.asarray(g.center), size=np.asarray(g.size),
                                n=np.asarray(g.n), voxel=g.voxel, cameras=np.array([c.name for c in cams]),
                                empty_cameras=np.array(info.empty_cameras(0), dtype=str),
                                config=json.dumps({"pvh": P.config_dict(cfg), "data": str(args.data),
                                                   "subject": args.subject, "seq": args.seq, "frame": args.frame}))


def _save_mesh(out: Path, vol8: np.ndarray, g):
    """The ``.ply`` beside ``out``: the 0.5 level surface of the volume; ``(path, faces)``."""
    import trimesh

    from totalcap.estimator import pvh as P

    V, F = P.voxel_surface(vol8 / 255.0, g, 0.5)
    ply = out.with_suffix(".ply")
    atomic_write_bytes(ply, trimesh.Trimesh(V, F, process=False).export(file_type="ply"))
    return ply, F
