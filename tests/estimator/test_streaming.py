"""LiveEstimator (frame by frame, causal) against the batch run_sequence on the tiny dataset.

Oracle: :func:`totalcap.estimator.model.run_sequence`. Streaming must give the same numbers to
float32 rounding (1e-6 m), except where causality forbids it: a lost IMU sample is held in
the stream but slerped across the gap in the batch run. The batch run on the stream with
those samples held must then equal the stream everywhere.
"""
from contextlib import nullcontext
from dataclasses import replace

import numpy as np
import pytest
import torch

from totalcap.estimator.fusion import FusionConfig, FusionLayer, fuse_mean
from totalcap.estimator.inertial import estimate_sequence
from totalcap.estimator.model import TotalCaptureModel, _hold_fill, run_sequence
from totalcap.estimator.pvh import PVHCache
from totalcap.estimator.streaming import LiveEstimator, run_live
from totalcap.estimator.temporal import TSP, TSPConfig, apply_tsp
from totalcap.estimator.volumetric import VolumetricPoseNet
from totalcap.sim.formats.totalcapture import iter_mattes, load_sequence
from totalcap.sim.core.topology import TC_JOINTS, TC_SENSORS

from totalcap.estimator.metrics import ROWS  # noqa: E402  (the table's six rows)
TOL = 1e-6          # metres: float32 rounding of the CNN/LSTM/fusion (same ops, other batch sizes)
TOL_DL = 5e-6       # Fused-DL: its reliability features (logs of squared jitter) amplify that rounding (1.4e-6)


@pytest.fixture(scope="module")
def model():
    """Random weights (equivalence does not need training), the TSP and fusion heads made non-trivial
    (their zero init would make them the identity / the mean and hide a wrong window)."""
    torch.manual_seed(0)
    cnn = VolumetricPoseNet(30, 21, 4, 32).eval()
    tv, ti = (TSP(TSPConfig(hidden=16, layers=1)).eval() for _ in range(2))
    fus = FusionLayer(FusionConfig(hidden=16, context=0.5)).eval()       # with its reliability context
    for m in (tv.head, ti.head, fus.alpha, fus.delta):
        torch.nn.init.normal_(m.weight, std=0.05)
        torch.nn.init.normal_(m.bias, std=0.02)
    return TotalCaptureModel(cnn, tv, ti, fus)


def _held(seq):
    """The sequence with every lost IMU sample replaced by its sensor's last valid one (flagged valid)."""
    q = np.array(seq.imu.quat, float)
    v = np.array(seq.imu.valid, bool)
    for t in range(1, len(q)):
        q[t, ~v[t]] = q[t - 1, ~v[t]]
        v[t] |= v[t - 1]
    return replace(seq, imu=replace(seq.imu, quat=q, valid=v))


def _maxdiff(a, b, frames=slice(None)):
    return float(np.nanmax(np.abs(a[frames] - b[frames])))


@pytest.mark.parametrize("anchor", ["hips", "joints"])
def test_stream_equals_batch(tiny_dataset, tmp_path, model, anchor):
    model = replace(model, config=replace(model.config, imu_anchor=anchor))
    seq = load_sequence(tiny_dataset, "S1", "walking2")
    lost = ~seq.imu.valid
    assert lost.any() and not lost[0].any()        # the tiny set drops some IMU packets (manifest)
    cache = PVHCache(tmp_path / "cache")
    batch = run_sequence(model, seq, cache=cache)
    live = run_live(model, seq)
    assert batch.vis_ok.all() and (live.vis_ok == batch.vis_ok).all() and (live.imu_ok == batch.imu_ok).all()
    for k in ROWS:
        assert live.rows[k].shape == batch.rows[k].shape == (seq.num_frames, 21, 3)
        assert np.isfinite(live.rows[k]).all(), k
    # the visual rows see no IMU: equal everywhere
    for k in ("pvh", "pvh_tsp"):
        assert _maxdiff(live.rows[k], batch.rows[k]) < TOL, k
    # the IMU-fed rows: equal except on the lost frames (and the TSP window after them)
    W = model.tsp_imu.cfg.window
    bad = np.zeros(seq.num_frames, bool)
    for t in np.nonzero(lost.any(1))[0]:
        bad[t:t + W] = True
    for k in ("imu", "imu_tsp", "fused_mean", "fused_dl"):
        # Fused-DL's reliability context remembers the lost frames' estimates: before the first one only
        frames = ~bad if k != "fused_dl" else np.arange(seq.num_frames) < np.argmax(lost.any(1))
        assert _maxdiff(live.rows[k], batch.rows[k], frames) < (TOL_DL if k == "fused_dl" else TOL), k
    # ... where they do differ (the test can fail), by a held-vs-slerped sensor's effect only
    lost_frames = lost.any(1)
    assert _maxdiff(live.rows["imu"], batch.rows["imu"], lost_frames) > 1e-4
    # and the batch run on the stream with the lost samples held is the stream, everywhere
    held = run_sequence(model, _held(seq), cache=cache)
    for k in ROWS:
        assert _maxdiff(live.rows[k], held.rows[k]) < (TOL_DL if k == "fused_dl" else TOL), k


