"""Self-calibration without calibration files, on a simulated reproduction of the real failure:
the orientation file in the real convention ('tc-solved'), a static T-pose with the upper arms 25°
below horizontal for the first second, per-sensor heading offsets of 2–5° (magnetic disturbance),
'xsens' noise. The estimated calibration must come within 10 % of the MPJPE (root-relative) the
true calibration gives. Data: the studio's generator (mattes are not needed: the renderer is
replaced by blank masks to keep the test short)."""
from __future__ import annotations

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

from totalcap.estimator import inertial as ine
from totalcap.sim.core import conventions as cv
from totalcap.sim.formats import totalcapture as tc

DROOP = np.radians(25.0)


def _droop_arms(m, hold: float = 1.0, blend: float = 0.5):
    """The motion with its T-pose hold's upper arms 25° below horizontal (as in the real recording)."""
    T, names = m.num_frames, m.skeleton.names
    t = np.arange(T) / m.fps
    w = np.clip((t - hold) / blend, 0, 1)
    w = w * w * (3 - 2 * w)
    lq = m.local_quat.copy()
    for side, s in (("Right", 1.0), ("Left", -1.0)):
        j = names.index(f"{side}Arm")
        d = cv.axis_angle_to_quat(np.array([1.0, 0, 0]), np.array(s * DROOP))
        lq[:, j] = cv.quat_slerp(np.broadcast_to(d, (T, 4)), lq[:, j], w)
    return replace(m, local_quat=cv.quat_fix_sign(lq, axis=0))


def _generate(out, monkeypatch, sequences, seconds, subjects=1, seed=11):
    from totalcap.sim.studio import generate as gen
    from totalcap.sim.studio import render

    orig_load, orig_render = gen._load_motion, render.SilhouetteRenderer.render

    def load(cfg, shard, skel):
        m, rep = orig_load(cfg, shard, skel)
        return _droop_arms(m), rep

    def blank(self, data):
        if not hasattr(self, "_blank"):
            self._blank = np.zeros_like(orig_render(self, data))
        return self._blank

    monkeypatch.setattr(gen, "_load_motion", load)
    monkeypatch.setattr(render.SilhouetteRenderer, "render", blank)
    cfg = gen.GenerateConfig(motions=("procedural",), out=str(out), subjects=subjects, resolution=(64, 36),
                             imu_noise="xsens", matte_noise="none", seed=seed, seconds=seconds,
                             sequences=tuple(sequences))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gen.generate(cfg, progress=False)
    return out


def _offsets(key: str) -> np.ndarray:
    r = np.random.default_rng(sum(map(ord, key)))
    return np.radians(r.uniform(2.0, 5.0, 13) * r.choice([-1.0, 1.0], 13))


