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

from totalcap.sim.core.errors import UserError, atomic_path, atomic_write_bytes


def add_arguments(p) -> None:
    p.add_argument("--data", required=True, help="dataset root (TotalCapture layout)")
    p.add_argument("--subject", required=True, help="e.g. S1")
    p.add_argument("--seq", required=True, help="e.g. walking2")
    p.add_argument("--frame", type=int, required=True, help="0-based frame index")
    p.add_argument("--out", required=True, help="output .npz (the mesh goes to the same name with .ply)")
    p.add_argument("--voxel", type=float, default=0.01, help="voxel edge in metres (default 0.01, the paper's 1 cm)")
    p.add_argument("--size", type=float, default=2.4, help="edge of the cubic region, metres (default 2.4)")
    p.add_argument("--center", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="region centre, metres, world Z-up (default: the subject's hull centroid)")
    p.add_argument("--cameras", nargs="+", help="camera names to use (default: all)")
    p.add_argument("--min-views", type=int, help="a voxel seen by fewer cameras is 0 (default ceil(0.75 C))")
    p.add_argument("--drop-worst", type=int, default=0, help="ignore the k lowest camera probabilities (default 0)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")


def run(args) -> int:
    import torch

    from totalcap.sim.formats.totalcapture import iter_mattes, load_sequence

    from totalcap.estimator import pvh as P

    if args.voxel <= 0 or args.size <= 0:
        raise UserError("--voxel and --size must be positive")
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
    if args.frame < 0:
        raise UserError("--frame must be >= 0")
    frames = list(iter_mattes(seq, cams=[c.name for c in cams], start=args.frame, stop=args.frame + 1))
    if not frames:
        raise UserError(f"--frame {args.frame}: the sequence {args.subject} {args.seq} has fewer frames")
    m = torch.from_numpy(np.asarray(frames[0])[None]).to(args.device)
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
    out = Path(args.out)
    if out.suffix != ".npz":
        out = out.with_suffix(".npz")
    with atomic_path(out, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, volume=vol8, center=np.asarray(g.center), size=np.asarray(g.size),
                                n=np.asarray(g.n), voxel=g.voxel, cameras=np.array([c.name for c in cams]),
                                empty_cameras=np.array(info.empty_cameras(0), dtype=str),
                                config=json.dumps({"pvh": P.config_dict(cfg), "data": str(args.data),
                                                   "subject": args.subject, "seq": args.seq, "frame": args.frame}))
    import trimesh

    V, F = P.voxel_surface(vol8 / 255.0, g, 0.5)
    ply = out.with_suffix(".ply")
    atomic_write_bytes(ply, trimesh.Trimesh(V, F, process=False).export(file_type="ply"))
    occ = float((vol8 >= 128).sum()) * float(np.prod(g.voxel))
    print(f"{out}: {n}^3 voxels of {args.voxel * 100:.1f} cm around "
          f"({g.center[0]:.2f}, {g.center[1]:.2f}, {g.center[2]:.2f}) m, {len(cams)} cameras, "
          f"hull volume {occ * 1000:.1f} L; mesh {ply} ({len(F)} triangles)")
    return 0
