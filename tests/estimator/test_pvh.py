"""PVH oracles: CameraArray.pixel_index == the pixel of Camera.project; hulls of analytically rendered
spheres and boxes; monotonicity in the number of cameras; empty mattes; cache; mesh.

The analytic silhouettes and the rig are fixtures of tests/estimator/conftest.py."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from totalcap.estimator import pvh as P
from totalcap.sim.core.camera import look_at


def hull_volume(mattes, cams, grid, **kw):
    vol = P.pvh(torch.from_numpy(mattes)[None], cams, grid, **kw)
    return float((vol >= 0.5).sum()) * float(np.prod(grid.voxel)), vol


# ---------------------------------------------------------------------------
def _pixel_index_reference(cam, pts):
    """Oracle: the pixel containing ``Camera.project``'s (u, v), for world points ``(N, 3)``:
    flat index ``(N,)`` (0 where unseen), ``seen (N,)``, and the distance (px) of (u, v) + 0.5
    to the nearest pixel edge (where a rounding difference may pick the neighbour)."""
    uv, z = cam.project(pts)
    s = uv + 0.5
    with np.errstate(invalid="ignore"):
        seen = (z > 0) & (s[:, 0] >= 0) & (s[:, 0] < cam.width) & (s[:, 1] >= 0) & (s[:, 1] < cam.height)
    cell = np.floor(np.where(seen[:, None], s, 0.0))
    idx = np.where(seen, cell[:, 1] * cam.width + cell[:, 0], 0).astype(np.int64)
    edge = np.where(seen, np.abs(s - np.round(s)).min(-1), np.inf)
    border = np.minimum(np.abs(s[:, 0]), np.abs(s[:, 0] - cam.width))
    border = np.minimum(border, np.minimum(np.abs(s[:, 1]), np.abs(s[:, 1] - cam.height)))
    return idx, seen, np.minimum(edge, np.where(np.isnan(border), np.inf, border))


def test_pixel_index_equals_camera_project(rig):
    rng = np.random.default_rng(0)
    cams = [look_at("a", [4, 1, 2], [0, 0, 1], 640, 480, 500.0, k1=0.08),
            look_at("b", [-3, -4, 2.5], [0.2, 0.1, 0.8], 320, 240, 300.0, k1=-0.05)]
    cams += rig()[:2]
    from dataclasses import replace  # fy != fx, principal point off centre
    cams = [replace(c, fy=c.fy * 1.01, cx=c.cx + 3.3, cy=c.cy - 2.1) for c in cams]
    cams = [c.scaled(320, 240) for c in cams]
    pts = rng.uniform([-6, -6, -1], [6, 6, 4], (2, 2000, 3))     # many behind or outside a camera
    for dtype, margin in ((torch.float64, 1e-9), (torch.float32, 1e-2)):
        arr = P.CameraArray(cams, dtype=dtype)
        pc = torch.einsum("cij,bnj->bcin", arr.R, torch.from_numpy(pts).to(dtype)) + arr.t[None, :, :, None]
        idx, seen = arr.pixel_index(pc)
        assert idx.shape == seen.shape == (2, len(cams), pts.shape[1]) and idx.dtype == torch.long
        for b in range(2):
            for i, c in enumerate(cams):
                ref, ref_seen, edge = _pixel_index_reference(c, pts[b])
                _, z = c.project(pts[b])
                assert (z <= 0).any() and (ref_seen).any() and (~ref_seen & (z > 0)).any()  # all cases
                clear = edge > margin     # float rounding may pick the neighbour within `margin` px
                assert clear.mean() > 0.95
                np.testing.assert_array_equal(seen[b, i].numpy()[clear], ref_seen[clear])
                np.testing.assert_array_equal(idx[b, i].numpy()[clear], ref[clear])
        # a slice of the cameras: the same result for those cameras
        sub, sub_seen = arr.pixel_index(pc[:, 1:3], cam=slice(1, 3))
        assert torch.equal(sub, idx[:, 1:3]) and torch.equal(sub_seen, seen[:, 1:3])


def test_sphere_volume_within_2_percent_on_1cm_grid(rig, render_sphere):
    cams = rig()
    centre, r = np.array([0.3, -0.2, 1.1]), 0.3
    mattes = render_sphere(cams, centre, r)
    grid = P.Grid(centre + 0.02, 0.8, 80)  # 1 cm voxels, off-centre on purpose
    v, _ = hull_volume(mattes, cams, grid)
    true = 4 / 3 * np.pi * r ** 3
    assert abs(v / true - 1) < 0.02, v / true        # measured 1.0 %
    assert v >= 0.97 * true  # a visual hull contains the object (up to pixel quantisation)


def test_box_volume_within_5_percent_and_rotated_box_contained(rig, render_box):
    cams = rig()
    lo, hi = np.array([-0.15, -0.1, -0.3]), np.array([0.15, 0.1, 0.3])
    centre = np.array([0.0, 0.0, 0.9])  # at the aim point, so the rig looks along the faces
    grid = P.Grid(centre, [0.6, 0.6, 0.8], [60, 60, 80])  # 1 cm voxels
    true = np.prod(hi - lo)
    # Faces along the rig's main viewing directions (cam1/cam5 along X, cam3/cam7 along Y):
    # the hull is the box up to the perspective wedges, a few per cent.
    v, _ = hull_volume(render_box(cams, lo, hi, np.eye(3), centre), cams, grid)
    assert 0.99 < v / true < 1.05, v / true
    # Rotated 23 deg, no camera looks along a face: the true visual hull is an octagonal
    # prism, larger than the box (about +30 %), but it must contain the box.
    a = 0.4
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    v, vol = hull_volume(render_box(cams, lo, hi, R, centre), cams, grid)
    local = (grid.centers() - centre) @ R
    inside = np.all(np.abs(local) < hi - 0.015, axis=-1)  # 1.5 voxels from the faces
    assert inside.sum() > 0.7 * true / 1e-6
    assert bool(torch.all(vol[0][torch.from_numpy(inside)] >= 0.5))
    assert 1.0 < v / true < 1.5


def test_fewer_cameras_never_shrink_the_hull_and_grow_it(rig, render_sphere):
    cams = rig()
    centre, r = np.array([0.0, 0.3, 1.0]), 0.35
    mattes = torch.from_numpy(render_sphere(cams, centre, r))[None]
    grid = P.Grid(centre, 1.2, 40)
    cfg = P.PVHConfig(min_views=1)
    full = P.pvh(mattes, cams, grid, cfg)
    sizes = []
    for keep in ([0, 2, 4, 6], [0, 1, 2, 3, 4, 5], [1, 4], list(range(8))):
        sub = P.pvh(mattes[:, keep], [cams[i] for i in keep], grid, cfg)
        assert torch.all(sub >= full - 1e-6)
        sizes.append(int((sub >= 0.5).sum()))
    assert sizes[2] > sizes[0] > sizes[3] and sizes[1] > sizes[3]
    # drop_worst is monotone too, and never smaller than the product
    for k in (1, 2):
        cfgk = P.PVHConfig(min_views=1, drop_worst=k)
        fk = P.pvh(mattes, cams, grid, cfgk)
        assert torch.all(fk >= full - 1e-6)
        sub = P.pvh(mattes[:, [0, 2, 4, 6]], [cams[i] for i in [0, 2, 4, 6]], grid, cfgk)
        assert torch.all(sub >= fk - 1e-6)


def test_drop_worst_survives_a_hole_in_one_matte(rig, render_sphere):
    cams = rig()
    centre, r = np.array([0.0, 0.0, 1.0]), 0.3
    m = render_sphere(cams, centre, r)
    m[3] = 0
    m[3, :5, :5] = 255  # cam4 sees almost nothing (not empty): the product carves everything
    grid = P.Grid(centre, 0.8, 40)
    true = 4 / 3 * np.pi * r ** 3
    v0, _ = hull_volume(m, cams, grid, cfg=P.PVHConfig(footprint=False))
    v1, _ = hull_volume(m, cams, grid, cfg=P.PVHConfig(drop_worst=1, footprint=False))  # 2 cm voxels: centres
    assert v0 < 0.05 * true
    assert abs(v1 / true - 1) < 0.045                # measured 2.2 %


def test_empty_matte_is_reported_and_abstains(rig, render_sphere):
    cams = rig()
    centre, r = np.array([0.0, 0.0, 1.0]), 0.3
    m = render_sphere(cams, centre, r)
    grid = P.Grid(centre, 0.8, 40)
    v_ref, vol_ref = hull_volume(m[[0, 1, 2, 4, 5, 6, 7]], [cams[i] for i in [0, 1, 2, 4, 5, 6, 7]], grid,
                                 cfg=P.PVHConfig(min_views=6))
    m[3] = 0
    with pytest.warns(RuntimeWarning, match="cam4"):
        vol, info = P.pvh(torch.from_numpy(np.stack([m, m]))[:, :], cams, grid, P.PVHConfig(min_views=6),
                          return_info=True)
    assert info.empty.shape == (2, 8) and info.empty[:, 3].all() and info.empty.sum() == 2
    assert info.empty_cameras(1) == ["cam4"]
    torch.testing.assert_close(vol[0], vol_ref[0])
    # all cameras empty: a zero volume, no crash
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vol = P.pvh(torch.zeros(1, 8, 270, 480, dtype=torch.uint8), cams, grid)
    assert float(vol.sum()) == 0.0


def test_out_of_view_voxels_abstain_and_min_views(rig, render_sphere):
    cams = rig()
    # a grid far outside the studio: no camera sees it -> 0, whatever the mattes
    far = P.Grid([0.0, 0.0, 30.0], 1.0, 10)  # high above the cameras' view
    ones = torch.full((1, 8, 270, 480), 255, dtype=torch.uint8)
    assert float(P.pvh(ones, cams, far, P.PVHConfig(min_views=1)).sum()) == 0
    # inside: full mattes give occupancy 1 where enough cameras see
    near = P.Grid([0.0, 0.0, 1.0], 1.0, 10)
    assert torch.all(P.pvh(ones, cams, near) == 1)
    # float mattes give the same answer as uint8
    m = torch.from_numpy(render_sphere(cams, [0, 0, 1], 0.3))[None]
    torch.testing.assert_close(P.pvh(m.float() / 255, cams, near), P.pvh(m, cams, near))


def test_batched_grids_and_supersample_and_chunking(rig, render_sphere):
    cams = rig()
    ms, grids = [], []
    for c in ([0.2, 0.1, 1.0], [-0.5, 0.4, 0.9]):
        ms.append(render_sphere(cams, c, 0.3))
        grids.append(P.Grid(c, 1.0, 20))
    batch = P.pvh(torch.from_numpy(np.stack(ms)), cams, grids, chunk=10_000)
    for b in range(2):
        single = P.pvh(torch.from_numpy(ms[b])[None], cams, grids[b])
        torch.testing.assert_close(batch[b], single[0])
    # same sphere at the two places -> (nearly) the same volume: placement follows the data
    assert abs(float(batch[0].sum()) - float(batch[1].sum())) < 0.05 * float(batch[0].sum())
    ss = P.pvh(torch.from_numpy(ms[0])[None], cams, grids[0], P.PVHConfig(supersample=3, footprint=False))
    true_vox = 4 / 3 * np.pi * 0.3 ** 3 / 0.05 ** 3
    assert abs(float(ss.sum()) / true_vox - 1) < 0.02  # mean occupancy = fraction of voxel inside (measured 1.0 %)
    # resolution mismatch is handled by scaling the cameras
    half = [c.scaled(960, 540) for c in cams]
    torch.testing.assert_close(P.pvh(torch.from_numpy(ms[0])[None], half, grids[0]),
                               P.pvh(torch.from_numpy(ms[0])[None], cams, grids[0]))


def test_place_grids_centroid_and_capture_region(rig, render_sphere):
    cams = rig()
    region = P.capture_region(cams, voxel=0.1)
    lo = np.asarray(region.center) - np.asarray(region.size) / 2
    hi = lo + np.asarray(region.size)
    assert np.all(lo[:2] < -1.5) and np.all(hi[:2] > 1.5) and lo[2] < 0 and hi[2] >= 2.4
    centres = [np.array([0.8, -0.6, 1.0]), np.array([-1.0, 0.5, 0.8])]
    m = torch.from_numpy(np.stack([render_sphere(cams, c, 0.3) for c in centres]))
    grids = P.place_grids(m, cams, region, size=2.4, n=30, floor=None)
    for g, c in zip(grids, centres):
        assert np.linalg.norm(np.asarray(g.center) - c) < 0.03
        assert g.n == (30, 30, 30) and g.size == (2.4, 2.4, 2.4)
    # standing on the floor: horizontal centroid, bottom face `margin` below the floor
    for g, c in zip(P.place_grids(m, cams, region, size=2.0, n=16, floor=0.05, margin=0.1), centres):
        assert np.linalg.norm(np.asarray(g.center[:2]) - c[:2]) < 0.03 and g.center[2] == pytest.approx(0.95)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert P.place_grids(torch.zeros(1, 8, 270, 480, dtype=torch.uint8), cams, region) == [None]


def test_grid_local_world_round_trip_and_voxel_surface():
    g = P.Grid([1.0, 2.0, 0.5], [2.0, 1.0, 3.0], [4, 2, 6])
    c = g.centers()
    assert c.shape == (4, 2, 6, 3)
    np.testing.assert_allclose(c[0, 0, 0], [0.25, 1.75, -0.75])
    q = g.to_local(c)
    assert np.all(np.abs(q) < 0.5)
    np.testing.assert_allclose(g.to_world(q), c)
    assert P.Grid.from_dict(g.to_dict()) == g
    # surface of a 2x3x4 block of unit voxels: closed, outward, area and volume exact
    import trimesh
    vol = np.zeros((6, 6, 6))
    vol[1:3, 1:4, 1:5] = 1
    V, F = P.voxel_surface(vol, P.Grid([0, 0, 0], 6.0, 6))
    mesh = trimesh.Trimesh(V, F, process=False)
    assert mesh.is_watertight
    assert mesh.area == pytest.approx(2 * (2 * 3 + 3 * 4 + 2 * 4))
    assert mesh.volume == pytest.approx(24.0)  # positive: faces point outwards


def test_cache_round_trip(tmp_path):
    cache = P.PVHCache(tmp_path)
    f = tmp_path / "a.bin"
    f.write_bytes(b"abc")
    d = P.file_digest([f])
    k1 = cache.key(d, n=30, size=2.4)
    assert k1 == cache.key(d, size=2.4, n=30) and k1 != cache.key(d, n=16, size=2.4)
    f.write_bytes(b"abd")
    assert cache.key(P.file_digest([f]), n=30, size=2.4) != k1
    assert cache.load(k1) is None
    vols = np.random.default_rng(0).integers(0, 256, (3, 4, 4, 4), dtype=np.uint8)
    cache.save(k1, vols, np.zeros((3, 3)), [2.4] * 3, [4] * 3)
    z = cache.load(k1)
    np.testing.assert_array_equal(z["volumes"], vols)
    assert list(tmp_path.glob("*.tmp*")) == []


def _sphere_dataset(root, cams, centres, radius, render_sphere):
    """A TotalCapture-layout folder with matte videos of a ball (via the project's writers)."""
    from totalcap.sim.formats.calibration import write_calibration
    from totalcap.sim.formats.mattes import MatteWriter

    write_calibration(root / "calibration.cal", cams)
    d = root / "S1" / "walking2"
    d.mkdir(parents=True)
    frames = [render_sphere(cams, c, radius) for c in centres]
    for k, c in enumerate(cams):
        with MatteWriter(d / f"TC_S1_walking2_{c.name}_matte.mkv", c.width, c.height) as w:
            for f in frames:
                w.write(f[k])


def test_cli_pvh_writes_volume_and_mesh(rig, render_sphere, tmp_path, capsys):
    import trimesh

    from totalcap.cli import main

    cams = rig(240, 136)
    centre, r = np.array([0.4, -0.3, 1.0]), 0.35
    _sphere_dataset(tmp_path, cams, [centre + [0.5, 0, 0], centre], r, render_sphere)
    out = tmp_path / "out" / "f1.npz"
    rc = main(["pvh", "--data", str(tmp_path), "--subject", "S1", "--seq", "walking2", "--frame", "1",
               "--out", str(out), "--voxel", "0.02", "--size", "1.2"])
    assert rc == 0
    z = np.load(out)
    assert z["volume"].shape == (60, 60, 60) and z["volume"].dtype == np.uint8
    np.testing.assert_allclose(z["center"], centre, atol=0.03)  # placed on frame 1, not frame 0
    v = float((z["volume"] >= 128).sum()) * 0.02 ** 3
    assert abs(v / (4 / 3 * np.pi * r ** 3) - 1) < 0.03  # 2 cm voxels, 136-row images (measured 1.5 %)
    mesh = trimesh.load(out.with_suffix(".ply"), process=False)
    assert abs(mesh.volume - v) < 1e-6  # closed and outward (edge-touching voxels may be non-manifold)
    # user mistakes: a clean message, exit status 2, no traceback
    assert main(["pvh", "--data", str(tmp_path), "--subject", "S1", "--seq", "walking2", "--frame", "9",
                 "--out", str(out)]) == 2
    assert main(["pvh", "--data", str(tmp_path), "--subject", "S1", "--seq", "walking2", "--frame", "0",
                 "--out", str(out), "--cameras", "cam1", "cam99"]) == 2
    err = capsys.readouterr().err
    assert "fewer frames" in err and "cam99" in err


def test_footprint_keeps_thin_limbs_and_is_a_no_op_at_1cm(rig, render_box):
    cams = rig()
    centre = np.array([0.2, 0.1, 1.0])
    lo, hi = np.array([-0.02, -0.02, -0.5]), np.array([0.02, 0.02, 0.5])  # a 4 cm rod, 1 m tall
    m = torch.from_numpy(render_box(cams, lo, hi, np.eye(3), centre))[None]
    grid = P.Grid(centre, 2.4, 30)  # 8 cm voxels, n even: the rod's axis is a line of voxel corners
    point = P.pvh(m, cams, grid, P.PVHConfig(footprint=False))
    foot = P.pvh(m, cams, grid)
    # voxels the rod passes through (the four around the corner line, over its length)
    local = grid.centers() - centre
    touched = np.all(np.abs(local[..., :2]) < 0.04 + 0.02, -1) & (np.abs(local[..., 2]) < 0.5 - 0.04)
    assert touched.sum() >= 4 * 10
    t = torch.from_numpy(touched)
    assert float((point[0][t] >= 0.5).float().mean()) < 0.2      # centre sampling misses the rod
    assert bool(torch.all(foot[0][t] >= 0.5))                       # the footprint test keeps it
    assert int((foot[0] >= 0.5).sum()) < 4 * touched.sum()          # and stays near it
    assert not P.footprint_radii(P.CameraArray(cams), 0.01, centre).any()
    fine = P.Grid(centre, [0.2, 0.2, 1.2], [20, 20, 120])
    torch.testing.assert_close(P.pvh(m, cams, fine), P.pvh(m, cams, fine, P.PVHConfig(footprint=False)))


def test_max_filter_equals_max_pool():
    g = torch.Generator().manual_seed(0)
    for r in range(0, 9):
        x = torch.randint(0, 256, (3, 37, 53), generator=g).to(torch.uint8)
        x[torch.rand(3, 37, 53, generator=g) < 0.95] = 0
        ref = torch.nn.functional.max_pool2d(x[:, None].float(), 2 * r + 1, 1, r)[:, 0].to(torch.uint8)
        assert torch.equal(P._max_filter(x, r), ref), r
        assert torch.equal(P._max_filter(x.float() / 255, r), ref.float() / 255)
