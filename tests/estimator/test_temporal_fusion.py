"""TSP LSTM and fusion: causality, streaming = batch, learning beats the raw input, graceful degradation."""
import numpy as np
import pytest
import torch

from totalcap.estimator.fusion import FusionConfig, FusionLayer, apply_fusion, fuse_mean
from totalcap.estimator.metrics import column_of, format_table, mpjpe_mm
from totalcap.estimator.temporal import TSP, StreamingTSP, TSPConfig, apply_tsp, windows


def _smooth_poses(rng, T, J=21):
    t = np.arange(T) / 60.0
    f = rng.uniform(0.2, 1.0, size=(1, J, 3))
    ph = rng.uniform(0, 2 * np.pi, size=(1, J, 3))
    base = rng.normal(scale=0.3, size=(1, J, 3))
    return base + 0.1 * np.sin(2 * np.pi * f * t[:, None, None] + ph)


def test_windows_are_causal():
    x = np.arange(6, dtype=float)[:, None, None] * np.ones((1, 2, 3))
    w = windows(x, 3).numpy()
    assert w.shape == (6, 3, 2, 3)
    np.testing.assert_array_equal(w[0, :, 0, 0], [0, 0, 0])
    np.testing.assert_array_equal(w[4, :, 0, 0], [2, 3, 4])


def test_streaming_equals_batch_and_starts_as_identity():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    seq = _smooth_poses(rng, 20)
    m = TSP(TSPConfig(hidden=16, layers=1))
    np.testing.assert_allclose(apply_tsp(m, seq), seq, atol=1e-6)     # zero-initialised head: identity
    with torch.no_grad():
        m.head.weight.normal_(std=0.1)
    batch = apply_tsp(m, seq)
    s = StreamingTSP(m)
    live = np.stack([s.push(f) for f in seq])
    np.testing.assert_allclose(live, batch, atol=1e-5)
    # changing a future frame never changes the past output (causal)
    seq2 = seq.copy()
    seq2[15:] += 1.0
    np.testing.assert_allclose(apply_tsp(m, seq2)[:15], batch[:15], atol=1e-6)


