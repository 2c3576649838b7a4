"""Silhouettes of a closed triangle mesh by rasterizing its projected triangles (no depth test).

A silhouette needs no depth: a pixel is inside when its centre lies in the image of any
triangle. For a closed surface every ray that meets it crosses a triangle facing the camera
first, so back faces are culled (about half the work). Vertices go through
:meth:`totalcap.sim.core.camera.Camera.project` (the lens term ``k1`` included); each
triangle is then filled with straight edges between its projected corners, which differs
from the curved image of a distorted edge by far less than a pixel for triangles this small.

Pixel ``(row r, column c)`` has its centre at ``(u, v) = (c, r)`` (OpenCV's convention), and
a centre on an edge counts as inside. Triangles are filled in groups of equal bounding-box
size class (1, 2, 4, ... pixels), each group with one vectorized edge-function test.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core.camera import Camera


def front_faces(cam: Camera, vertices: np.ndarray, faces: np.ndarray, near: float = 0.05) -> np.ndarray:
    """Indices of the triangles facing ``cam`` (outward normals) with all corners beyond ``near`` m."""
    v = np.asarray(vertices, float)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    n = np.cross(b - a, c - a)
    facing = np.einsum("fc,fc->f", n, cam.center - a) > 0
    z = cam.to_camera(v)[:, 2]
    return np.nonzero(facing & np.all(z[faces] > near, axis=1))[0]


def rasterize_silhouette(cam: Camera, vertices: np.ndarray, faces: np.ndarray, near: float = 0.05) -> np.ndarray:
    """``(H, W)`` bool mask of the pixels whose centre lies in a projected front-facing triangle
    of the closed mesh ``vertices (V, 3)`` (metres, world frame), ``faces (F, 3)``."""
    H, W = cam.height, cam.width
    mask = np.zeros((H, W), bool)
    tri = faces[front_faces(cam, vertices, faces, near)]
    if len(tri) == 0:
        return mask
    uv, _ = cam.project(np.asarray(vertices, float))
    P = uv[tri]                                                   # (F, 3, 2)
    lo = np.ceil(P.min(axis=1)).astype(int)
    hi = np.floor(P.max(axis=1)).astype(int)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [W - 1, H - 1])
    keep = np.all(hi >= lo, axis=1)
    P, lo, hi = P[keep], lo[keep], hi[keep]
    size = (hi - lo).max(axis=1) + 1
    cls = np.ceil(np.log2(size)).astype(int)
    for k in np.unique(cls):
        sel = cls == k
        _fill(mask, P[sel], lo[sel], hi[sel], 1 << int(k))
    return mask


def _fill(mask: np.ndarray, P: np.ndarray, lo: np.ndarray, hi: np.ndarray, s: int,
          chunk_px: int = 2_000_000) -> None:
    """Fill triangles ``P (n, 3, 2)`` whose bounding boxes ``lo..hi`` fit in ``s × s`` pixels."""
    off = np.stack(np.meshgrid(np.arange(s), np.arange(s), indexing="xy"), -1).reshape(-1, 2)
    step = max(1, chunk_px // (s * s))
    for i in range(0, len(P), step):
        p, l0, h0 = P[i:i + step], lo[i:i + step], hi[i:i + step]
        q = l0[:, None, :] + off[None]                            # (n, s², 2) pixel centres (u, v)
        inside = np.all(q <= h0[:, None, :], axis=2)
        e0 = _edge(p[:, 1], p[:, 2], q)
        e1 = _edge(p[:, 2], p[:, 0], q)
        e2 = _edge(p[:, 0], p[:, 1], q)
        pos = (e0 >= 0) & (e1 >= 0) & (e2 >= 0)
        neg = (e0 <= 0) & (e1 <= 0) & (e2 <= 0)
        hit = inside & (pos | neg)
        mask[q[..., 1][hit], q[..., 0][hit]] = True


def _edge(a: np.ndarray, b: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Edge function of the edge ``a -> b`` (each ``(n, 2)``) at the points ``q (n, m, 2)``."""
    return ((b[:, None, 0] - a[:, None, 0]) * (q[..., 1] - a[:, None, 1])
            - (b[:, None, 1] - a[:, None, 1]) * (q[..., 0] - a[:, None, 0]))
