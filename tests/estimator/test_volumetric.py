"""3D CNN: rotation augmentation oracle, shapes, learning a synthetic task, determinism,
streaming estimator on analytic spheres, dataset samples + cache through the reader API."""
from __future__ import annotations

import math
import sys
import types
import warnings

import numpy as np
import pytest
import torch

from totalcap.estimator import pvh as P
from totalcap.estimator import volumetric as V
from totalcap.sim.core.topology import TC_JOINTS


def blob_volume(points: torch.Tensor, n: int, sigma: float = 0.04, amp=None) -> torch.Tensor:
    """Gaussian blobs (peak ``amp (K,)``, default 1) at grid-local points ``(B, K, 3)`` -> ``(B, n, n, n)``."""
    lin = (torch.arange(n, dtype=torch.float64) + 0.5) / n - 0.5
    q = torch.stack(torch.meshgrid(lin, lin, lin, indexing="ij"), -1)  # (n, n, n, 3)
    d2 = ((q[None, None] - points[:, :, None, None, None, :]) ** 2).sum(-1)
    a = torch.ones(points.shape[1], dtype=d2.dtype) if amp is None else torch.as_tensor(amp, dtype=d2.dtype)
    return (a[None, :, None, None, None] * torch.exp(-d2 / (2 * sigma ** 2))).sum(1).clamp(max=1.0)


def centroid(vol: torch.Tensor) -> torch.Tensor:
    n = vol.shape[-1]
    lin = (torch.arange(n, dtype=vol.dtype) + 0.5) / n - 0.5
    q = torch.stack(torch.meshgrid(lin, lin, lin, indexing="ij"), -1)
    return torch.einsum("bxyz,xyzi->bi", vol, q) / vol.sum((1, 2, 3))[:, None]


def test_rotated_volume_gives_rotated_centroid_and_targets():
    g = torch.Generator().manual_seed(1)
    pts = (torch.rand(3, 4, 3, generator=g, dtype=torch.float64) - 0.5) * 0.5
    vol = blob_volume(pts, 30)
    ang = torch.tensor([0.7, -2.0, math.pi / 2], dtype=torch.float64)
    rv, rt = V.rotate_z(vol, pts, ang)
    R = V.rot_z_matrices(ang)
    np.testing.assert_allclose(rt.numpy(), (pts @ R.transpose(1, 2)).numpy(), atol=1e-12)
    # a rotated point set's volume has the rotated centroid (trilinear resampling: ~1/10 voxel)
    want = torch.einsum("bij,bj->bi", R, centroid(vol))
    np.testing.assert_allclose(centroid(rv).numpy(), want.numpy(), atol=3e-3)
    np.testing.assert_allclose(centroid(rv).numpy(), rt.mean(1).numpy(), atol=3e-3)
    # +90 deg about +Z on an even grid maps voxel centres onto voxel centres: x' = -y, y' = x
    exact = torch.rot90(vol[2], 1, dims=(0, 1))
    np.testing.assert_allclose(rv[2].numpy(), exact.numpy(), atol=1e-9)
    # the direction is counter-clockwise seen from above: a blob on +X goes to +Y
    one = blob_volume(torch.tensor([[[0.3, 0.0, 0.0]]], dtype=torch.float64), 30)
    c = centroid(V.rotate_z(one, None, torch.tensor([math.pi / 2], dtype=torch.float64))[0])[0]
    assert c[1] > 0.28 and abs(c[0]) < 1e-6