def _sequence(root, ref, convention="auto"):
    """The sequence with each sensor's global frame turned by its offset, and the true calibration
    (the generator's true mounts and heading, with those offsets)."""
    delta = _offsets(f"{ref.subject}/{ref.seq}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = tc.load_sequence(root, ref.subject, ref.seq, gt_ori_convention=convention)
    assert s.gt_ori_convention == ("tc-solved" if convention == "auto" else convention)
    assert convention != "auto" or not [w for w in caught if "convention" in str(w.message)]
    s.imu.quat = cv.quat_mul(ine._qz(delta)[None], s.imu.quat)
    rec = json.loads((root / ref.subject / ref.seq / "shard.json").read_text())["imu"]
    q_ref, q_ib = ine.calibration_from_vicon(np.array(rec["true_calib_ref_wxyz"]),
                                             np.array(rec["true_calib_bone_wxyz"]))
    s.calib_ref = s.calib_bone = None                      # no calibration files
    return s, (cv.quat_mul(q_ref, ine._qz(-delta)), q_ib)


def _mpjpe(s, calibration, true=None):
    if true is not None:
        s.calib_ref, s.calib_bone = true
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ine.estimate_sequence(s, root="gt", calibration=calibration)
    s.calib_ref = s.calib_bone = None
    return r


def _compare(root):
    rows = {}
    for ref in tc.discover(root):
        s, true = _sequence(root, ref)
        r_true = _mpjpe(s, "files", true)
        r_auto = _mpjpe(s, "auto")
        assert r_auto.info["calibration"].startswith("estimated")
        assert r_auto.info["calib_heading_observable"] and not r_auto.info["calib_residual_sees_heading"]
        assert len(r_auto.info["calib_chain_refinement"]) == len(ine.ACCEL_JOINTS)
        psi = 2 * np.arctan2(true[0][:, 3], true[0][:, 0])
        est = 2 * np.arctan2(r_auto.q_ref[:, 3], r_auto.q_ref[:, 0])
        rows[f"{ref.subject}/{ref.seq}"] = (r_true.errors["mpjpe_rel_mm"], r_auto.errors["mpjpe_rel_mm"],
                         float(np.degrees(np.abs(ine._wrap(est - psi))).max()))
    return rows


def test_self_calibration_reproduces_the_true_calibration(tmp_path, monkeypatch):
    root = _generate(tmp_path / "d", monkeypatch, ["walking2"], seconds=8)
    rows = _compare(root)
    true, auto, worst = rows["S1/walking2"]
    # measured: true 10.66 mm, auto 9.64 mm (−9.6 %), worst sensor heading error 3.3°
    assert auto <= 1.10 * true, rows
    assert worst < 12.0, rows
    # the old reading (orientation file taken as rest-identity) is flagged by the reader
    ref = tc.discover(root)[0]
    with pytest.warns(UserWarning, match="read as 'rest-identity' as asked"):
        tc.load_sequence(root, ref.subject, ref.seq, gt_ori_convention="rest-identity")


def test_heading_not_observable_is_said_and_flagged(tmp_path, monkeypatch):
    """A still subject (only the T-pose hold): nothing fixes the heading; the result says so."""
    root = _generate(tmp_path / "d", monkeypatch, ["walking2"], seconds=8)
    ref = tc.discover(root)[0]
    s, _ = _sequence(root, ref)
    T = 60
    s.imu = s.imu.slice(0, T)
    s.gt_pos, s.gt_ori, s.num_frames = s.gt_pos[:T], s.gt_ori[:T], T
    with pytest.warns(UserWarning, match="not observable"):
        r = ine.estimate_sequence(s, root="gt", calibration="auto")
    assert r.info["calib_heading_method"].startswith("assumed")
    assert r.info["calib_heading_observable"] is False and "calib_heading_unobservable" in r.info


def test_pose_from_positions_sees_the_droop_and_the_facing():
    """(a): the facing and the limbs' directions from the ground-truth positions alone."""
    from totalcap.sim.core.skeleton import forward_kinematics
    from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS, tc_skeleton

    sk = tc_skeleton(1.7)
    yaw = 0.8
    local = np.tile([1.0, 0, 0, 0], (1, sk.num_joints, 1))
    local[0, 0] = ine._qz(yaw)
    for side, s in (("Right", 1.0), ("Left", -1.0)):
        local[0, sk.index(f"{side}Arm")] = cv.axis_angle_to_quat(np.array([1.0, 0, 0]), np.array(s * DROOP))
    pos, G = forward_kinematics(sk, np.zeros((1, 3)), local)
    pose, facing = ine.pose_from_positions(pos)
    assert abs(ine._wrap(facing - yaw)) < 1e-9
    want = G[0, [TC_JOINTS.index(SENSOR_BONE[s]) for s in TC_SENSORS]]
    got = cv.quat_mul(ine._qz(facing), pose)
    assert np.degrees(cv.quat_angle(got, want)).max() < 1e-6


def test_joint_heading_from_two_segments():
    """(a): two segments joined by a joint moving freely; sensor 1's global frame turned by 4°. The
    relative heading and the sensors' positions relative to the joint come back from the
    accelerations alone (oracle: the construction; measured error 0.03°, 0.5 mm)."""
    fps, T = 120.0, 1200
    t = np.arange(T) / fps
    rng = np.random.default_rng(3)

    def rotations():
        f, ph, a = rng.uniform(0.3, 1.5, (3, 3)), rng.uniform(0, 6.3, (3, 3)), rng.uniform(0.2, 0.8, (3, 3))
        return cv.rotvec_to_quat((a[None] * np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None])).sum(1))

    q1, q2 = rotations(), rotations()
    joint = np.stack([0.4 * np.sin(4.4 * t), 0.3 * np.cos(3.1 * t + 1), 1 + 0.1 * np.sin(6.9 * t)], -1)
    r1, r2 = np.array([-0.02, -0.05, 0.2]), np.array([0.03, -0.04, -0.15])       # sensor − joint

    def specific_force(q, r):
        p = joint + cv.quat_rotate(q, np.broadcast_to(r, joint.shape))
        a = np.gradient(np.gradient(p, 1 / fps, axis=0), 1 / fps, axis=0)
        return cv.quat_rotate(cv.quat_conj(q), a + [0.0, 0.0, 9.81])

    delta = np.radians(4.0)
    M = np.stack([cv.quat_mul(ine._qz(-delta), q1), q2], 1)
    A, B = ine._joint_terms(M, np.stack([specific_force(q1, r1), specific_force(q2, r2)], 1), fps, 1)
    d, rep = ine.joint_heading(A[2:-2, 0], B[2:-2, 0], A[2:-2, 1], B[2:-2, 1])
    assert abs(np.degrees(d) - 4.0) < 0.1, rep
    assert np.abs(np.array(rep["r1_m"]) - r1).max() < 2e-3 and np.abs(np.array(rep["r2_m"]) - r2).max() < 2e-3
    assert np.isnan(ine.joint_heading(A[:5, 0], B[:5, 0], A[:5, 1], B[:5, 1])[0])   # too few frames


@pytest.mark.slow
def test_self_calibration_on_the_test_split(tmp_path, monkeypatch):
    """Two subjects, walking2 / acting3 / freestyle3, 20 s each. Measured: true 10.33 mm, auto
    11.15 mm (+8.0 %; per sequence −4 % to +22 %), worst sensor heading 5.2° off. Every sensor's
    heading is refined on the kinematic chain (the accelerations at shared joints); what is left is
    mostly the mounts fitted to a 1 s hold (true headings with those mounts: +2.7 %). Asserted: the
    issue's 10 % on the mean and no sensor's heading 20° off (the old failure: ~90° off, ~100 mm)."""
    root = _generate(tmp_path / "d", monkeypatch, ["walking2", "acting3", "freestyle3"], seconds=20, subjects=2)
    rows = _compare(root)
    true = np.mean([r[0] for r in rows.values()])
    auto = np.mean([r[1] for r in rows.values()])
    assert auto <= 1.10 * true, rows
    assert max(r[2] for r in rows.values()) < 20.0, rows