def test_missing_frames_follow_the_batch_rules(tiny_dataset, model):
    """No hull in the first frames, a frame without video, a frame without IMU packet: the flags,
    NaN rows, hold-filled TSP windows and the fusion fall-back of run_sequence."""
    seq = _held(load_sequence(tiny_dataset, "S1", "walking1"))
    model = replace(model, config=replace(model.config, imu_root="hold"))   # the IMU root: the next test
    live = LiveEstimator.for_sequence(model, seq)
    q = seq.imu.quat
    T = 40
    frames = []
    for t, m in enumerate(iter_mattes(seq, stop=T)):
        if t < 3:
            m = np.zeros_like(m)                    # no hull yet: no root for the IMU skeleton either
        with pytest.warns(RuntimeWarning, match="empty matte") if t < 3 else nullcontext():
            f = live.step(None if t == 10 else m, None if t == 20 else q[t])
        frames.append(f)
    rows = {k: np.stack([f.rows[k] for f in frames]) for k in ROWS}
    vis_ok = np.array([f.vis_ok for f in frames])
    imu_ok = np.array([f.imu_ok for f in frames])
    assert (vis_ok == ~np.isin(np.arange(T), [0, 1, 2, 10])).all()
    assert (imu_ok == ~np.isin(np.arange(T), [0, 1, 2, 20])).all()
    assert frames[0].root_source.startswith("none") and frames[5].root_source.startswith("visual")
    for k in ROWS:
        assert np.isnan(rows[k][:3]).all(), k        # nothing usable before the first hull
    # TSP rows = the batch rule (hold-fill, then the causal windows) on the stream's own estimates
    for k, ok, tsp in (("pvh", vis_ok, model.tsp_vis), ("imu", imu_ok, model.tsp_imu)):
        assert np.isnan(rows[k][~ok]).all()
        ref = apply_tsp(tsp, _hold_fill(rows[k], ok))
        assert _maxdiff(rows[k + "_tsp"], ref, ok) < TOL, k
        assert np.isnan(rows[k + "_tsp"][~ok]).all()
    # fusion falls back to the usable modality
    assert _maxdiff(rows["fused_mean"], fuse_mean(rows["pvh_tsp"], rows["imu_tsp"], vis_ok, imu_ok)) < TOL
    for t, k in ((10, "imu_tsp"), (20, "pvh_tsp")):
        assert _maxdiff(rows["fused_dl"][t], rows[k][t]) < TOL
        assert _maxdiff(rows["fused_mean"][t], rows[k][t]) < TOL
    # the IMU skeleton stands on the visual root (the last one during the frame without video)
    hips = TC_JOINTS.index("Hips")
    root = _hold_fill(rows["pvh"][:, hips], vis_ok)
    assert _maxdiff(rows["imu"][3:, hips], root[3:], imu_ok[3:]) < 1e-9
    ref = estimate_sequence(seq, root=np.concatenate([root, np.zeros((seq.num_frames - T, 3))]),
                            calibration="files").joints[:T]
    assert _maxdiff(rows["imu"], ref, imu_ok) < 1e-9
    # reset starts a new recording
    live.reset()
    assert live.step(None, q[0]).rows["imu"] is not None and live.frames == 1


