"""Floor contact of the fused skeleton (totalcap.estimator.contact): analytic cases and the pipeline.

Oracles: the default skeleton's rest pose (feet flat, ankles ``0.039 H`` above z = 0, facing +X),
hand-computed toe / heel heights of a pitched foot, and the batch run with the contact off.
"""
from dataclasses import replace

import numpy as np
import pytest

from totalcap.estimator.contact import (
    FEET,
    FootModel,
    apply_floor_contact,
    floor_shift,
    foot_model,
    lowest_foot_point,
    rest_forward,
    standing,
    stature,
)
from totalcap.sim.core import conventions as cv
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.core.topology import DEFAULT_PROPORTIONS, TC_JOINTS, default_skeleton

H = 1.8
SK = default_skeleton(H).subset(list(TC_JOINTS))
REST = SK.rest_positions()[[SK.index(n) for n in TC_JOINTS]]
FLAT = np.tile(np.eye(3), (1, 2, 1, 1))                     # (1, 2, 3, 3) feet at rest


def test_foot_model_of_the_rest_pose():
    fm = foot_model(SK, REST[None])
    assert stature(SK) == pytest.approx(H, abs=1e-9)
    np.testing.assert_allclose(rest_forward(SK), [1.0, 0.0, 0.0], atol=1e-12)
    assert fm.ankle_height == pytest.approx(DEFAULT_PROPORTIONS["ankle_height"] * H, abs=1e-9)
    assert fm.toe == pytest.approx(DEFAULT_PROPORTIONS["foot_forward"] * H)
    assert fm.heel == pytest.approx((0.152 - DEFAULT_PROPORTIONS["foot_forward"]) * H)
    assert fm.floor_z == 0.0 and fm.source == "floor given"
    # the rest pose stands on the floor: its lowest foot point is at z = 0 and nothing moves
    assert lowest_foot_point(REST[None], FLAT, fm)[0] == pytest.approx(0.0, abs=1e-12)
    assert floor_shift(REST[None], FLAT, fm)[0] == pytest.approx(0.0, abs=1e-12)


def test_floor_elsewhere_is_found_from_the_standing_ankles():
    fm = foot_model(SK, REST[None] + [0.0, 0.0, 0.5])          # the world's floor at z = 0.5, not 0
    assert fm.floor_z == pytest.approx(0.5) and "floor from the calibration" in fm.source
    assert fm.ankle_height == pytest.approx(0.039 * H)
    lifted = REST.copy()
    lifted[TC_JOINTS.index("LeftFoot"), 2] += 0.3                # one foot up: the lower ankle decides
    assert foot_model(SK, lifted[None]).floor_z == 0.0
    fm0 = foot_model(SK, None)                                  # no ground truth: the floor given
    assert fm0.ankle_height == pytest.approx(0.039 * H) and fm0.floor_z == 0.0


def test_a_calibration_that_is_not_standing_keeps_the_floor_given():
    # a clip that starts in the air (a hop) or lying on its back: its ankles are far from z = 0, but
    # they say nothing about the floor
    hop = REST[None] + [0.0, 0.0, 0.5]
    hop[0, TC_JOINTS.index("LeftFoot"), 2] += 0.2              # the feet not level: not a standing pose
    fm = foot_model(SK, hop)
    assert fm.floor_z == 0.0 and "not a standing pose" in fm.source
    R = cv.quat_to_mat(cv.axis_angle_to_quat(np.array([0, 1.0, 0]), np.pi / 2))   # lying along +X
    lying = (REST - REST[0]) @ R.T + [0.0, 0.0, 0.6]
    assert not standing(lying[None], H) and standing(REST[None], H)
    assert foot_model(SK, lying[None]).floor_z == 0.0
    # a crouch (head low) on a raised floor is not standing either; the standing pose on it still is
    crouch = REST.copy()
    crouch[:, 2] = crouch[:, 2] * 0.6
    assert not standing(crouch[None], H)
    hops = REST[None] + np.linspace(0.0, 0.3, 30)[:, None, None] * [0.0, 0.0, 1.0]   # rising 30 cm: a hop
    assert not standing(hops, H) and foot_model(SK, hops + [0.0, 0.0, 0.5]).floor_z == 0.0
    assert foot_model(SK, REST[None] + [0.0, 0.0, 0.5]).floor_z == pytest.approx(0.5)