def test_tsp_learns_to_denoise():
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    J = 4
    seqs = [_smooth_poses(rng, 100, J) for _ in range(60)]
    clean = np.concatenate(seqs)
    noisy = clean + rng.normal(scale=0.02, size=clean.shape)
    m = TSP(TSPConfig(joints=J, hidden=64, layers=1, window=5))
    x = torch.cat([windows(n, 5) for n in np.split(noisy, 60)])
    y = torch.as_tensor(clean, dtype=torch.float32)
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    for _ in range(600):
        idx = torch.randint(0, len(x), (256,))
        loss = ((m(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    test_clean = _smooth_poses(rng, 300, J)
    test_noisy = test_clean + rng.normal(scale=0.02, size=test_clean.shape)
    raw = np.linalg.norm(test_noisy - test_clean, axis=-1).mean()
    ref = np.linalg.norm(apply_tsp(m, test_noisy) - test_clean, axis=-1).mean()
    assert ref < 0.85 * raw, (ref, raw)


@pytest.mark.parametrize("align", [False, True])
def test_fusion_degrades_gracefully(align):
    rng = np.random.default_rng(2)
    vis = rng.normal(size=(10, 21, 3))
    imu = rng.normal(size=(10, 21, 3))
    vis_ok = np.array([True] * 5 + [False] * 5)
    imu_ok = np.array([True, True, False, False, True, True, True, True, True, False])
    m = FusionLayer(FusionConfig(hidden=16, align=align))
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(std=0.5)
    vis_nan = vis.copy()
    vis_nan[~vis_ok] = np.nan
    out = apply_fusion(m, vis_nan, imu, vis_ok, imu_ok)
    np.testing.assert_allclose(out[~vis_ok & imu_ok], imu[~vis_ok & imu_ok], atol=1e-5)
    np.testing.assert_allclose(out[vis_ok & ~imu_ok], vis[vis_ok & ~imu_ok], atol=1e-5)
    assert np.all(np.isnan(out[~vis_ok & ~imu_ok]))
    mean = fuse_mean(vis, imu, vis_ok, imu_ok)
    np.testing.assert_allclose(mean[vis_ok & imu_ok], 0.5 * (vis + imu)[vis_ok & imu_ok])
    np.testing.assert_allclose(mean[~vis_ok & imu_ok], imu[~vis_ok & imu_ok])


def test_learned_fusion_beats_mean_when_modalities_err_on_different_joints():
    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    gt = rng.normal(scale=0.4, size=(4000, 21, 3))
    vis_sigma = np.where(np.arange(21) < 10, 0.01, 0.08)[None, :, None]   # good on the first joints
    imu_sigma = np.where(np.arange(21) < 10, 0.08, 0.01)[None, :, None]
    vis = gt + rng.normal(size=gt.shape) * vis_sigma
    imu = gt + rng.normal(size=gt.shape) * imu_sigma
    m = FusionLayer(FusionConfig(hidden=64))
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    V, I, G = (torch.as_tensor(a[:3000], dtype=torch.float32) for a in (vis, imu, gt))
    for _ in range(300):
        idx = torch.randint(0, 3000, (256,))
        loss = ((m(V[idx], I[idx]) - G[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    dl, _ = mpjpe_mm(apply_fusion(m, vis[3000:], imu[3000:]), gt[3000:])
    mean, _ = mpjpe_mm(fuse_mean(vis[3000:], imu[3000:]), gt[3000:])
    assert dl < 0.8 * mean, (dl, mean)


def test_aligned_fusion_moves_the_inertial_skeleton_onto_all_visual_joints():
    """Analytic case: the inertial skeleton is exact but rigidly displaced (the visual root's
    error), the visual joints are noisy. At initialisation (alpha = 1/2, no residual, equal
    weights) the aligned fusion is 0.5 vis + 0.5 (imu + mean_j(vis - imu)): its translation
    error is the noise averaged over the 21 joints, not the root joint's."""
    rng = np.random.default_rng(4)
    gt = rng.normal(scale=0.4, size=(50, 21, 3))
    vis = gt + rng.normal(scale=0.05, size=gt.shape)
    imu = gt + np.array([0.08, -0.05, 0.03])
    m = FusionLayer(FusionConfig(hidden=16, align=True))
    out = apply_fusion(m, vis, imu)
    expect = 0.5 * vis + 0.5 * (imu + (vis - imu).mean(1, keepdims=True))
    np.testing.assert_allclose(out, expect, atol=1e-5)
    aligned, _ = mpjpe_mm(out, gt)
    plain, _ = mpjpe_mm(apply_fusion(FusionLayer(FusionConfig(hidden=16)), vis, imu), gt)
    assert aligned < 0.7 * plain, (aligned, plain)


def test_mpjpe_and_table():
    gt = np.zeros((4, 21, 3))
    pred = gt.copy()
    pred[..., 0] = 0.01
    pred[2] = np.nan
    m, n = mpjpe_mm(pred, gt)
    assert m == pytest.approx(10.0) and n == 3
    assert column_of("S4/walking2") == ("W2", "unseen")
    assert column_of("S1/freestyle3") == ("FS3", "seen")
    txt = format_table({"pvh": {"mean": 12.0, "per_sequence": {"S1/walking2": 12.0}}, "imu": None})
    assert "3D PVH" in txt and "n/a" in txt and "12.0" in txt


def _noisy_sequences(rng, imu_sigmas, T=400, vis_sigma=0.02):
    """Per sequence: smooth poses, the visual estimate with white noise ``vis_sigma`` m, the inertial
    one with its own ``imu_sigma``: which branch to trust changes from sequence to sequence."""
    out = []
    for s in imu_sigmas:
        gt = _smooth_poses(rng, T)
        out.append((gt + rng.normal(scale=vis_sigma, size=gt.shape), gt + rng.normal(scale=s, size=gt.shape), gt))
    return out


def _fit_fusion(cfg, seqs, steps=600, seed=0):
    from totalcap.estimator.fusion import fusion_context

    torch.manual_seed(seed)
    m = FusionLayer(cfg)
    V, I, G, C = [], [], [], []
    for v, i, g in seqs:
        V.append(v)
        I.append(i)
        G.append(g)
        c = fusion_context(m, v, i)
        C.append(np.zeros((len(v), 0), np.float32) if c is None else c)
    V, I, G, C = (torch.as_tensor(np.concatenate(a), dtype=torch.float32) for a in (V, I, G, C))
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(V), (256,), generator=gen)
        loss = ((m(V[idx], I[idx], None, None, C[idx] if cfg.context > 0 else None) - G[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return m.eval()


def test_reliability_context_shifts_the_weights_with_the_noise_level():
    """The IMU noise differs per sequence (5-80 mm): a fusion that sees the recent jitter and
    disagreement (context) weights the branches by their noise, a per-frame one cannot. Measured
    (mm): quiet IMU plain 14.6, context 9.1 (IMU alone 8.0, the ideal inverse-variance weighting
    about 7.7); noisy IMU plain 67.3, context 33.2 (vision alone 32.0, ideal about 31)."""
    rng = np.random.default_rng(7)
    train = _noisy_sequences(rng, np.geomspace(0.005, 0.08, 12))
    test = _noisy_sequences(rng, [0.005, 0.08])
    plain = _fit_fusion(FusionConfig(hidden=64), train)
    ctx = _fit_fusion(FusionConfig(hidden=64, context=1.0), train)
    errs = {}
    for k, (v, i, g) in zip(("quiet", "noisy"), test):
        errs[k] = {name: mpjpe_mm(x, g)[0] for name, x in (
            ("plain", apply_fusion(plain, v, i)), ("ctx", apply_fusion(ctx, v, i)), ("vis", v), ("imu", i))}
    print({k: {n: round(x, 1) for n, x in e.items()} for k, e in errs.items()})
    for k, e in errs.items():
        assert e["ctx"] < 1.3 * min(e["vis"], e["imu"]), (k, e)            # near the better branch (1.04-1.14)
    assert errs["quiet"]["ctx"] < 0.8 * errs["quiet"]["plain"], errs       # measured 0.62
    assert errs["noisy"]["ctx"] < 0.7 * errs["noisy"]["plain"], errs       # measured 0.49


def test_reliability_context_is_causal_and_streams():
    from totalcap.estimator.fusion import Reliability, reliability_features

    rng = np.random.default_rng(1)
    v, i, _ = _noisy_sequences(rng, [0.03], T=120)[0]
    vo, io = np.ones(120, bool), np.ones(120, bool)
    vo[50:55] = False
    io[80] = False
    full = reliability_features(v, i, vo, io, context_s=0.5, fps=60.0)
    cut = reliability_features(v[:70], i[:70], vo[:70], io[:70], context_s=0.5, fps=60.0)
    np.testing.assert_array_equal(full[:70], cut)                          # the future is not used
    r = Reliability(21, 0.5, 60.0)
    np.testing.assert_allclose(np.stack([r.step(v[t], i[t], vo[t], io[t]) for t in range(120)]), full, atol=1e-6)
    assert (full[0, :42] == 0).all() and np.isfinite(full).all()           # no jitter before three frames
    # analytic: white noise of sigma on each coordinate gives a second difference of variance 6 sigma^2
    # per coordinate, 18 sigma^2 summed over x y z (root-relative: the root's noise adds its own)
    r = Reliability(21, 5.0, 60.0)
    n = rng.normal(scale=0.01, size=(3000, 21, 3))
    f = np.stack([r.step(n[t], n[t], True, True) for t in range(3000)])
    est = np.exp(f[-1, 1:21])                       # inertial jitter, the non-root joints
    assert np.median(est) == pytest.approx(36 * 1e-4, rel=0.2)             # 18 s^2 of the joint + 18 s^2 of the root
    m = FusionLayer(FusionConfig(hidden=8, context=0.5))
    with pytest.raises(ValueError, match="context"):
        m(torch.zeros(2, 21, 3), torch.zeros(2, 21, 3))


def test_heading_tsp_is_invariant_to_the_facing_direction():
    """With ``heading`` the LSTM sees each window in its current frame's heading frame: the same motion
    turned about Z by any angle (and moved) is refined into the same motion turned and moved."""
    torch.manual_seed(0)
    m = TSP(TSPConfig(hidden=16, layers=1, heading=True)).eval()
    torch.nn.init.normal_(m.head.weight, std=0.05)            # a non-trivial correction
    plain = TSP(TSPConfig(hidden=16, layers=1)).eval()
    plain.load_state_dict(m.state_dict())
    seq = _smooth_poses(np.random.default_rng(2), 40)
    seq[:, 18] = seq[:, 0] + [0.0, 0.1, 0.0]                  # LeftUpLeg left of the root: facing +X
    seq[:, 15] = seq[:, 0] - [0.0, 0.1, 0.0]
    a = 1.1
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    moved = seq @ R.T + [0.4, -0.2, 0.0]
    out, out_m = apply_tsp(m, seq), apply_tsp(m, moved)
    np.testing.assert_allclose(out_m, out @ R.T + [0.4, -0.2, 0.0], atol=1e-5)
    assert np.abs(apply_tsp(plain, moved) - (apply_tsp(plain, seq) @ R.T + [0.4, -0.2, 0.0])).max() > 1e-3
    np.testing.assert_allclose(apply_tsp(plain, seq), out, atol=1e-5)      # facing +X: the same net
    s = StreamingTSP(m)
    np.testing.assert_allclose(np.stack([s.push(f) for f in moved]), out_m, atol=1e-5)
