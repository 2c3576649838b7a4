"""Xsens MT Manager text exports (``.txt``): the reader, the import of one export per sensor into
one TotalCapture IMU stream (:func:`read_sensor_map`, :func:`resolve_files`,
:func:`import_recordings`), and rest statistics of a recording.

File layout (see ``shared/data/imu/``): ``//`` header lines (``Update Rate: 100.0Hz`` or
``Sample rate: 50.0Hz``, ``Filter Profile: ...`` / ``Scenario: ...``, firmware, ...), then a
tab-separated header row, then one tab-separated row per sample. Empty fields are common
(whole unused columns, trailing tabs). Columns read here:

* ``PacketCounter`` or ``Counter`` — sample counter (wraps at 65536; unwrapped here).
* ``SampleTimeFine`` — time in 100 µs ticks (wraps at 2³²; unwrapped here).
* ``Acc_X..Z`` — m/s², sensor frame, gravity included (+9.81 along up at rest).
* ``Gyr_X..Z`` — rad/s, sensor frame. ``Mag_X..Z`` — a.u. (Earth field ≈ 1), sensor frame.
* ``Quat_w..z`` (or ``Quat_q0..q3``) — orientation, **w x y z**, sensor -> Xsens global.
* ``Mat[r][c]`` — the same orientation as a rotation matrix, row ``r``, column ``c``
  (1-based; MT Manager lists the columns in column-major order, which does not matter
  because they are read by name). It is **sensor -> global**: ``R @ acc ≈ [0, 0, +9.81]``
  at rest. Checked on both OpenSense exports in ``shared/data/imu``: averaged over each
  whole walk, ``R @ acc`` is ``[-0.02, 0.01, 9.88]`` and ``[-0.02, 0.01, 9.79]`` m/s² while the
  transpose gives ``[-2.6, -2.5, -0.5]`` and ``[-0.2, -0.5, 2.5]`` (``tests/sim/test_xsens.py``;
  at rest alone the tibia's pose cannot tell the two apart), matching the MTw manual's "Mat [R#][C#] Rotation matrix
  format [Row][Column] (DCM)" of R_GS.

The Xsens global frame is Z up, X magnetic north; this reader keeps it (converting it to
the world frame needs the studio's heading, a calibration matter).
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, UserError
from totalcap.sim.core.interpolation import slerp_at
from totalcap.sim.core.topology import SENSOR_BONE, TC_SENSORS
from totalcap.sim.formats import text as tx

_RATE = re.compile(r"(?:update|sample|output)\s*rate\s*:\s*(\S+?)\s*hz", re.I)
_MAX_VALUE = 1e6  # largest accepted |value| of a data column (m/s², rad/s, a.u.)
_MAX_TICKS = 2.0 ** 32  # counters and SampleTimeFine (100 µs ticks) wrap below this
_QUAT_NAMES = (("Quat_w", "Quat_x", "Quat_y", "Quat_z"), ("Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3"))
_MAT_NAMES = tuple(f"Mat[{r}][{c}]" for r in (1, 2, 3) for c in (1, 2, 3))


@dataclass
class XsensRecording:
    """One sensor's MT Manager export, in the file's own frames (sensor frame, Xsens global).

    Attributes:
        path: the file read.
        fps: sample rate, Hz (header, else from ``SampleTimeFine``, else the caller's).
        time: ``(N,)`` s from the first sample (from ``SampleTimeFine``, else the counter, else the row index).
        quat: ``(N, 4)`` w x y z sensor -> Xsens global, or None (from ``Quat_*`` or ``Mat[r][c]``).
        acc: ``(N, 3)`` m/s² sensor frame with gravity, or None. ``gyro``: rad/s or None.
        mag: ``(N, 3)`` a.u. or None. Empty fields inside a present column are NaN.
        counter: ``(N,)`` unwrapped packet counter (int) or None; gaps mean lost packets.
        header: the ``//`` lines as ``{key: value}`` (``'Update Rate': '100.0Hz'``, ...).
    """

    path: Path
    fps: float
    time: np.ndarray
    quat: np.ndarray | None
    acc: np.ndarray | None
    gyro: np.ndarray | None
    mag: np.ndarray | None
    counter: np.ndarray | None = None
    header: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time)


def _unwrap(x: np.ndarray, period: float) -> np.ndarray:
    d = np.diff(x)
    return x - x[0] + np.concatenate([[0.0], np.cumsum(np.where(d < -period / 2, period, 0.0))])


def _parse_lines(path: Path, lines: list[str]):
    """Split an export into ``(header {key: value}, rate or None, column names, header row line,
    data rows [(line, fields)])``."""
    header: dict[str, str] = {}
    rate = None
    names = header_line = None
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        if line.lstrip().startswith("//"):
            text = line.lstrip()[2:].strip()
            if ":" in text:
                k, v = text.split(":", 1)
                header[k.strip()] = v.strip()
            m = _RATE.search(text)
            if m:
                rate = tx.to_float(m.group(1), path, lineno, "header: sample rate (Hz)")
                tx.check_range(rate, path, lineno, "header: sample rate", *tx.SAMPLE_RATE_HZ, "Hz")
            continue
        fields = line.split("\t")
        if names is None:
            names = [f.strip() for f in fields]
            while names and names[-1] == "":
                names.pop()
            dup = sorted({n for n in names if n and names.count(n) > 1})
            if dup:
                raise FormatError(path, lineno, f"header row: duplicate columns {dup}")
            header_line = lineno
            continue
        if len(fields) > len(names) and any(f.strip() for f in fields[len(names):]):
            raise FormatError(path, lineno, f"{len(fields)} fields but the header row (line {header_line}) "
                                            f"names {len(names)} columns")
        rows.append((lineno, fields))
    if names is None:
        raise FormatError(path, None, "no header row (a tab-separated line of column names after the // lines)")
    return header, rate, names, header_line, rows


class _Columns:
    """The data rows of an export, read by column name (empty fields NaN)."""

    def __init__(self, path: Path, names: list[str], header_line: int, rows):
        self.path, self.header_line, self.rows = path, header_line, rows
        self.col = {n: i for i, n in enumerate(names) if n}

    def column(self, name: str) -> np.ndarray | None:
        """Column ``name`` as floats (NaN where empty), None when it is all empty."""
        i = self.col[name]
        out = np.full(len(self.rows), np.nan)
        for r, (lineno, f) in enumerate(self.rows):
            tok = f[i].strip() if i < len(f) else ""
            if tok:
                out[r] = tx.to_float(tok, self.path, lineno, f"column {name!r}", allow_nan=True)
                lim = _MAX_TICKS if name in ("SampleTimeFine", "PacketCounter", "Counter") else _MAX_VALUE
                if abs(out[r]) > lim:
                    raise FormatError(self.path, lineno, f"column {name!r}: {tok} is out of range [-{lim:g}, {lim:g}]")
        return None if np.all(np.isnan(out)) else out

    def group(self, cols) -> np.ndarray | None:
        """Columns ``cols`` stacked ``(N, len(cols))``; None when absent or all empty."""
        if not all(c in self.col for c in cols):
            part = [c for c in cols if c in self.col]
            if part:
                missing = [c for c in cols if c not in self.col]
                raise FormatError(self.path, self.header_line, f"header row: {part} present but {missing} missing")
            return None
        data = [self.column(c) for c in cols]
        if all(d is None for d in data):
            return None
        return np.stack([np.full(len(self.rows), np.nan) if d is None else d for d in data], axis=-1)


def _orientation(c: _Columns) -> np.ndarray | None:
    """``(N, 4)`` w x y z from the ``Quat_*`` columns, else the ``Mat[r][c]`` ones, else None."""
    for qn in _QUAT_NAMES:
        quat = c.group(qn)
        if quat is not None:
            n = np.linalg.norm(quat, axis=-1)
            bad = np.nonzero(np.abs(n - 1.0) > 1e-2)[0]
            if len(bad):
                r = bad[0]
                raise FormatError(c.path, c.rows[r][0], f"columns {list(qn)}: quaternion norm {n[r]:.4f}, expected 1")
            return quat / n[:, None]
    M = c.group(_MAT_NAMES)
    if M is None:
        return None
    M = M.reshape(-1, 3, 3)
    ok = ~np.isnan(M).any(axis=(1, 2))
    err = np.full(len(M), 0.0)
    err[ok] = np.abs(np.einsum("nij,nkj->nik", M[ok], M[ok]) - np.eye(3)).max(axis=(1, 2))
    det = np.ones(len(M))
    det[ok] = np.linalg.det(M[ok])
    bad = np.nonzero((err > 1e-2) | (det < 0))[0]
    if len(bad):
        r = bad[0]
        raise FormatError(c.path, c.rows[r][0], f"columns Mat[r][c]: not a rotation matrix "
                                                f"(|M Mᵀ - I| = {err[r]:.3g}, det = {det[r]:.3g})")
    quat = np.full((len(M), 4), np.nan)
    quat[ok] = cv.mat_to_quat(M[ok])
    return quat


def _timing(c: _Columns, rate: float | None, fps: float | None):
    """``(rate Hz, time (N,) s, counter (N,) int or None)`` from the header rate, the counter and
    ``SampleTimeFine`` (see :class:`XsensRecording`)."""
    counter = None
    for cn in ("PacketCounter", "Counter"):
        if cn in c.col:
            k = c.column(cn)
            if k is not None:
                if np.isnan(k).any():
                    r = int(np.nonzero(np.isnan(k))[0][0])
                    raise FormatError(c.path, c.rows[r][0], f"column {cn!r}: empty")
                counter = (_unwrap(k, 65536.0) + k[0]).astype(np.int64)
            break
    fine = c.column("SampleTimeFine") if "SampleTimeFine" in c.col else None
    t_fine = None
    if fine is not None and not np.isnan(fine).any():
        t_fine = _unwrap(fine, 2.0 ** 32) * 1e-4
    if rate is None and t_fine is not None and len(t_fine) > 1:
        steps = np.diff(t_fine)
        if counter is not None:
            steps = steps / np.maximum(np.diff(counter), 1)
        with np.errstate(divide="ignore"):
            rate = 1.0 / float(np.median(steps))
        if not tx.SAMPLE_RATE_HZ[0] <= rate <= tx.SAMPLE_RATE_HZ[1]:
            raise FormatError(c.path, c.header_line, f"column 'SampleTimeFine': gives a sample rate of {rate:g} Hz, "
                                                     f"outside [{tx.SAMPLE_RATE_HZ[0]:g}, {tx.SAMPLE_RATE_HZ[1]:g}]")
    if rate is None:
        rate = fps
    if rate is None or not rate > 0:
        raise FormatError(c.path, None, "sample rate: not in the header ('// Update Rate: ...Hz') and no "
                                        "SampleTimeFine column; pass fps=")
    if t_fine is not None:
        time = t_fine
    elif counter is not None:
        time = (counter - counter[0]) / rate
    else:
        time = np.arange(len(c.rows)) / rate
    return float(rate), np.asarray(time, float), counter


def read_xsens_export(path: str | os.PathLike, fps: float | None = None) -> XsensRecording:
    """Read an Xsens MT Manager text export (UTF-8, through :mod:`totalcap.sim.formats.text`).

    Args:
        path: the ``.txt`` export.
        fps: sample rate to use when neither the header nor a ``SampleTimeFine`` column gives it.

    Returns:
        :class:`XsensRecording` (see there for units and frames).

    Raises:
        FormatError: naming the file, the 1-based line and the column, for a missing header
            row, duplicate or absent data columns, a non-number or a value beyond ±1e6, a
            non-unit quaternion, a non-orthonormal matrix, or an unknown or implausible sample
            rate (accepted: 0.1 Hz to 10 kHz).
    """
    path = Path(path)
    header, rate, names, header_line, rows = _parse_lines(path, tx.read_lines(path))
    c = _Columns(path, names, header_line, rows)
    acc = c.group(("Acc_X", "Acc_Y", "Acc_Z"))
    gyro = c.group(("Gyr_X", "Gyr_Y", "Gyr_Z"))
    mag = c.group(("Mag_X", "Mag_Y", "Mag_Z"))
    quat = _orientation(c)
    if acc is None and gyro is None and mag is None and quat is None:
        raise FormatError(path, header_line, "header row: no Acc_*, Gyr_*, Mag_*, Quat_* or Mat[r][c] columns")
    rate, time, counter = _timing(c, rate, fps)
    return XsensRecording(path=path, fps=rate, time=time, quat=quat, acc=acc,
                          gyro=gyro, mag=mag, counter=counter, header=header)


# ---------------------------------------------------------------------------
# Import: one export per sensor + a sensor map -> one TotalCapture IMU stream
# ---------------------------------------------------------------------------
_SPLIT = re.compile(r"\s*[:=,\t ]\s*")


def _sensor_key(key: str) -> str | None:
    k = key.strip().lower().replace("-", "_")
    for s in TC_SENSORS:
        if s.lower() == k or SENSOR_BONE[s].lower() == k:
            return s
    return None


def read_sensor_map(path: str | Path) -> list[tuple[str, str, int | None]]:
    """Parse a map file into ``[(sensor, value, line)]`` (line None for JSON)."""
    path = Path(path)
    text = tx.read_text(path)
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
    *_, bad = _brackets(tq, t_out, max_gap)
    out[:] = slerp_at(tq, qq, t_out)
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


# ---------------------------------------------------------------------------
# Rest statistics (real recordings and simulated ones, the same estimator for both)
# ---------------------------------------------------------------------------
def still_segment(rec: XsensRecording, seconds: float = 1.0) -> slice:
    """The ``seconds``-long window of ``rec`` that moves least.

    "Moves least" = the smallest summed per-axis variance of the gyro, or of the
    accelerometer when the file has no gyro (the OpenSense exports). Windows with NaN
    are skipped.
    """
    x = rec.gyro if rec.gyro is not None else rec.acc
    if x is None:
        raise ValueError(f"{rec.path}: no gyro or accelerometer to find a still segment in")
    w = max(2, int(round(seconds * rec.fps)))
    if len(x) < w:
        raise ValueError(f"{rec.path}: {len(x)} samples, shorter than a {seconds} s window")
    c1 = np.concatenate([np.zeros((1, 3)), np.cumsum(x, 0)])
    c2 = np.concatenate([np.zeros((1, 3)), np.cumsum(x * x, 0)])
    var = ((c2[w:] - c2[:-w]) - (c1[w:] - c1[:-w]) ** 2 / w).sum(-1) / w
    var = np.where(np.isnan(var), np.inf, var)
    i = int(np.argmin(var))
    return slice(i, i + w)


def rest_noise(acc: np.ndarray, gyro: np.ndarray | None = None) -> dict:
    """Noise statistics of a still segment: ``acc (N, 3)`` m/s², ``gyro (N, 3)`` rad/s or None.

    The per-axis noise std is estimated from first differences, ``std(diff(x)) / √2``,
    which is the white-noise std and ignores a slow drift or sway that a plain std
    would count. Returns ``{'acc_std': (3,), 'gyro_std': (3,) or None, 'gravity': |mean acc|,
    'acc_std_raw': (3,) plain std}``.
    """
    acc = np.asarray(acc, float)
    out = {
        "acc_std": np.std(np.diff(acc, axis=0), axis=0) / np.sqrt(2.0),
        "acc_std_raw": np.std(acc, axis=0),
        "gravity": float(np.linalg.norm(acc.mean(0))),
        "gyro_std": None,
    }
    if gyro is not None:
        out["gyro_std"] = np.std(np.diff(np.asarray(gyro, float), axis=0), axis=0) / np.sqrt(2.0)
    return out
