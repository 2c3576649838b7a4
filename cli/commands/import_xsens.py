"""``totalcap import-xsens``: Xsens MT Manager text exports -> a TotalCapture ``.sensors`` stream.

A user with their own Xsens sensors exports one ``.txt`` per sensor from MT Manager
(:func:`totalcap.sim.formats.xsens.read_xsens_export`) and says which sensor sits on which bone in a
map file. This command aligns the sensors in time, resamples them to 60 Hz (slerp for the
orientation, linear for acc/gyro/mag) and writes
``OUT/<subject>/<seq>/<seq>_Xsens_AuxFields.sensors`` (13 values per sensor: quaternion
w x y z sensor -> Xsens global, acc m/s², gyro rad/s, mag a.u.), which
``totalcap.sim.formats.totalcapture.load_sequence(OUT, subject, seq)`` and the inertial estimator read.

Map file: JSON ``{"Pelvis": "MT_..._00B42279.txt", ...}`` or text, one ``KEY VALUE`` per line
(separated by spaces, tabs, ``:``, ``=`` or ``,``; ``#`` starts a comment). KEY is a
TotalCapture sensor (``Pelvis``, ``L_UpArm``, ... any case) or its Vicon bone (``Hips``,
``LeftArm``, ...). VALUE is a file given on the command line (its name, or a unique part of
it such as the sensor id ``00B42279``) or a path relative to the map file.

Time alignment: when every export has a packet counter, samples are aligned on it (the
counter is shared by sensors recorded together); otherwise the first samples are taken as
simultaneous. The output covers the span all sensors share. Output samples inside a gap of
the input longer than ``--max-gap`` (lost packets), and channels an export lacks, are
written as ``nan`` (a lost sample / a channel without data). Sensors missing from the map
are written as ``nan`` throughout (the estimator lets their bones follow its rule for bones
without a sensor).
"""
from __future__ import annotations

import json
import re
from pathlib import Path

from totalcap.sim.core.errors import FormatError, UserError, atomic_write_text
from totalcap.sim.core.topology import TC_SENSORS
from totalcap.sim.formats import layout
from totalcap.sim.formats.xsens import import_recordings, read_sensor_map, read_xsens_export, resolve_files


def add_arguments(parser) -> None:
    parser.add_argument("files", nargs="*", metavar="FILES", help="MT Manager .txt exports, one per sensor")
    parser.add_argument("--map", required=True, metavar="FILE",
                        help="sensor -> export file map (JSON object or 'KEY VALUE' lines)")
    parser.add_argument("--out", required=True, metavar="DIR", help="dataset root to write into")
    parser.add_argument("--subject", default="S1", help="subject folder name (default S1)")
    parser.add_argument("--seq", default="recording1", help="sequence name, letters then digits (default recording1)")
    parser.add_argument("--fps", type=float, default=60.0, help="output rate, Hz (default 60)")
    parser.add_argument("--max-gap", type=float, default=0.1, metavar="S",
                        help="input gaps longer than this (s) are written as lost samples (default 0.1)")
    parser.add_argument("--input-fps", type=float, default=None,
                        help="sample rate of the exports when their header does not give it")


def run(args) -> int:
    from totalcap.sim.formats.totalcapture import SensorsWriter

    if not re.fullmatch(r"[a-z]+\d+", args.seq):
        raise UserError(f"--seq {args.seq!r}: a sequence name is lower-case letters then digits (e.g. recording1)")
    if not re.fullmatch(r"[Ss]\d+", args.subject):
        raise UserError(f"--subject {args.subject!r}: expected S followed by a number (e.g. S1)")
    if not args.fps > 0 or not args.max_gap > 0:
        raise UserError("--fps and --max-gap must be positive")
    map_path = Path(args.map)
    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            raise UserError(f"{f}: no such file")
    paths = resolve_files(map_path, read_sensor_map(map_path), files)
    unused = [f for f in files if f not in paths.values()]
    recs = {}
    for s, p in paths.items():
        r = read_xsens_export(p, fps=args.input_fps)
        if r.quat is None:
            raise FormatError(p, None, "no orientation columns (Quat_* or Mat[r][c]): export the orientation "
                                       "output in MT Manager; the inertial estimator needs it")
        recs[s] = r
    arr, info = import_recordings(recs, args.fps, args.max_gap)
    subject = args.subject.upper()
    folder = Path(args.out) / subject / args.seq
    out = folder / layout.sensors_aux_name(args.seq)
    with SensorsWriter(out, "aux", info["frames"], TC_SENSORS) as w:
        for t in range(info["frames"]):
            w.write(arr["quat"][t], arr["acc"][t], arr["gyro"][t], arr["mag"][t])
    info["unused_files"] = [str(f) for f in unused]
    atomic_write_text(folder / layout.import_record_name(args.seq), json.dumps(info, indent=2) + "\n")
    print(f"wrote {out}: {info['frames']} frames at {args.fps:g} Hz, {len(recs)} sensors "
          f"(aligned on {info['alignment']})")
    if info["missing_sensors"]:
        print(f"  not in the map (written as nan): {', '.join(info['missing_sensors'])}")
    for s, d in info["sensors"].items():
        lacks = [k for k in ("acc", "gyro", "mag") if k not in d["channels"]]
        if lacks:
            print(f"  {s}: the export has no {'/'.join(lacks)} (written as nan)")
    if unused:
        print(f"  ignored (not in the map): {', '.join(f.name for f in unused)}")
    return 0
