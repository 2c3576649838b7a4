"""The one reading layer of the text formats: bytes -> text -> checked numbers.

Every text reader of :mod:`totalcap.sim.formats` (TotalCapture ground truth, ``.sensors``,
IMU calibrations, ``calibration.cal``, ``manifest.json``, ``shard.json``, BVH, Xsens exports)
reads its file with :func:`read_text` and converts its numeric fields with :func:`to_float`,
:func:`to_int` or :func:`floats`, so that every problem is a
:class:`~totalcap.sim.core.errors.FormatError` naming the file, the 1-based line and the field.

Decoding: the bytes must be UTF-8; a leading byte-order mark is dropped. Any other encoding
is refused (the message gives the line and offset of the first byte that is not UTF-8).

Ranges (checked by the readers with :func:`check_range`; a value outside is a FormatError):

* every number: finite (no NaN or inf), unless a reader says that NaN means "lost";
* positions, offsets and translations: ``|x| <=`` :data:`MAX_POSITION_M` metres (in the
  file's unit: :data:`MAX_POSITION_M` divided by metres per unit);
* frame times: within :data:`FRAME_TIME_S` seconds; sample rates within
  :data:`SAMPLE_RATE_HZ`;
* counts (frames, sensors, cameras): integers within ``[0, MAX_COUNT]`` (a reader asks
  for ``>= 1`` where none makes no sense);
* intrinsics: focal lengths ``> 0``; image bounds increasing, sizes ``<=`` :data:`MAX_IMAGE_SIDE`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from totalcap.sim.core.errors import FormatError

MAX_POSITION_M = 1e4
"""Largest accepted ``|position|`` / ``|offset|`` / ``|translation|``, metres (10 km)."""
FRAME_TIME_S = (1e-4, 10.0)
"""Accepted seconds per frame (10 kHz down to 0.1 Hz)."""
SAMPLE_RATE_HZ = (0.1, 1e4)
"""Accepted sample rates, Hz (the inverse of :data:`FRAME_TIME_S`)."""
MAX_COUNT = 10_000_000
"""Largest accepted count (frames, sensors, cameras) in a header."""
MAX_IMAGE_SIDE = 100_000
"""Largest accepted image width / height, pixels."""


def read_text(path: str | os.PathLike, fallback: str | None = None) -> str:
    """The text of ``path``: its bytes decoded as UTF-8, a leading byte-order mark dropped.

    ``fallback`` (e.g. ``'latin-1'``) decodes a file that is not UTF-8 instead of refusing it,
    for formats whose fields are ASCII and whose exporters write comments in a local code page
    (HDM05's AMC files name a folder "für Bonn" in Latin-1).

    Raises:
        FormatError: the file cannot be read, or is not UTF-8 and no ``fallback`` is given
            (line and byte offset named).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise FormatError(path, None, f"cannot read: {e.strerror or e}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        if fallback is not None:
            return data.decode(fallback)
        line = data.count(b"\n", 0, e.start) + 1
        raise FormatError(path, line, f"not UTF-8 text: byte 0x{data[e.start]:02x} at offset {e.start} "
                                      f"(save the file as UTF-8)") from None


def read_lines(path: str | os.PathLike, fallback: str | None = None) -> list[str]:
    """:func:`read_text` split into lines (``str.splitlines``: LF, CRLF and CR ends)."""
    return read_text(path, fallback).splitlines()


def numbered_lines(path: str | os.PathLike) -> list[tuple[int, str]]:
    """The non-blank lines of ``path`` as ``(1-based line number, line)``."""
    return [(i + 1, ln) for i, ln in enumerate(read_lines(path)) if ln.strip()]


def to_float(token: str, path, line: int | None, field: str, *, allow_nan: bool = False) -> float:
    """``token`` as a finite float (NaN too with ``allow_nan``), else a FormatError naming ``field``."""
    try:
        v = float(token)
    except (ValueError, TypeError):
        raise FormatError(path, line, f"{field}: not a number: {str(token).strip()!r}") from None
    if not np.isfinite(v) and not (allow_nan and np.isnan(v)):
        raise FormatError(path, line, f"{field}: NaN or infinite value {str(token).strip()!r}")
    return v


def to_int(token, path, line: int | None, field: str, lo: int = 0, hi: int = MAX_COUNT) -> int:
    """``token`` (a string of digits or a JSON integer) as an int within ``[lo, hi]``."""
    if isinstance(token, bool) or not isinstance(token, (str, int, np.integer)):
        raise FormatError(path, line, f"{field}: expected an integer, got {token!r}")
    try:
        v = int(token)
    except ValueError:
        raise FormatError(path, line, f"{field}: not an integer: {str(token).strip()!r}") from None
    if not lo <= v <= hi:
        raise FormatError(path, line, f"{field}: {v} is out of range [{lo}, {hi}]")
    return v


def floats(text: str, path, line: int | None, n: int, field: str) -> list[float]:
    """The ``n`` whitespace-separated finite numbers of ``text``, else a FormatError."""
    parts = text.split()
    if len(parts) != n:
        raise FormatError(path, line, f"{field}: expected {n} numbers, found {len(parts)}: {text.strip()!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise FormatError(path, line, f"{field}: not a number in {text.strip()!r}") from None
    if not np.all(np.isfinite(vals)):
        raise FormatError(path, line, f"{field}: NaN or inf in {text.strip()!r}")
    return vals


def check_range(values, path, line: int | None, field: str, lo: float = -np.inf, hi: float = np.inf,
                unit: str = "") -> None:
    """FormatError unless every value is finite and within ``[lo, hi]``."""
    v = np.asarray(values, float)
    bad = ~np.isfinite(v) | (v < lo) | (v > hi)
    if np.any(bad):
        x = v[bad].flat[0]
        u = f" {unit}" if unit else ""
        raise FormatError(path, line, f"{field}: {x:g}{u} is out of range [{lo:g}, {hi:g}]{u}")


def check_positions(values, path, line: int | None, field: str, metres_per_unit: float = 1.0) -> None:
    """FormatError unless every coordinate is within ``±MAX_POSITION_M`` metres (given in file units)."""
    lim = MAX_POSITION_M / metres_per_unit
    check_range(values, path, line, field, -lim, lim)


def read_json(path: str | os.PathLike, what: str):
    """The JSON value of ``path`` (through :func:`read_text`); invalid JSON is a FormatError."""
    try:
        return json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise FormatError(path, e.lineno, f"{what}: invalid JSON: {e.msg}") from None
    except RecursionError:
        raise FormatError(path, None, f"{what}: nested too deeply") from None


def json_number(obj: dict, key: str, path, field: str, lo: float, hi: float, default=None) -> float:
    """``obj[key]`` as a float within ``[lo, hi]`` (``default`` when absent); FormatError otherwise."""
    if key not in obj:
        return default
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise FormatError(path, None, f"{field}: expected a number, got {v!r}")
    check_range(v, path, None, field, lo, hi)
    return float(v)