def test_scaled_volume_moves_blobs_with_their_targets():
    """transform_z with scales: a blob at p appears at A (p - o) + o, o on the floor's plane
    (a blob on the floor stays on it), and the augmentation is reproducible."""
    g = torch.Generator().manual_seed(2)
    pts = (torch.rand(3, 1, 3, generator=g, dtype=torch.float64) - 0.5) * 0.4
    z0 = V.floor_local(2.4)
    pts[2, 0, 2] = z0                                     # this one lies on the floor
    vol = blob_volume(pts, 30)
    ang = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
    sxy = torch.tensor([0.9, 1.1, 1.0], dtype=torch.float64)
    sz = torch.tensor([1.12, 0.88, 1.1], dtype=torch.float64)
    tv, tt = V.transform_z(vol, pts, ang, sxy, sz, z0)
    o = torch.tensor([0, 0, z0], dtype=torch.float64)
    A = V.rot_z_matrices(ang) @ torch.diag_embed(torch.stack([sxy, sxy, sz], -1))
    want = torch.einsum("bij,bkj->bki", A, pts - o) + o
    np.testing.assert_allclose(tt.numpy(), want.numpy(), atol=1e-12)
    assert abs(float(tt[2, 0, 2]) - z0) < 1e-12
    # the blob's centroid moved with it (a scaled blob is a stretched blob: same centre; the
    # floor blob is cut by the grid's bottom face, its centroid is not its centre)
    np.testing.assert_allclose(centroid(tv[:2]).numpy(), want[:2, 0].numpy(), atol=4e-3)
    # scales of 1: the plain rotation
    r1, _ = V.transform_z(vol, None, ang, torch.ones(3), torch.ones(3), z0)
    np.testing.assert_allclose(r1.numpy(), V.rotate_z(vol, None, ang)[0].numpy(), atol=1e-12)
    a1 = V.augment(vol.float(), pts.float(), torch.Generator().manual_seed(9), math.pi, 0.1, 0.1, z0)
    a2 = V.augment(vol.float(), pts.float(), torch.Generator().manual_seed(9), math.pi, 0.1, 0.1, z0)
    assert torch.equal(a1[0], a2[0]) and torch.equal(a1[1], a2[1])


