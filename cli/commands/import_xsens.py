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

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, UserError, atomic_write_text
from totalcap.sim.core.topology import SENSOR_BONE, TC_SENSORS

_SPLIT = re.compile(r"\s*[:=,\t ]\s*")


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


def _sensor_key(key: str) -> str | None:
    k = key.strip().lower().replace("-", "_")
    for s in TC_SENSORS:
        if s.lower() == k or SENSOR_BONE[s].lower() == k:
            return s
    return None


def read_sensor_map(path: str | Path) -> list[tuple[str, str, int | None]]:
    """Parse a map file into ``[(sensor, value, line)]`` (line None for JSON)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise UserError(f"{path}: cannot read the sensor map: {e.strerror}") from None
    entries: list[tuple[str, str, int | None]] = []
    if text.lstrip().startswith("{"):
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as e:
            raise FormatError(path, e.lineno, f"sensor map: invalid JSON: {e.msg}") from None
        raw = [(k, v, None) for k, v in obj.items()]
    else:
        raw = []
        for ln, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = _SPLIT.split(line, maxsplit=1)
            if len(parts) != 2 or not parts[1].strip():
                raise FormatError(path, ln, f"sensor map: expected 'SENSOR FILE', got {line!r}")
            raw.append((parts[0], parts[1].strip(), ln))
    seen: dict[str, int | None] = {}
    for k, v, ln in raw:
        s = _sensor_key(str(k))
        if s is None:
            raise FormatError(path, ln, f"sensor map: unknown sensor or bone {k!r}; expected one of "
                                        f"{', '.join(TC_SENSORS)} (or their bones {', '.join(SENSOR_BONE.values())})")
        if not isinstance(v, str) or not v:
            raise FormatError(path, ln, f"sensor map: {k}: the file must be a non-empty string")
        if s in seen:
            raise FormatError(path, ln, f"sensor map: {s} listed twice")
        seen[s] = ln
        entries.append((s, v, ln))
    if not entries:
        raise FormatError(path, None, "sensor map: no entries")
    return entries


def resolve_files(map_path: Path, entries, files: list[Path]) -> dict[str, Path]:
    """sensor -> export path: a command-line file by name or unique name part, else a path beside the map."""
    out = {}
    for s, v, ln in entries:
        exact = [f for f in files if f.name.lower() == Path(v).name.lower()]
        part = [f for f in files if v.lower() in f.name.lower()]
        if len(exact) == 1:
            out[s] = exact[0]
        elif len(exact) > 1 or len(part) > 1:
            raise FormatError(map_path, ln, f"sensor map: {s}: {v!r} matches several files: "
                                            f"{sorted(f.name for f in (exact or part))}")
        elif len(part) == 1:
            out[s] = part[0]
        elif (map_path.parent / v).is_file():
            out[s] = map_path.parent / v
        else:
            raise FormatError(map_path, ln, f"sensor map: {s}: no file {v!r} among the given files or beside the map")
    dup = {p for p in out.values() if list(out.values()).count(p) > 1}
    if dup:
        raise UserError(f"sensor map: the same file is mapped to several sensors: {sorted(str(p) for p in dup)}")
    return out


def _brackets(t: np.ndarray, t_out: np.ndarray, max_gap: float):
    """Indices ``i0, i1`` of the input samples around each output time, weight, and a mask of
    output times outside the input span or inside a gap longer than ``max_gap``."""
    i1 = np.clip(np.searchsorted(t, t_out, side="right"), 1, len(t) - 1)
    i0 = i1 - 1
    w = np.clip((t_out - t[i0]) / np.maximum(t[i1] - t[i0], 1e-12), 0.0, 1.0)
    eps = 1e-9
    bad = (t[i1] - t[i0] > max_gap) | (t_out < t[0] - eps) | (t_out > t[-1] + eps)
    return i0, i1, w, bad


def resample_quat(t: np.ndarray, q: np.ndarray, t_out: np.ndarray, max_gap: float) -> np.ndarray:
    """Slerp ``q (N, 4)`` w x y z sampled at ``t (N,)`` s to ``t_out (M,)``; NaN samples skipped, NaN
    where the input has a gap > ``max_gap`` s or does not cover ``t_out``."""
    ok = np.isfinite(q).all(-1)
    out = np.full((len(t_out), 4), np.nan)
    if ok.sum() < 2:
        return out
    tq, qq = t[ok], cv.quat_fix_sign(q[ok])
    i0, i1, w, bad = _brackets(tq, t_out, max_gap)
    out[:] = cv.quat_slerp(qq[i0], qq[i1], w)
    out[bad] = np.nan
    return out


def resample_linear(t: np.ndarray, x: np.ndarray | None, t_out: np.ndarray, max_gap: float) -> np.ndarray:
    """Linear interpolation of ``x (N, 3)`` (or None: all NaN) to ``t_out``, per channel, as :func:`resample_quat`."""
    out = np.full((len(t_out), 3), np.nan)
    if x is None:
        return out
    for c in range(x.shape[1]):
        ok = np.isfinite(x[:, c])
        if ok.sum() < 2:
            continue
        tc, xc = t[ok], x[ok, c]
        i0, i1, w, bad = _brackets(tc, t_out, max_gap)
        out[:, c] = np.where(bad, np.nan, (1 - w) * xc[i0] + w * xc[i1])
    return out


def import_recordings(recs: dict, fps: float = 60.0, max_gap: float = 0.1) -> tuple[dict, dict]:
    """Align and resample ``{sensor: XsensRecording}`` to ``fps``.

    Returns:
        ``(arrays, info)``: ``arrays`` has ``quat (T, 13, 4)`` w x y z, ``acc``, ``gyro``, ``mag``
        ``(T, 13, 3)`` in :data:`totalcap.sim.core.topology.TC_SENSORS` order (NaN where absent or lost);
        ``info`` the alignment used, the span, and per sensor its file, rate and channels.
    """
    if not recs:
        raise UserError("no sensor to import")
    use_counter = all(r.counter is not None for r in recs.values())
    c0 = min(int(r.counter[0]) for r in recs.values()) if use_counter else 0
    t_abs = {s: r.time + ((int(r.counter[0]) - c0) / r.fps if use_counter else 0.0) for s, r in recs.items()}
    start = max(t[0] for t in t_abs.values())
    end = min(t[-1] for t in t_abs.values())
    if end <= start:
        raise UserError("the exports share no common time span"
                        + (" (aligned on their packet counters)" if use_counter else ""))
    T = int(np.floor((end - start) * fps + 1e-6)) + 1
    t_out = start + np.arange(T) / fps
    S = len(TC_SENSORS)
    arr = {"quat": np.full((T, S, 4), np.nan)}
    for k in ("acc", "gyro", "mag"):
        arr[k] = np.full((T, S, 3), np.nan)
    info = {"fps": fps, "frames": T, "alignment": "packet counter" if use_counter else "first samples",
            "span_s": [float(start), float(end)], "sensors": {}}
    for s, r in recs.items():
        i = TC_SENSORS.index(s)
        t = t_abs[s]
        arr["quat"][:, i] = resample_quat(t, r.quat, t_out, max_gap)
        for k in ("acc", "gyro", "mag"):
            arr[k][:, i] = resample_linear(t, getattr(r, k), t_out, max_gap)
        info["sensors"][s] = {"file": str(r.path), "input_fps": r.fps, "samples": len(r),
                              "channels": [k for k in ("quat", "acc", "gyro", "mag") if getattr(r, k) is not None],
                              "lost_output_frames": int((~np.isfinite(arr["quat"][:, i]).all(-1)).sum())}
    info["missing_sensors"] = [s for s in TC_SENSORS if s not in recs]
    return arr, info


def run(args) -> int:
    from totalcap.sim.formats.totalcapture import SensorsWriter
    from totalcap.sim.formats.xsens import read_xsens_export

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
    out = folder / f"{args.seq}_Xsens_AuxFields.sensors"
    with SensorsWriter(out, "aux", info["frames"], TC_SENSORS) as w:
        for t in range(info["frames"]):
            w.write(arr["quat"][t], arr["acc"][t], arr["gyro"][t], arr["mag"][t])
    info["unused_files"] = [str(f) for f in unused]
    atomic_write_text(folder / f"{args.seq}_import_xsens.json", json.dumps(info, indent=2) + "\n")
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
