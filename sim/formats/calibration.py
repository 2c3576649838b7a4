"""``calibration.cal``: the TotalCapture camera calibration, read and written.

File layout (FORMATS.md): ``num_cameras distortion_order`` then 7 lines per camera:
``min_row max_row min_col max_col`` (image bounds, pixels, inclusive); ``fx fy cx cy``
(pixels); ``k`` (radial distortion); three rows of ``R``; ``t``, with
``p_cam = R p_vicon + t`` in metres in the **Vicon Y-up** frame.

The reader converts to the internal Z-up frame (``R_int = R @ ZUP_TO_YUP``), the writer
back (``R = R_int @ YUP_TO_ZUP``); this is the only place where that happens. Checked
ranges (:mod:`totalcap.sim.formats.text`): at least one camera; bounds increasing and at
most :data:`~totalcap.sim.formats.text.MAX_IMAGE_SIDE` pixels wide; ``fx, fy > 0``;
every number finite; ``|t| <=`` :data:`~totalcap.sim.formats.text.MAX_POSITION_M` m;
``R`` a rotation.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import Camera
from totalcap.sim.core.errors import FormatError, atomic_write_text
from totalcap.sim.formats import text as tx

__all__ = ["read_calibration", "format_calibration", "write_calibration"]


def _camera(path: Path, c: int, L: list[tuple[int, str]]) -> Camera:
    """Camera ``c`` (0-based) from its 7 ``(line number, line)`` pairs, in the internal frame."""
    r0, r1, c0, c1 = tx.floats(L[0][1], path, L[0][0], 4, "image bounds (min_row max_row min_col max_col)")
    if not (r1 > r0 and c1 > c0):
        raise FormatError(path, L[0][0], f"image bounds of camera {c + 1}: expected min < max, got rows "
                                         f"{r0:g}..{r1:g}, columns {c0:g}..{c1:g}")
    tx.check_range([r1 - r0 + 1, c1 - c0 + 1], path, L[0][0], f"image size of camera {c + 1}",
                   2, tx.MAX_IMAGE_SIDE, "pixels")
    fx, fy, cx, cy = tx.floats(L[1][1], path, L[1][0], 4, "intrinsics (fx fy cx cy)")
    if not (fx > 0 and fy > 0):
        raise FormatError(path, L[1][0], f"intrinsics of camera {c + 1}: focal lengths must be positive, "
                                         f"got fx {fx:g}, fy {fy:g}")
    (k,) = tx.floats(L[2][1], path, L[2][0], 1, "distortion")
    R = np.array([tx.floats(L[3 + i][1], path, L[3 + i][0], 3, f"rotation row {i + 1}") for i in range(3)])
    t = np.array(tx.floats(L[6][1], path, L[6][0], 3, "translation"))
    tx.check_positions(t, path, L[6][0], f"translation of camera {c + 1} (m)")
    with np.errstate(all="ignore"):
        det, orth = np.linalg.det(R), float(np.abs(R @ R.T - np.eye(3)).max())
    if not abs(det - 1.0) <= 1e-3:
        raise FormatError(path, L[3][0], f"rotation of camera {c + 1} is not a rotation (det {det:.4f})")
    if not orth <= 1e-3:
        raise FormatError(path, L[3][0], f"rotation of camera {c + 1} is not a rotation (|R Rᵀ - I| = {orth:.3g})")
    return Camera(f"cam{c + 1}", int(c1 - c0 + 1), int(r1 - r0 + 1), fx, fy, cx, cy, k, R @ cv.ZUP_TO_YUP, t)


def read_calibration(path: str | os.PathLike) -> list[Camera]:
    """Read a TotalCapture ``calibration.cal`` -> cameras in the internal Z-up frame (module docstring)."""
    path = Path(path)
    lines = tx.numbered_lines(path)
    if not lines:
        raise FormatError(path, 1, "empty calibration file")
    head = lines[0][1].split()
    n = tx.to_int(head[0], path, lines[0][0], "header: number of cameras", lo=1, hi=10_000)
    if len(lines) < 1 + 7 * n:
        raise FormatError(path, lines[-1][0], f"expected {n} cameras of 7 lines each, file ends early")
    return [_camera(path, c, lines[1 + 7 * c: 8 + 7 * c]) for c in range(n)]


def format_calibration(cams: list[Camera]) -> str:
    """Text of a ``calibration.cal`` for ``cams`` (converted back to the Vicon Y-up frame)."""
    out = [f"{len(cams)} 1"]
    for c in cams:
        R = np.asarray(c.R) @ cv.YUP_TO_ZUP
        out.append(f"0 {c.height - 1} 0 {c.width - 1}")
        out.append(f"{c.fx!r} {c.fy!r} {c.cx!r} {c.cy!r}")
        out.append(f"{c.k1!r}")
        out += [" ".join(repr(float(x)) for x in row) for row in R]
        out.append(" ".join(repr(float(x)) for x in c.t))
    return "\n".join(out) + "\n"


def write_calibration(path: str | os.PathLike, cams: list[Camera]) -> None:
    """Write ``calibration.cal`` atomically (see :func:`read_calibration` for the layout)."""
    atomic_write_text(path, format_calibration(cams))