@pytest.mark.parametrize("head", ["fc", "heatmap"])
@pytest.mark.parametrize("n", [16, 30, 48])
def test_net_shapes_for_the_grid_ablation(n, head):
    net = V.VolumetricPoseNet(n, width=4, hidden=32, head=head).eval()
    out = net(torch.zeros(2, n, n, n, dtype=torch.uint8))
    assert out.shape == (2, 21, 3)
    if head == "heatmap":
        # at initialisation every cell is equally likely: the joints sit at the mean cell centre,
        # inside the cube; the cell lattice spans it
        assert out.abs().max() < 0.1
        c = net.cells
        assert c.shape == (3, ((n + 3) // 4) ** 3) and c.min() < -0.4 and c.max() > 0.4 - 4.0 / n
    with pytest.raises(ValueError, match="head"):
        V.VolumetricPoseNet(n, head="conv")


def _synthetic(N, g, n=16, J=2):
    """Random points told apart by their blob's brightness (a joint's identity is learnable)."""
    pts = (torch.rand(N, J, 3, generator=g) - 0.5) * 0.6
    return blob_volume(pts.double(), n, 0.06, amp=torch.linspace(0.25, 1.0, J)).float(), pts


@pytest.mark.parametrize("head", ["fc", "heatmap"])
def test_train_cnn_learns_and_is_deterministic(tmp_path, head):
    g = torch.Generator().manual_seed(0)
    vol, tgt = _synthetic(400, g)
    vv, vt = _synthetic(100, g)
    cfg = V.TrainConfig(epochs=20, batch_size=32, lr=2e-3, width=8, hidden=128, head=head)
    model = V.train_cnn(vol, tgt, cfg, torch.Generator().manual_seed(3), val=(vv, vt), log=None)
    err = float(V.mpjpe(V.predict(model, vv), vt))
    base = float(V.mpjpe(tgt.mean(0, keepdim=True).expand_as(vt), vt))  # predict the mean pose
    assert err < 0.5 * base, (err, base)
    assert model.history[-1]["train_mse"] < model.history[0]["train_mse"]
    # the learnt map commutes with rotation about the vertical (augmentation did its job)
    a = torch.full((100,), 1.1)
    rv, rt = V.rotate_z(vv, vt, a)
    assert float(V.mpjpe(V.predict(model, rv), rt)) < 0.6 * base
    # same seed -> same weights; checkpoint round trip
    cfg1 = V.TrainConfig(epochs=1, batch_size=64, width=4, hidden=16, head=head)
    m1 = V.train_cnn(vol[:128], tgt[:128], cfg1, torch.Generator().manual_seed(5), log=None)
    m2 = V.train_cnn(vol[:128], tgt[:128], cfg1, torch.Generator().manual_seed(5), log=None)
    for p1, p2 in zip(m1.state_dict().values(), m2.state_dict().values()):
        assert torch.equal(p1, p2)
    torch.testing.assert_close(V.fuse_for_inference(model)(vv), model(vv), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(model(vv[:1]), model(vv[:2])[:1], atol=1e-6, rtol=1e-5)  # batch-1 path
    V.save_model(tmp_path / "m.pt", m1, train=cfg1.__dict__)
    m3 = V.load_model(tmp_path / "m.pt")
    torch.testing.assert_close(m3(vv[:4]), m1(vv[:4]))
    assert m3.meta["train"]["epochs"] == 1


class _CentreNet(V.VolumetricPoseNet):
    """A 'net' that answers the occupancy centroid of the volume (grid-local) for every joint."""

    def forward(self, vol):
        vol = vol.float() / 255 if vol.dtype == torch.uint8 else vol
        return centroid(vol)[:, None, :].expand(-1, self.config["n_joints"], 3)


def test_visual_estimator_maps_back_to_world_and_tracks(rig, render_sphere):
    cams = rig()
    net = _CentreNet(30, n_joints=21, width=2, hidden=2)
    est = V.VisualEstimator(net, cams, size=2.4)
    path = [np.array([0.5, -0.4, 1.0]), np.array([0.55, -0.35, 1.0]), np.array([-1.2, 0.9, 0.9])]
    for c in path:  # the last one jumps out of the tracking window: falls back to the region
        m = render_sphere(cams, c, 0.35)
        j = est.step(torch.from_numpy(m))
        assert j.shape == (21, 3)
        np.testing.assert_allclose(j, np.broadcast_to(c, (21, 3)), atol=0.02)
        full = P.place_grids(torch.from_numpy(m)[None], cams, est._region, 2.4, 30)[0]
        np.testing.assert_allclose(est.last_grid.center, full.center, atol=1e-5)  # window == region
    batch = est.estimate(np.stack([render_sphere(cams, c, 0.35) for c in path[:2]]))
    np.testing.assert_allclose(batch[:, 0], np.stack(path[:2]), atol=0.02)
    # no subject: NaN, no crash
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.isnan(est.step(np.zeros((8, 270, 480), np.uint8))).all()


def test_sequence_volumes_and_build_samples_through_the_reader_with_cache(rig, render_sphere, tmp_path, monkeypatch):
    cams = rig()
    T = 5
    centres = np.stack([[0.1 * t, -0.05 * t, 1.0] for t in range(T)])
    frames = [render_sphere(cams, c, 0.3) for c in centres]
    gt = np.repeat(centres[:, None, :], 21, 1) + np.linspace(-0.2, 0.2, 21)[None, :, None]
    paths = {}
    for c in cams:
        paths[c.name] = tmp_path / f"{c.name}.mkv"
        paths[c.name].write_bytes(c.name.encode())
    seq = types.SimpleNamespace(subject="S9", seq="walking2", cameras=cams, matte_paths=paths, gt_pos=gt)
    calls = []

    def iter_mattes(s, cams=None, start=0, stop=None):
        calls.append(cams)
        idx = [[c.name for c in s.cameras].index(n) for n in cams]
        for f in frames:
            yield f[idx]

    fake = types.SimpleNamespace(iter_mattes=iter_mattes, discover=lambda root: [seq],
                                 load_sequence=lambda root, subject, sq: seq)
    monkeypatch.setitem(sys.modules, "totalcap.sim.formats.totalcapture", fake)
    cache = P.PVHCache(tmp_path / "cache")
    vols, cen = V.sequence_volumes(seq, n=16, cache=cache, batch=2)
    assert vols.shape == (T, 16, 16, 16) and vols.dtype == np.uint8
    # horizontal: centroid of a 15 cm-voxel hull of a 30 cm ball; vertical: standing on the floor
    np.testing.assert_allclose(cen[:, :2], centres[:, :2], atol=0.04)
    np.testing.assert_allclose(cen[:, 2], 1.1)
    again, _ = V.sequence_volumes(seq, n=16, cache=cache)
    assert len(calls) == 1 and np.array_equal(again, vols)  # served from the cache
    V.sequence_volumes(seq, n=16, cache=cache, cameras=["cam1", "cam3", "cam5", "cam7"])
    assert len(calls) == 2 and calls[-1] == ["cam1", "cam3", "cam5", "cam7"]  # other key
    paths["cam2"].write_bytes(b"changed")
    V.sequence_volumes(seq, n=16, cache=cache)
    assert len(calls) == 3  # data changed -> recomputed

    s = V.build_samples(tmp_path, n=16, cache_dir=tmp_path / "cache", stride=2)
    assert len(s) == 3 and s.keys[1] == ("S9", "walking2", 2)
    np.testing.assert_allclose(s.to_world(s.targets), gt[::2], atol=1e-6)
    assert np.all(np.abs(s.targets.numpy()) < 0.5)


def _centroid_net(vol):
    """An exactly equivariant stand-in for the CNN: every joint at the occupancy centroid (grid-local)."""
    v = vol.float()
    n = v.shape[-1]
    c = (torch.arange(n, dtype=torch.float32) + 0.5) / n - 0.5
    q = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), -1)
    w = v / v.sum((1, 2, 3), keepdim=True)
    return torch.einsum("bxyz,xyzi->bi", w, q)[:, None].expand(-1, 21, -1)


@pytest.mark.parametrize("views", [2, 4, 8])
def test_symmetric_views_match_explicit_rotations(views):
    """SymmetricViews' exact lattice turns and mirror against transform_z's resampled rotation and a
    hand-made mirror (volume[:, :, ::-1], y -> -y, Left <-> Right by name), for a net without symmetry."""
    torch.manual_seed(0)
    net = V.VolumetricPoseNet(16, 21, 4, 16, head="heatmap").eval()
    torch.nn.init.normal_(net.head.weight, std=0.3)
    vol = (torch.rand(3, 16, 16, 16) > 0.7).float()
    got = V.SymmetricViews(net, views)(vol)
    ks = (0, 2) if views == 2 else (0, 1, 2, 3)
    swap = [TC_JOINTS.index(n.replace("Left", "#").replace("Right", "Left").replace("#", "Right")) for n in TC_JOINTS]
    want = []
    for mirror in ((False, True) if views == 8 else (False,)):
        src = vol.flip(2) if mirror else vol
        for k in ks:
            a = torch.full((3,), k * math.pi / 2)
            turned, _ = V.transform_z(src, None, a)
            with torch.no_grad():
                p = net(turned) @ V.rot_z_matrices(a)             # rows: R^T p
            if mirror:
                p = p[:, swap] * torch.tensor([1.0, -1.0, 1.0])
            want.append(p)
    with torch.no_grad():
        np.testing.assert_allclose(got.numpy(), torch.stack(want).mean(0).numpy(), atol=1e-5)
        assert (got - net(vol)).abs().max() > 1e-4                  # the views do differ for this net


def test_symmetric_views_keep_an_equivariant_answer():
    vol = torch.zeros(2, 16, 16, 16)
    vol[0, 2:7, 9:15, 3:12] = 1.0
    vol[1, 10:13, 1:5, 0:16] = 1.0
    for views in V.VIEWS:
        np.testing.assert_allclose(V.SymmetricViews(_centroid_net, views)(vol).numpy(), _centroid_net(vol).numpy(),
                                   atol=1e-6)
    with pytest.raises(ValueError, match="views"):
        V.SymmetricViews(_centroid_net, 3)
