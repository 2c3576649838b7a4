"""The one camera model (pinhole + one radial term).

Shared by the generator (rendering) and the estimator (visual hull).

Conventions:
    * ``Camera.R``, ``Camera.t`` map **internal Z-up world points in metres** to the
      camera frame: ``p_cam = R @ p_world + t``. The camera frame is OpenCV's:
      x right, y down, z forward (along the optical axis).
    * Pixels: ``u = fx * x_d + cx`` (column), ``v = fy * y_d + cy`` (row) with
      ``(x_d, y_d) = (1 + k1 r²) (x/z, y/z)``, ``r² = (x/z)² + (y/z)²`` (the radial
      term on normalised coordinates; FORMATS.md marks the real files' exact use
      unconfirmed, ``k1`` there is about 1e-5 and negligible either way).
      Pixel centres are at integer coordinates: pixel (row v, column u) covers
      ``[u-0.5, u+0.5) x [v-0.5, v+0.5)``.
    * ``calibration.cal`` stores ``R``, ``t`` in the **Vicon Y-up** frame in metres; its
      reader and writer (:mod:`totalcap.sim.formats.calibration`) convert.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from totalcap.sim.core import conventions as cv


@dataclass(frozen=True)
class Camera:
    """A calibrated camera. See the module docstring for the conventions.

    Attributes:
        name: e.g. ``"cam1"``.
        width, height: image size in pixels.
        fx, fy, cx, cy: intrinsics in pixels.
        k1: radial distortion on normalised coordinates.
        R: ``(3, 3)`` world (Z-up) -> camera rotation.
        t: ``(3,)`` translation, metres.
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float
    R: np.ndarray
    t: np.ndarray

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates (metres, Z up): ``-Rᵀ t``."""
        return -np.asarray(self.R).T @ np.asarray(self.t)

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` -> camera-frame points ``(..., 3)``."""
        return np.asarray(points) @ np.asarray(self.R).T + np.asarray(self.t)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``(..., 3)`` -> pixels ``(..., 2)`` as (u, v) and depth ``z (...)``.

        Points behind the camera (z <= 0) get NaN pixels.
        """
        pc = self.to_camera(points)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = pc[..., 0] / z
            y = pc[..., 1] / z
        d = 1.0 + self.k1 * (x * x + y * y)
        uv = np.stack([self.fx * x * d + self.cx, self.fy * y * d + self.cy], axis=-1)
        uv[z <= 0] = np.nan
        return uv, z

    def undistort(self, uv: np.ndarray, iterations: int = 12) -> np.ndarray:
        """Pixels ``(..., 2)`` as (u, v) -> undistorted normalised coordinates ``(x/z, y/z)`` ``(..., 2)``.

        The inverse of :meth:`project`'s pixel mapping: ``project(R.T @ ([x, y, 1] * z - t))``
        gives back ``uv``. The radial term is inverted by Newton's method on the radius,
        exact to float precision wherever ``1 + 3 k1 r²`` stays positive (any sane lens);
        NaN for a pixel beyond the turning point of a strong barrel term (no pre-image).
        """
        uv = np.asarray(uv, float)
        xd = (uv[..., 0] - self.cx) / self.fx
        yd = (uv[..., 1] - self.cy) / self.fy
        if self.k1 == 0.0:
            return np.stack([xd, yd], axis=-1)
        rd = np.hypot(xd, yd)
        r = rd.copy()
        for _ in range(iterations):  # solve r (1 + k1 r²) = rd
            r = r - (r * (1.0 + self.k1 * r * r) - rd) / (1.0 + 3.0 * self.k1 * r * r)
        s = np.where(rd > 0, r / np.where(rd > 0, rd, 1.0), 1.0)
        # past the turning point of r (1 + k1 r²) (strong barrel) the pixel has no pre-image
        bad = (1.0 + 3.0 * self.k1 * r * r <= 0) | (np.abs(r * (1.0 + self.k1 * r * r) - rd) > 1e-9 * (1.0 + rd))
        s = np.where(bad, np.nan, s)
        return np.stack([xd * s, yd * s], axis=-1)

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera at another resolution (intrinsics scaled; pixel centres kept consistent)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=int(width), height=int(height), fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5)

    def perturbed(self, rotvec: np.ndarray, dt: np.ndarray) -> "Camera":
        """This camera with its extrinsics perturbed: ``R' = exp(rotvec) R``, ``t' = t + dt``."""
        dR = cv.quat_to_mat(cv.rotvec_to_quat(np.asarray(rotvec, float)))
        return replace(self, R=dR @ np.asarray(self.R), t=np.asarray(self.t) + np.asarray(dt, float))


def look_at(name: str, eye, target, width: int, height: int, f: float, up=(0.0, 0.0, 1.0),
            k1: float = 0.0) -> Camera:
    """A camera at ``eye`` (world, metres) aimed at ``target``, principal point at the image centre."""
    eye = np.asarray(eye, float)
    fwd = np.asarray(target, float) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.asarray(up, float))
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])  # rows: camera axes in world coordinates
    return Camera(name, int(width), int(height), float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0,
                  float(k1), R, -R @ eye)
