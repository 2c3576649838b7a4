"""Reader for Xsens MT Manager text exports (``.txt``), and rest statistics of a recording.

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

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError

_RATE = re.compile(r"(?:update|sample|output)\s*rate\s*:\s*([0-9.]+)\s*hz", re.I)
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


def read_xsens_export(path: str | os.PathLike, fps: float | None = None) -> XsensRecording:
    """Read an Xsens MT Manager text export.

    Args:
        path: the ``.txt`` export.
        fps: sample rate to use when neither the header nor a ``SampleTimeFine`` column gives it.

    Returns:
        :class:`XsensRecording` (see there for units and frames).

    Raises:
        FormatError: naming the file, the 1-based line and the column, for a missing header
            row, duplicate or absent data columns, a non-number, a non-unit quaternion, a
            non-orthonormal matrix, or an unknown sample rate.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig", errors="strict").splitlines()
    except UnicodeDecodeError as e:
        raise FormatError(path, None, f"not a UTF-8 text export ({e})") from None
    header: dict[str, str] = {}
    rate = None
    names = None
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
                rate = float(m.group(1))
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
    col = {n: i for i, n in enumerate(names) if n}

    def column(name: str, kind=float) -> np.ndarray | None:
        i = col[name]
        out = np.full(len(rows), np.nan)
        for r, (lineno, f) in enumerate(rows):
            tok = f[i].strip() if i < len(f) else ""
            if tok:
                try:
                    out[r] = float(tok)
                except ValueError:
                    raise FormatError(path, lineno, f"column {name!r}: not a number: {tok!r}") from None
        return None if np.all(np.isnan(out)) else out

    def group(cols) -> np.ndarray | None:
        if not all(c in col for c in cols):
            part = [c for c in cols if c in col]
            if part:
                missing = [c for c in cols if c not in col]
                raise FormatError(path, header_line, f"header row: {part} present but {missing} missing")
            return None
        data = [column(c) for c in cols]
        if all(d is None for d in data):
            return None
        return np.stack([np.full(len(rows), np.nan) if d is None else d for d in data], axis=-1)

    acc = group(("Acc_X", "Acc_Y", "Acc_Z"))
    gyro = group(("Gyr_X", "Gyr_Y", "Gyr_Z"))
    mag = group(("Mag_X", "Mag_Y", "Mag_Z"))
    quat = None
    for qn in _QUAT_NAMES:
        quat = group(qn)
        if quat is not None:
            n = np.linalg.norm(quat, axis=-1)
            bad = np.nonzero(np.abs(n - 1.0) > 1e-2)[0]
            if len(bad):
                r = bad[0]
                raise FormatError(path, rows[r][0], f"columns {list(qn)}: quaternion norm {n[r]:.4f}, expected 1")
            quat = quat / n[:, None]
            break
    if quat is None:
        M = group(_MAT_NAMES)
        if M is not None:
            M = M.reshape(-1, 3, 3)
            ok = ~np.isnan(M).any(axis=(1, 2))
            err = np.full(len(M), 0.0)
            err[ok] = np.abs(np.einsum("nij,nkj->nik", M[ok], M[ok]) - np.eye(3)).max(axis=(1, 2))
            det = np.ones(len(M))
            det[ok] = np.linalg.det(M[ok])
            bad = np.nonzero((err > 1e-2) | (det < 0))[0]
            if len(bad):
                r = bad[0]
                raise FormatError(path, rows[r][0], f"columns Mat[r][c]: not a rotation matrix "
                                                    f"(|M Mᵀ - I| = {err[r]:.3g}, det = {det[r]:.3g})")
            quat = np.full((len(M), 4), np.nan)
            quat[ok] = cv.mat_to_quat(M[ok])
    if acc is None and gyro is None and mag is None and quat is None:
        raise FormatError(path, header_line, "header row: no Acc_*, Gyr_*, Mag_*, Quat_* or Mat[r][c] columns")

    counter = None
    for cn in ("PacketCounter", "Counter"):
        if cn in col:
            c = column(cn)
            if c is not None:
                if np.isnan(c).any():
                    r = int(np.nonzero(np.isnan(c))[0][0])
                    raise FormatError(path, rows[r][0], f"column {cn!r}: empty")
                counter = (_unwrap(c, 65536.0) + c[0]).astype(np.int64)
            break
    fine = column("SampleTimeFine") if "SampleTimeFine" in col else None
    t_fine = None
    if fine is not None and not np.isnan(fine).any():
        t_fine = _unwrap(fine, 2.0 ** 32) * 1e-4
    if rate is None and t_fine is not None and len(t_fine) > 1:
        steps = np.diff(t_fine)
        if counter is not None:
            steps = steps / np.maximum(np.diff(counter), 1)
        rate = 1.0 / float(np.median(steps))
    if rate is None:
        rate = fps
    if rate is None or not rate > 0:
        raise FormatError(path, None, "sample rate: not in the header ('// Update Rate: ...Hz') and no "
                                      "SampleTimeFine column; pass fps=")
    if t_fine is not None:
        time = t_fine
    elif counter is not None:
        time = (counter - counter[0]) / rate
    else:
        time = np.arange(len(rows)) / rate
    return XsensRecording(path=path, fps=float(rate), time=np.asarray(time, float), quat=quat, acc=acc,
                          gyro=gyro, mag=mag, counter=counter, header=header)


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
