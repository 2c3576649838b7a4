"""The camera rig: TotalCapture-like 8 cameras, one read from a ``calibration.cal``, or a random studio.

The default rig copies what FORMATS.md records of the real studio: 8 cameras around a
capture volume of about 4 x 6 m (the long side along the world X axis), 5-6 m from the
centre, 2-2.5 m high, all aimed at the middle of the volume about 1 m above the floor,
focal lengths 1300-1400 px at 1920 x 1080 with a principal point a few pixels off the
image centre and a tiny radial term (``k1`` ~ 1e-5 on normalised coordinates, as in the
real files). The table below is fixed, not random: the same rig every time.

Frames: internal Z-up world in metres (see :mod:`totalcap.sim.core.camera`). Camera ``cam1`` stands on
+X, in front of a subject in the rest pose (who faces +X); the others follow
counter-clockwise seen from above, ``cam3`` on the subject's left (+Y).

:func:`random_rig` draws a studio around these figures (:class:`RigRanges`: 6-12 cameras on
a ring of 4-7 m radius, 1.25-3.35 m high, lenses of 1000-1800 px at 1920 x 1080), every camera
aimed near the volume's middle with its focal length capped so that the capture volume
(:data:`CAPTURE_VOLUME`) fits its image: the training studios of a model that is not tied to
one rig. The default rig and the real TotalCapture figures lie inside the ranges.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace

import numpy as np

from totalcap.sim.core import conventions as cv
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


CAPTURE_VOLUME = (1.5, 2.5)
"""``(radius, height)`` in metres of the vertical cylinder standing on the floor at the volume
centre (x = y = 0) that every camera of :func:`random_rig` sees whole: a standing subject with
room to move 1.5 m, as high as the estimator's capture region looks
(``totalcap.estimator.pvh.capture_region``: floor points seen together with the point 2.5 m
above). The default rig sees a cylinder of 1.75 m radius whole."""


@dataclass(frozen=True)
class RigRanges:
    """The distribution :func:`random_rig` draws from. Ranges are ``(lo, hi)``, uniform unless
    said otherwise; ``±x`` jitters are uniform in ``[-x, x]``, drawn per camera.

    Attributes:
        cameras: camera count, an integer in ``[lo, hi]``.
        radius_m: the ring's mean horizontal distance from the volume centre (m); the real
            studio's cameras stand 5-6 m from the centre.
        ellipse: the ring's aspect ``a``: x radii ``x sqrt(a)``, y radii ``/ sqrt(a)`` (the real
            volume is longer along world X).
        radius_jitter: ± relative change of each camera's distance.
        azimuth_jitter: ± change of each camera's azimuth, as a fraction of the even spacing
            ``360 / n`` degrees (the ring starts at a uniform random azimuth).
        height_m, height_jitter_m: the ring's mean camera height and its ± per camera (m).
        aim_height_m: height of the point the ring is aimed at, above the volume centre (m).
        aim_jitter_m: ± offset per camera and axis of its own aim point (m): pitch and yaw jitter.
        roll_deg: ± roll about the optical axis (degrees).
        focal_px: the rig's lens, fx in pixels at 1920 x 1080, log-uniform; ``focal_jitter``:
            ± relative per camera; each fx is then capped so that :data:`CAPTURE_VOLUME` fits
            the image with ``margin_px`` pixels to spare.
        aspect_jitter: ± ``fy / fx - 1``.
        principal_offset_px: ± offset of the principal point from the image centre, per axis
            (px at 1920 x 1080).
        k1: ± the radial term on normalised coordinates (the real files: about 1e-5).
    """

    cameras: tuple[int, int] = (6, 12)
    radius_m: tuple[float, float] = (4.0, 7.0)
    ellipse: tuple[float, float] = (1.0, 1.3)
    radius_jitter: float = 0.12
    azimuth_jitter: float = 0.3
    height_m: tuple[float, float] = (1.6, 3.0)
    height_jitter_m: float = 0.35
    aim_height_m: tuple[float, float] = (0.8, 1.2)
    aim_jitter_m: float = 0.25
    roll_deg: float = 2.0
    focal_px: tuple[float, float] = (1000.0, 1800.0)
    focal_jitter: float = 0.04
    margin_px: float = 20.0
    aspect_jitter: float = 1.0e-3
    principal_offset_px: float = 8.0
    k1: float = 3.0e-5


def volume_points(radius: float | None = None, height: float | None = None, k: int = 32) -> np.ndarray:
    """``(2 k + 2, 3)`` points (m, Z up) outlining the capture cylinder (default :data:`CAPTURE_VOLUME`):
    ``k`` points round its bottom and top circles and the centres of both."""
    r, h = CAPTURE_VOLUME if radius is None else (radius, height)
    a = 2 * np.pi * np.arange(k) / k
    ring = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(k)], -1)
    return np.concatenate([ring, ring + [0.0, 0.0, h], [[0.0, 0.0, 0.0], [0.0, 0.0, h]]])


def max_focal_to_fit(cam: Camera, points: np.ndarray, margin_px: float) -> float:
    """The largest ``fx`` (keeping ``fy / fx``, the principal point and ``k1``) at which every
    point of ``points (N, 3)`` (world, m) projects at least ``margin_px`` inside ``cam``'s image;
    0 when a point is behind the camera or the principal point is within the margin."""
    pc = cam.to_camera(points)
    if (pc[:, 2] <= 0).any():
        return 0.0
    x, y = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    d = 1.0 + cam.k1 * (x * x + y * y)            # the radial factor does not depend on f
    f = np.inf
    for n, c, size, s in ((x * d, cam.cx, cam.width, 1.0), (y * d, cam.cy, cam.height, cam.fy / cam.fx)):
        lo, hi = c - margin_px, (size - 1) - margin_px - c
        if lo <= 0 or hi <= 0:
            return 0.0
        with np.errstate(divide="ignore"):
            f = min(f, np.min(np.where(n > 0, hi / (s * n), np.inf)), np.min(np.where(n < 0, lo / (-s * n), np.inf)))
    return float(f)


def random_rig(rng: np.random.Generator, base: RigRanges | None = None, width: int = 480,
               height: int = 270) -> list[Camera]:
    """A random studio drawn from ``base`` (default :class:`RigRanges`), ``cam1`` .. ``camN`` counter-
    clockwise round the ring seen from above, at ``width`` x ``height`` pixels (designed at
    1920 x 1080 and scaled as :func:`default_rig`). Deterministic in ``rng``'s state: the same
    number of draws in the same order whatever the values.
    """
    r = base or RigRanges()
    n = int(rng.integers(r.cameras[0], r.cameras[1] + 1))
    radius, aspect = rng.uniform(*r.radius_m), rng.uniform(*r.ellipse)
    ring_h, aim_h = rng.uniform(*r.height_m), rng.uniform(*r.aim_height_m)
    lens = math.exp(rng.uniform(math.log(r.focal_px[0]), math.log(r.focal_px[1])))
    start = rng.uniform(0.0, 2 * np.pi)
    pts = volume_points()

    def u(lim: float) -> float:      # one ± jitter
        return float(rng.uniform(-lim, lim))

    cams = []
    for k in range(n):
        az = start + (k + u(r.azimuth_jitter)) * 2 * np.pi / n
        dist = radius * (1.0 + u(r.radius_jitter))
        eye = np.array([dist * math.sqrt(aspect) * math.cos(az), dist / math.sqrt(aspect) * math.sin(az),
                        ring_h + u(r.height_jitter_m)])
        aim = np.array([u(r.aim_jitter_m), u(r.aim_jitter_m), aim_h + u(r.aim_jitter_m)])
        roll, f = math.radians(u(r.roll_deg)), lens * (1.0 + u(r.focal_jitter))
        fy_fx, dcx, dcy, k1 = 1.0 + u(r.aspect_jitter), u(r.principal_offset_px), u(r.principal_offset_px), u(r.k1)
        cam = look_at(f"cam{k + 1}", eye, aim, DESIGN_WIDTH, DESIGN_HEIGHT, 1.0, k1=k1)
        Rm = cv.quat_to_mat(cv.rotvec_to_quat(np.array([0.0, 0.0, roll]))) @ cam.R   # about the optical axis
        cam = replace(cam, R=Rm, t=-Rm @ eye, fy=fy_fx, cx=cam.cx + dcx, cy=cam.cy + dcy)
        f = min(f, max_focal_to_fit(cam, pts, r.margin_px))
        cams.append(replace(cam, fx=f, fy=f * fy_fx).scaled(width, height))
    return cams
