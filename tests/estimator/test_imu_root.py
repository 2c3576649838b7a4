"""The IMU-only root (totalcap.estimator.imu_root) against analytic walks.

Oracles: a made-up walk whose stance foot is fixed in the world (the root's displacement is then
exactly minus that foot's displacement relative to the root); the blend back onto a given visual
root; a zero-velocity predictor for the learned root velocity; a save/load round trip.
"""
import numpy as np
import pytest
import torch

from totalcap.estimator.imu_root import (
    LiveRoot,
    StepFit,
    RootVelocityConfig,
    RootVelocityNet,
    contact_steps,
    fit_root_velocity,
    frame_ranges,
    heading_yaw,
    in_view,
    joints_in_view,
    predict_root_motion,
    visual_trust,
    root_steps,
    root_trajectory,
)
from totalcap.estimator.model import TotalCaptureModel
from totalcap.sim.core.topology import TC_JOINTS, tc_skeleton

FPS = 60.0
LF, RF = TC_JOINTS.index("LeftFoot"), TC_JOINTS.index("RightFoot")
LIFT = 0.2      # swing foot height (m) when it moves horizontally: its contact weight is exp(-20)


def analytic_walk(T=240, speed=1.2, yaw=0.3, step=0.6, seed=0):
    """``(joints (T, 21, 3), root (T, 3))``: the T-pose skeleton turned to ``yaw``, its root moving
    at ``speed`` along the heading at 0.9 m; the stance foot fixed on the floor (z = 0), the swing
    foot lifted vertically to ``LIFT`` first, then carried forward a step and put down vertically."""
    rng = np.random.default_rng(seed)
    rest = tc_skeleton(1.75).rest_positions()
    rest = rest - rest[0]
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    fwd = R[:, 0]
    t = np.arange(T) / FPS
    root = np.stack([speed * t * fwd[0], speed * t * fwd[1], np.full(T, 0.9)], 1) + [*rng.normal(size=2), 0]
    J = np.einsum("ij,kj->ki", R, rest)[None] + root[:, None]
    Ts = step / speed                                    # one step; a stride (2 steps) is one stance + one swing
    feet = {}
    for f, j, phase in (("L", LF, 0.0), ("R", RF, 0.5)):
        base = J[0, j, :2] - fwd[:2] * step * (1 - phase)
        pos = np.zeros((T, 3))
        for k in range(T):
            u = (t[k] / (2 * Ts) + phase) % 1.0          # 0..0.5 stance, 0.5..1 swing
            n = np.floor(t[k] / (2 * Ts) + phase)
            x = base + fwd[:2] * 2 * step * n
            if u < 0.5:
                pos[k] = [*x, 0.0]
            else:
                w = (u - 0.5) / 0.5                      # 0..1 over the swing
                lift = min(w / 0.2, 1.0, (1 - w) / 0.2) * LIFT
                carry = np.clip((w - 0.2) / 0.6, 0, 1)
                pos[k] = [*(x + fwd[:2] * 2 * step * carry), lift]
        feet[j] = pos
    for j, pos in feet.items():
        J[:, j] = pos
    return J, root


def test_contact_dead_reckoning_is_exact_with_a_fixed_stance_foot():
    J, root = analytic_walk()
    rel = J - J[:, :1]
    st = root_steps(rel, FPS)                             # ankles only, no learned model
    assert np.allclose(st["contact"], 1.0)
    true = np.diff(root[:, :2], axis=0)
    assert np.abs(st["step"][1:] - true).max() < 1e-6    # exp(-LIFT / soft) leaks ~1e-9 m
    # the height puts the lowest foot point on the floor: exact in stance, within soft/e while a foot lifts
    assert np.abs(st["height"] - 0.9).max() < 0.005
    # integrated from the last visual root over 3 s without vision: the true path
    trusted = np.zeros(len(J), bool)
    trusted[:20] = True
    out = root_trajectory(root, trusted, st["step"], st["height"], blend=0)
    assert np.abs(out[:, :2] - root[:, :2]).max() < 1e-4
    assert np.abs(out[:, 2] - 0.9).max() < 0.005


