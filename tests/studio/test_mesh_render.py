"""The triangle rasterizer (sim/studio/mesh_render.py) against a ray cast of the same mesh."""
from __future__ import annotations

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import look_at
from totalcap.sim.studio import body_mesh as bm
from totalcap.sim.studio.humanoid import BodyShape
from totalcap.sim.studio.mesh_render import rasterize_silhouette
from totalcap.sim.studio.rig import default_rig

if not bm.DEFAULT_BODY_DATA.is_file():
    pytest.skip(f"{bm.DEFAULT_BODY_DATA} is absent (build it with scripts/derive_body_model.py)",
                allow_module_level=True)


@pytest.fixture(scope="module")
def posed():
    sk = BodyShape().skeleton()
    body = bm.fit_phenotype(sk, 70.0, "male")
    gq = np.tile(np.array([1.0, 0, 0, 0]), (1, sk.num_joints, 1))
    for n in ("LeftForeArm", "LeftHand", "LeftHand_End"):
        gq[0, sk.index(n)] = cv.axis_angle_to_quat(np.array([1.0, 0, 0]), 1.0)
    return body.pose(gq, sk.rest_positions()[None, 0])[0], body.faces


def ray_cast(cam, vertices, faces) -> np.ndarray:
    """Oracle: a pixel is inside when the ray through its centre (lens term undone) meets a
    triangle (Möller-Trumbore over every triangle, both sides)."""
    H, W = cam.height, cam.width
    uv = np.stack(np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float), indexing="xy"), -1).reshape(-1, 2)
    pv, _ = cam.project(vertices)  # only the pixels near the mesh's image are cast (the rest miss)
    near = np.all((uv >= np.nanmin(pv, 0) - 2) & (uv <= np.nanmax(pv, 0) + 2), axis=1)
    xy = cam.undistort(uv[near])
    d_cam = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    d = d_cam @ np.asarray(cam.R)                                   # camera -> world directions
    o = cam.center
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    hit = np.zeros(len(d), bool)
    for i in range(0, len(d), 64):
        D = d[i:i + 64, None, :]
        p = np.cross(D, e2[None])
        det = np.einsum("rfc,fc->rf", p, e1)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - a
        u = np.einsum("rfc,fc->rf", p, s) * inv
        q = np.cross(s, e1)
        v = np.einsum("rc,fc->rf", D[:, 0], q) * inv
        t = np.einsum("fc,fc->f", q, e2)[None] * inv
        hit[i:i + 64] = np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0), axis=1)
    out = np.zeros(H * W, bool)
    out[near] = hit
    return out.reshape(H, W)


@pytest.mark.parametrize("which", ["pinhole", "rig_cam1", "strong_k1"])
def test_silhouette_matches_ray_cast(posed, which):
    verts, faces = posed
    if which == "pinhole":
        cam = look_at("c", (3.5, 1.0, 1.2), (0.0, 0.0, 0.9), 96, 96, 80.0)
    elif which == "strong_k1":  # a wide lens with a strong radial term, the body off-centre
        cam = look_at("c", (3.0, -1.0, 1.0), (0.0, 0.6, 1.0), 96, 96, 60.0, k1=-0.2)
    else:
        cam = default_rig(160, 90)[0]
    mask = rasterize_silhouette(cam, verts, faces)
    oracle = ray_cast(cam, verts, faces)
    assert oracle.sum() > 150
    # measured: 0 differing pixels on each camera (the tolerance leaves room for edge pixels)
    diff = mask ^ oracle
    assert diff.sum() <= max(4, 0.01 * oracle.sum()), (which, int(diff.sum()), int(oracle.sum()))


def test_nothing_behind_the_camera(posed):
    verts, faces = posed
    cam = look_at("c", (3.5, 0.0, 1.0), (6.0, 0.0, 1.0), 64, 64, 50.0)  # looking away
    assert not rasterize_silhouette(cam, verts, faces).any()