def test_without_video_the_live_imu_root_is_the_batch_one(tiny_dataset, model, monkeypatch):
    """Video lost for a stretch: the stream moves the IMU skeleton by foot contact and blends it back
    onto the cameras' root, as run_sequence does (imu_root 'auto', root_close off) on the same visual
    estimates; the old rule (hold the last visual root) differs."""
    import totalcap.estimator.model as batch_model

    seq = _held(load_sequence(tiny_dataset, "S1", "walking1"))
    live = LiveEstimator.for_sequence(model, seq)
    gone = np.isin(np.arange(seq.num_frames), np.arange(30, 50))
    frames = [live.step(None if gone[t] else m, seq.imu.quat[t]) for t, m in enumerate(iter_mattes(seq))]
    rows = {k: np.stack([f.rows[k] for f in frames]) for k in ROWS}
    assert [f.root_source for f in frames[29:31]] == ["visual branch (PVH)", "IMUs (no trustworthy visual estimate)"]
    monkeypatch.setattr(batch_model, "visual_joints", lambda *a, **k: rows["pvh"])
    batch = run_sequence(model, seq)
    assert batch.info["imu_only_frames"]["ranges"] == [[30, 49]]
    for k in ("imu", "imu_tsp", "fused_mean", "fused_dl"):
        assert _maxdiff(rows[k], batch.rows[k]) < TOL, k
    hips = TC_JOINTS.index("Hips")
    held = _hold_fill(rows["pvh"][:, hips], ~gone)
    assert _maxdiff(rows["imu"][:, hips], held, gone) > 1e-3          # not the held visual root


def test_imu_only_live_is_the_inertial_branch_at_the_origin(tiny_dataset, model):
    seq = _held(load_sequence(tiny_dataset, "S1", "walking1"))
    base = LiveEstimator.for_sequence(model, seq)
    res = estimate_sequence(seq, root=None, calibration="files")
    ref = res.joints
    assert res.posture is not None                          # the subject's posture of the bones without a sensor
    live = LiveEstimator(TotalCaptureModel(None, None, model.tsp_imu, None), None, base.skeleton,
                         base.q_ref, base.q_ib, sensors=TC_SENSORS, posture=res.posture)
    out = [live.step(None, seq.imu.quat[t]) for t in range(20)]
    assert all(o.rows["pvh"] is None and o.rows["fused_dl"] is None for o in out)
    assert all(o.root_source.startswith("origin") for o in out)
    assert _maxdiff(np.stack([o.rows["imu"] for o in out]), ref[:20]) < 1e-9
    # a sensor order other than TC_SENSORS gives the same pose
    perm = np.random.default_rng(0).permutation(13)
    names = tuple(TC_SENSORS[i] for i in perm)
    live2 = LiveEstimator(TotalCaptureModel(None, None, None, None), None, base.skeleton,
                          base.q_ref[perm], base.q_ib[perm], sensors=names, posture=res.posture)
    o = live2.step(None, seq.imu.quat[5][perm])
    assert _maxdiff(o.rows["imu"], ref[5]) < 1e-9


def test_pvh_early_out_equals_all_cameras(tiny_dataset, monkeypatch):
    """The CPU path of totalcap.estimator.pvh that evaluates the cameras one after the other (what makes the
    live estimator fast enough) gives the all-camera path's numbers bit for bit: soft and hard
    mattes, uint8 and float, a batch of grids, supersampling, an empty camera, min_views."""
    from totalcap.estimator import pvh as P

    seq = load_sequence(tiny_dataset, "S1", "walking2")
    cams = [c for c in seq.cameras if c.name in seq.matte_paths]
    m = np.stack([f for t, f in zip(range(40), iter_mattes(seq)) if t % 13 == 0])       # 4 frames
    rng = np.random.default_rng(1)
    soft = (m.astype(float) * rng.uniform(0.5, 1.0, m.shape)).astype(np.uint8)          # soft foreground
    soft[1, 4] = 0                                                                      # an empty camera
    soft[2, 6] = rng.integers(0, 256, soft[2, 6].shape)                                 # a noisy one
    mt = torch.from_numpy(soft)
    arr = P.CameraArray(P.cameras_for_mattes(cams, mt.shape[-1], mt.shape[-2]))
    region = P.capture_region(arr.cams, 0.15)
    grids = [g or P.Grid((0, 0, 1.1), 2.4, 30) for g in P.place_grids(torch.from_numpy(m), arr, region)]
    cases = [(mt, grids, P.PVHConfig()), (mt.float() / 255, grids, P.PVHConfig(supersample=2)),
             (mt, grids, P.PVHConfig(min_views=8, footprint=False)), (mt[:1], region, P.PVHConfig())]
    with pytest.warns(RuntimeWarning, match="empty matte"):
        fast = [P.pvh(x, arr, g, cfg, chunk=1 << 14) for x, g, cfg in cases]
    monkeypatch.setattr(P, "_EARLY_OUT", False)
    with pytest.warns(RuntimeWarning, match="empty matte"):
        ref = [P.pvh(x, arr, g, cfg, chunk=1 << 14) for x, g, cfg in cases]
    for a, b in zip(fast, ref):
        assert torch.equal(a, b)
        assert (b > 0).sum() > 50 and (b == 0).any()           # a hull, neither empty nor full