def test_forward_follows_the_rest_pose_heading():
    R = cv.quat_to_mat(cv.axis_angle_to_quat(np.array([0, 0, 1.0]), np.pi / 2))      # a skeleton whose rest faces +Y
    turned = Skeleton(SK.names, SK.parents, SK.offsets @ R.T, SK.end_sites)
    np.testing.assert_allclose(rest_forward(turned), [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("lift, shift", [(0.02, -0.01), (0.01, -0.0075), (0.05, 0.0), (-0.05, 0.05), (0.0, 0.0)])
def test_shift_band(lift, shift):
    """Default band (0, 4 cm): 2 cm up is moved half-way down, 1 cm up three quarters (linear), 5 cm up
    not at all; below the floor: lifted onto it."""
    fm = foot_model(SK, REST[None])
    j = REST[None] + [0.0, 0.0, lift]
    assert floor_shift(j, FLAT, fm)[0] == pytest.approx(shift, abs=1e-12)
    out = apply_floor_contact(j, FLAT, fm)
    np.testing.assert_allclose(out[..., :2], j[..., :2])            # vertical only
    np.testing.assert_allclose(out[..., 2] - j[..., 2], shift, atol=1e-12)


def test_pitched_foot_touches_with_its_toe_or_heel():
    fm = FootModel(ankle_height=0.07, toe=0.2, heel=0.05)
    a = 0.3
    for theta in (0.4, -0.4):              # about +Y: positive pitches the toe down (x -> -z)
        R = cv.quat_to_mat(cv.axis_angle_to_quat(np.array([0, 1.0, 0]), theta))
        j = REST.copy()
        j[list(FEET), 2] = [a, a + 0.5]     # the left foot is the lower one
        rot = np.stack([R, np.eye(3)])[None]
        toe_z = a + (R @ [0.2, 0, -0.07])[2]
        heel_z = a + (R @ [-0.05, 0, -0.07])[2]
        assert lowest_foot_point(j[None], rot, fm)[0] == pytest.approx(min(toe_z, heel_z), abs=1e-12)
    assert theta < 0 and heel_z < toe_z     # toe up: the heel is the lowest point


def test_other_band_and_non_finite_frames():
    fm = replace(foot_model(SK, REST[None]), band=(0.04, 0.08))
    j = np.stack([REST + [0, 0, 0.03], REST + [0, 0, 0.06], REST + [0, 0, 0.02]])
    rot = np.concatenate([FLAT, FLAT, np.full_like(FLAT, np.nan)])
    dz = floor_shift(j, rot, fm)
    assert dz[0] == pytest.approx(-0.03) and dz[1] == pytest.approx(-0.03) and dz[2] == 0.0


def test_pipeline_moves_fused_dl_vertically_only(tiny_dataset, tmp_path, monkeypatch):
    """run_sequence with the contact on vs off, the visual branch replaced by the ground truth 2 cm too
    high: only Fused-DL changes, only along z, by the module's rule applied to the contact-off output
    (with the IMU branch's feet), and towards the truth."""
    import torch

    from totalcap.estimator.fusion import FusionConfig, FusionLayer
    from totalcap.estimator.inertial import estimate_sequence
    from totalcap.estimator.model import EstimatorConfig, TotalCaptureModel, run_sequence
    from totalcap.estimator.pvh import PVHCache
    from totalcap.estimator.temporal import TSP, TSPConfig
    from totalcap.estimator.volumetric import VolumetricPoseNet
    from totalcap.sim.formats.totalcapture import load_sequence

    torch.manual_seed(0)
    m = TotalCaptureModel(VolumetricPoseNet(30, 21, 4, 32).eval(), TSP(TSPConfig(hidden=16, layers=1)).eval(),
                          TSP(TSPConfig(hidden=16, layers=1)).eval(), FusionLayer(FusionConfig(hidden=16)).eval())
    seq = load_sequence(tiny_dataset, "S1", "walking2")
    from totalcap.estimator import model as M

    monkeypatch.setattr(M, "visual_joints", lambda model, s, *a, **k: np.asarray(s.gt_pos, float) + [0, 0, 0.02])
    cache = PVHCache(tmp_path / "cache")
    on = run_sequence(m, seq, cache=cache)
    off = run_sequence(replace(m, config=EstimatorConfig(floor_contact=False)), seq, cache=cache)
    for k in ("pvh", "pvh_tsp", "imu", "imu_tsp", "fused_mean"):
        np.testing.assert_array_equal(on.rows[k], off.rows[k])
    d = on.rows["fused_dl"] - off.rows["fused_dl"]
    np.testing.assert_array_equal(d[..., :2], 0.0)
    assert np.ptp(d[..., 2], axis=1).max() < 1e-12                 # one shift per frame
    res = estimate_sequence(seq, root=None)
    fm = foot_model(res.skeleton, np.asarray(seq.gt_pos)[:60])
    want = floor_shift(off.rows["fused_dl"], cv.quat_to_mat(res.bone_quat[:, list(FEET)]), fm)
    np.testing.assert_allclose(d[:, 0, 2], want, atol=1e-9)
    assert (np.abs(want) > 1e-3).mean() > 0.3                      # the test can fail: many frames moved
    gt = np.asarray(seq.gt_pos, float)
    err = [np.linalg.norm(r.rows["fused_dl"] - gt, axis=-1).mean() for r in (on, off)]
    assert err[0] < err[1] - 0.003, err
    assert on.info["floor_contact"]["floor"] == "floor given"
