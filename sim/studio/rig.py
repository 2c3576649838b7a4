"""The camera rig: TotalCapture-like 8 cameras, or one read from a ``calibration.cal``.

The default rig copies what FORMATS.md records of the real studio: 8 cameras around a
capture volume of about 4 x 6 m (the long side along the world X axis), 5-6 m from the
centre, 2-2.5 m high, all aimed at the middle of the volume about 1 m above the floor,
focal lengths 1300-1400 px at 1920 x 1080 with a principal point a few pixels off the
image centre and a tiny radial term (``k1`` ~ 1e-5 on normalised coordinates, as in the
real files). The table below is fixed, not random: the same rig every time.

Frames: internal Z-up world in metres (see :mod:`totalcap.sim.core.camera`). Camera ``cam1`` stands on
+X, in front of a subject in the rest pose (who faces +X); the others follow
counter-clockwise seen from above, ``cam3`` on the subject's left (+Y).
"""
from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from totalcap.sim.core.camera import Camera, look_at
from totalcap.sim.formats.calibration import read_calibration

DESIGN_WIDTH, DESIGN_HEIGHT = 1920, 1080
"""Resolution the default rig is designed at (that of the TotalCapture videos)."""

# name, azimuth (deg, from +X towards +Y), distance from the volume centre (m), height (m),
# focal length fx (px at 1920x1080), fy/fx - 1, principal point offset from the image centre
# (px), k1 (normalised), aim point offset from (0, 0, 1) (m).
_DEFAULT_RIG = (
    ("cam1", 0.0, 5.62, 2.34, 1341.0, 4.0e-4, (4.1, -3.2), 1.2e-5, (0.00, 0.02, 0.00)),
    ("cam2", 44.0, 5.24, 2.11, 1372.5, -3.0e-4, (-2.6, 5.0), -0.8e-5, (0.03, 0.00, 0.04)),
    ("cam3", 91.0, 5.05, 2.46, 1318.2, 6.0e-4, (6.3, 1.7), 2.1e-5, (0.00, -0.03, -0.02)),
    ("cam4", 137.0, 5.41, 2.19, 1390.4, -5.0e-4, (-5.2, -4.4), -1.5e-5, (-0.02, 0.02, 0.03)),
    ("cam5", 181.0, 5.80, 2.28, 1356.7, 2.0e-4, (1.9, 3.6), 0.6e-5, (0.02, 0.00, -0.03)),
    ("cam6", 226.0, 5.33, 2.04, 1307.9, -2.0e-4, (-3.8, -1.1), 2.8e-5, (0.00, 0.03, 0.01)),
    ("cam7", 268.0, 5.12, 2.41, 1363.1, 7.0e-4, (2.7, -5.9), -2.2e-5, (-0.03, -0.01, 0.00)),
    ("cam8", 314.0, 5.47, 2.16, 1329.6, -6.0e-4, (-6.1, 2.4), 1.7e-5, (0.01, -0.02, 0.02)),
)
VOLUME_CENTER = np.array([0.0, 0.0, 1.0])
"""The point (m, Z up) every default camera is aimed at, give or take a few centimetres."""


def default_rig(width: int = 480, height: int = 270) -> list[Camera]:
    """The TotalCapture-like 8-camera rig (``cam1`` .. ``cam8``) at ``width`` x ``height`` pixels.

    Designed at 1920 x 1080 and scaled with :meth:`Camera.scaled` (so the field of view is
    the same at every resolution; use a 16:9 size to keep square pixels).
    """
    cams = []
    for name, az, dist, h, f, aspect, (dcx, dcy), k1, aim in _DEFAULT_RIG:
        a = np.deg2rad(az)
        eye = np.array([dist * np.cos(a), dist * np.sin(a), h])
        cam = look_at(name, eye, VOLUME_CENTER + np.asarray(aim), DESIGN_WIDTH, DESIGN_HEIGHT, f, k1=k1)
        cam = replace(cam, fy=f * (1.0 + aspect), cx=cam.cx + dcx, cy=cam.cy + dcy)
        cams.append(cam.scaled(width, height))
    return cams


def load_rig(path: str | os.PathLike | None, width: int = 480, height: int = 270) -> list[Camera]:
    """Cameras from a TotalCapture ``calibration.cal`` at ``path``, scaled to ``width`` x ``height``;
    the :func:`default_rig` when ``path`` is None.

    Raises :class:`totalcap.sim.core.errors.FormatError` for a malformed file.
    """
    if path is None:
        return default_rig(width, height)
    return [c.scaled(width, height) for c in read_calibration(path)]