def test_contact_steps_weighted_points():
    """Two points at the same height share the weight; a point 5 soft-lengths up gets exp(-5) of it."""
    p = np.zeros((2, 2, 3))
    p[1, 0, :2] = [0.1, 0.0]              # the first point moves 10 cm
    s, h, w = contact_steps(p, soft=0.01)
    assert np.allclose(w[1], 0.5) and np.allclose(s[1], [-0.05, 0.0]) and np.allclose(s[0], 0)
    p[:, 1, 2] = 0.05
    s, h, w = contact_steps(p, soft=0.01)
    assert w[1, 1] / w[1, 0] == pytest.approx(np.exp(-5))
    assert h[1] == pytest.approx(-(w[1, 1] * 0.05))


def test_blend_back_onto_the_visual_root_without_a_jump():
    T, blend = 200, 30
    truth = np.stack([np.linspace(0, 2, T), np.zeros(T), np.full(T, 0.9)], 1)
    step = np.zeros((T, 2))
    step[1:] = np.diff(truth[:, :2], axis=0) * 1.1        # the IMUs overestimate the distance by 10 %
    trusted = np.ones(T, bool)
    trusted[50:120] = False
    out = root_trajectory(truth, trusted, step, np.full(T, 0.9), blend=blend)
    assert np.array_equal(out[:50], truth[:50])                              # vision where trusted
    assert np.array_equal(out[120 + blend:], truth[120 + blend:])            # back on it after the blend
    off = out[119] - truth[119]
    assert off[0] == pytest.approx(70 * 0.1 * 2 / (T - 1), rel=1e-6)          # the drift at the end of the gap
    jumps = np.linalg.norm(np.diff(out, axis=0), axis=1)
    nominal = 2 / (T - 1)
    # no frame moves more than the walk's own step plus one blend share of the offset
    assert jumps.max() < 1.1 * nominal + np.linalg.norm(off) / blend + 1e-9
    # a jump to the visual root would have been the whole offset
    assert np.linalg.norm(off) > 5 * (jumps.max() - 1.1 * nominal)


def test_height_offset_at_the_exit_is_blended_out():
    T = 100
    anchor = np.tile([0.0, 0.0, 0.95], (T, 1))            # vision puts the hips 5 cm above the IMUs' floor height
    trusted = np.arange(T) < 40
    out = root_trajectory(anchor, trusted, np.zeros((T, 2)), np.full(T, 0.9), blend=10)
    assert out[39, 2] == 0.95 and out[50, 2] == pytest.approx(0.9)
    assert np.abs(np.diff(out[:, 2])).max() <= 0.05 / 10 + 1e-12


def test_before_the_first_visual_frame_the_root_runs_backwards():
    J, root = analytic_walk(T=120)
    st = root_steps(J - J[:, :1], FPS)
    trusted = np.arange(120) >= 60
    out = root_trajectory(root, trusted, st["step"], st["height"])
    assert np.abs(out[:, :2] - root[:, :2]).max() < 1e-4


@pytest.mark.parametrize("learned,fit", [(False, False), (True, False), (False, True), (True, True)])
def test_live_root_is_the_batch_root_frame_by_frame(learned, fit):
    """LiveRoot (causal, one frame at a time) = root_steps + root_trajectory(close=False) from the
    first trusted frame on, over stretches without vision, a return inside the blend and a NaN pose."""
    J, root = analytic_walk(T=300, speed=1.1, yaw=0.7, seed=3)
    rel = J - J[:, :1]
    rel[140] = np.nan                                      # one frame without an IMU pose
    wobble = 0.03 * np.sin(np.arange(300) / 9.0)[:, None]
    anchor = root + wobble * [1.0, -1.0, 0.5]             # vision a little off the truth
    trusted = np.ones(300, bool)
    trusted[:20] = False                                  # no root before the first trusted frame
    trusted[130:160] = trusted[170:176] = trusted[180:240] = False   # 176..179: back for less than a blend
    net = None
    if learned:
        torch.manual_seed(0)
        net = RootVelocityNet(RootVelocityConfig(window=6, hidden=16)).eval()
        torch.nn.init.normal_(net.net[-1].weight, std=0.05)     # a non-trivial velocity
    st = root_steps(rel, FPS, net=net)
    batch = root_trajectory(anchor, trusted, st["step"], st["height"], blend=12, fit_steps=fit)
    live = LiveRoot(FPS, net, blend=12, fit_steps=fit)
    out = [live.step(rel[t], None, anchor[t] if trusted[t] else None) for t in range(300)]
    assert all(o is None for o in out[:20])
    got = np.stack(out[20:])
    assert np.abs(got - batch[20:]).max() < 1e-9
    assert np.abs(batch[180:240, :2] - anchor[180:240, :2]).max() > 0.02   # the stretches ran on the IMUs
    if fit and not learned:   # the wobbling visual root makes the correction differ from 1 (not a no-op);
        # (the random learned velocity's steps are too short for the fit's 1 m minimum path)
        plain = root_trajectory(anchor, trusted, st["step"], st["height"], blend=12)
        assert np.abs(plain[130:160] - batch[130:160]).max() > 1e-4
    live.reset()
    assert live.step(rel[0], None, None) is None


def test_step_fit_recovers_a_scale_and_a_turn_of_the_steps():
    """IMU steps 10 % long and turned by 3 degrees; the visual root (the truth, with 5 mm noise) is
    trusted for 10 s, then the subject leaves the views for 4 s: fitted, the stretch ends within
    1.5 % of the distance walked of the truth (the noise), unfitted about 11 % away."""
    T, a, b = 840, 600, 840
    t = np.arange(T) / FPS
    truth = np.stack([1.2 * t + 0.3 * np.sin(0.7 * t), 0.8 * np.sin(0.25 * t), np.full(T, 0.9)], 1)
    rot = np.exp(1j * np.radians(3.0)) * 1.1
    d = np.diff(truth[:, 0] + 1j * truth[:, 1], prepend=truth[0, 0] + 1j * truth[0, 1]) * rot
    step = np.stack([d.real, d.imag], 1)
    anchor = truth + np.random.default_rng(0).normal(scale=0.005, size=truth.shape)
    trusted = np.arange(T) < a
    walked = np.abs(np.diff(truth[a - 1:, 0] + 1j * truth[a - 1:, 1])).sum()
    ends = {}
    for fit in (False, True):
        out = root_trajectory(anchor, trusted, step, np.full(T, 0.9), blend=0, fit_steps=fit)
        ends[fit] = np.linalg.norm(out[b - 1, :2] - truth[b - 1, :2]) / walked
    assert ends[False] > 0.09 and ends[True] < 0.015, ends
    fit = StepFit()
    for k in range(1, a):
        fit.update(step[k], anchor[k, :2] - anchor[k - 1, :2])
    c = fit.factor()
    assert abs(c) == pytest.approx(1 / 1.1, rel=0.01) and np.degrees(np.angle(c)) == pytest.approx(-3.0, abs=0.3)
    assert StepFit().factor() == 1                        # nothing seen: no correction


def test_heading_of_the_hip_line():
    for yaw in (0.0, 1.0, -2.5):
        J, _ = analytic_walk(T=2, yaw=yaw)
        assert heading_yaw(J)[0] == pytest.approx(yaw, abs=1e-9)


def test_learned_velocity_beats_zero_velocity():
    train = [analytic_walk(T=180, speed=sp, yaw=yw, seed=k)[0]
             for k, (sp, yw) in enumerate([(0.8, 0.0), (1.2, 1.0), (1.5, -2.0), (1.0, 2.5), (0.6, -0.7), (1.3, 0.4)])]
    cfg = RootVelocityConfig(window=8, hidden=64)
    net = fit_root_velocity(train, cfg, epochs=40, batch=64, seed=0)
    J, root = analytic_walk(T=180, speed=1.1, yaw=-1.3, seed=9)
    step, h = predict_root_motion(net, J - J[:, :1] + [0, 0, 5.0], FPS)     # the root's position is not used
    true = np.diff(root[:, :2], axis=0) * FPS
    err = np.mean(np.sum((step[1:] * FPS - true) ** 2, 1))
    zero = np.mean(np.sum(true ** 2, 1))
    assert err < 0.003 * zero, (err, zero)                # measured 0.001 of it
    assert np.abs(h - 0.9).mean() < 0.01


def test_in_view_and_frame_ranges():
    from totalcap.sim.studio.rig import default_rig

    cams = default_rig()
    J, _ = analytic_walk(T=3, yaw=0.0)
    J = J - J[:, :1] + [0, 0, 0.9]
    J[1] += [9.0, 0, 0]                                    # far outside the ring of cameras
    J[2, 3] = np.nan
    assert in_view(J, cams, 6).tolist() == [True, False, False]
    assert frame_ranges(np.array([0, 1, 1, 0, 1], bool)) == [[1, 2], [4, 4]]
    # trusted: a hull with the root and half of the joints in view; partly: some joint out
    K = np.repeat(J[:1], 4, axis=0)
    K[1, TC_JOINTS.index("RightHand")] += [9.0, 0, 0]      # one hand out: partly, still trusted
    K[2, 0] += [9.0, 0, 0]                                  # the root out
    K[3, :11] += [9.0, 0, 0]                                # more than half out
    trusted, partly = visual_trust(K, cams, 6)
    assert trusted.tolist() == [True, True, False, False] and partly.tolist() == [False, True, True, True]
    assert frame_ranges(np.zeros(3, bool)) == []


def test_the_imu_skeleton_finds_a_hull_cut_by_the_views():
    """A body walking out of the ring: the CNN's joints of a cut hull are drawn inwards (here: the
    true pose shrunk to 40 % about its root), so they stay in view; the IMU skeleton placed at the
    visual root keeps its limbs. Oracle: joints_in_view of the true skeleton."""
    from types import SimpleNamespace

    from totalcap.estimator.model import EstimatorConfig, _inertial_view
    from totalcap.sim.studio.rig import default_rig

    cams = default_rig()
    J, _ = analytic_walk(T=2, yaw=0.0)
    pose = J[0] - J[0, :1]
    xs = np.linspace(0.0, 4.0, 81)
    true = pose[None] + np.stack([xs, np.zeros_like(xs), np.full_like(xs, 0.9)], 1)[:, None]
    shrunk = 0.4 * pose[None] + true[:, :1]
    seq = SimpleNamespace(cameras=cams, matte_paths={c.name: None for c in cams})
    info, kept = {}, {}
    for frac, name in ((1.0, "all"), (0.5, "half")):
        model = TotalCaptureModel(None, None, None, None, EstimatorConfig(imu_view_fraction=frac))
        vis, ok = _inertial_view(model, seq, None, shrunk, np.ones(len(xs), bool), true, info)
        inside = joints_in_view(true, cams, 6)
        expect = inside.all(1) if name == "all" else inside[:, 0] & (inside.mean(1) >= 0.5)
        assert ok.tolist() == expect.tolist()
        assert np.isnan(vis[~ok]).all() and (vis[ok] == shrunk[ok]).all()
        assert (~ok).sum() == info["visual_frames_cut_by_the_views"] > 0
        kept[name] = ok.sum()
    assert visual_trust(shrunk, cams, 6)[0].sum() > kept["all"]       # the shrunk joints alone miss some


def test_model_round_trip_with_the_root_velocity(tmp_path):
    torch.manual_seed(0)
    net = RootVelocityNet(RootVelocityConfig(window=6, hidden=16))
    torch.nn.init.normal_(net.net[-1].weight, std=0.1)
    m = TotalCaptureModel(None, None, None, None, root_vel=net)
    m.save(tmp_path)
    back = TotalCaptureModel.load(tmp_path)
    assert back.root_vel is not None and back.root_vel.cfg == net.cfg
    x = torch.randn(4, 6, 21, 3)
    assert torch.equal(back.root_vel(x), net(x))
    plain = TotalCaptureModel(None, None, None, None)
    assert "root_vel" not in plain.state()
    plain.save(tmp_path / "p")
    assert TotalCaptureModel.load(tmp_path / "p").root_vel is None


def test_visual_anchor_lays_the_imu_skeleton_on_the_visual_joints():
    """The visual joints are the IMU skeleton moved by t, with the Hips 10 cm off: 'joints' finds t
    up to that one joint's share (10 cm / 21), 'hips' is the Hips; a frame whose IMU pose is not
    finite falls back to the Hips; an unknown rule is refused."""
    from totalcap.estimator.imu_root import visual_anchor

    rng = np.random.default_rng(3)
    rel = rng.normal(0, 0.3, (5, 21, 3))
    rel[:, 0] = 0.0
    t = rng.normal(0, 1, (5, 3))
    vis = rel + t[:, None]
    assert np.abs(visual_anchor(vis, rel) - t).max() < 1e-12
    vis[:, 0, 0] += 0.10
    assert np.abs(visual_anchor(vis, rel, "hips") - vis[:, 0]).max() == 0
    a = visual_anchor(vis, rel)
    assert np.abs(a[:, 0] - t[:, 0] - 0.10 / 21).max() < 1e-12 and np.abs(a[:, 1:] - t[:, 1:]).max() < 1e-12
    rel[2, 4] = np.nan
    assert np.array_equal(visual_anchor(vis, rel)[2], vis[2, 0])
    with pytest.raises(ValueError, match="imu_anchor"):
        visual_anchor(vis, rel, "centroid")
