"""The inertial branch against synthetic IMU data built from the calibration relation.

The oracle: a motion on the default skeleton (random smooth rotations inside the
joint limits, after a 1 s T-pose hold), IMU orientations made from
``R_bone_vicon = R_ref R_imu R_ibᵀ`` with a random heading and random mounts, and the
joints of that motion by the project FK.
"""
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from totalcap.estimator import inertial as ine
from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.joint_limits import JOINT_LIMITS, LIMIT_EULER_ORDER
from totalcap.sim.core.skeleton import forward_kinematics, local_from_global
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS, default_skeleton

FPS = 60.0
HOLD = 60          # frames of T-pose at the start
SPINE = ("Spine", "Spine1", "Spine2", "Spine3")


def _smooth(rng, T, n, fmax=0.8):
    """(T, n) smooth signals in [-1, 1]: a few random sinusoids each."""
    t = np.arange(T) / FPS
    out = np.zeros((T, n))
    for _ in range(3):
        f = rng.uniform(0.1, fmax, n)
        ph = rng.uniform(0, 2 * np.pi, n)
        out += np.sin(2 * np.pi * f * t[:, None] + ph)
    return out / 3


def make_motion(rng, T=900, height=1.75, rule_consistent=False):
    """Local rotations (T, J, 4) and root (T, 3) on default_skeleton(height): T-pose hold, then motion.

    ``rule_consistent``: the bones without a sensor move as the estimator's rule assumes
    (equal spine locals, neck local = head local, shoulders and hands fixed).
    """
    sk = default_skeleton(height)
    J = sk.num_joints
    ramp = np.clip((np.arange(T) - HOLD) / 30.0, 0, 1)[:, None]
    lq = np.tile([1.0, 0, 0, 0], (T, J, 1))
    for j, name in enumerate(sk.names):
        if name not in JOINT_LIMITS:
            continue
        lim = np.array([JOINT_LIMITS[name][a] for a in LIMIT_EULER_ORDER])
        lo, hi = np.minimum(lim[:, 0], 0), np.maximum(lim[:, 1], 0)
        s = 0.5 * (_smooth(rng, T, 3) + 1)                       # in [0, 1], mean 1/2
        ang = (lo + (0.1 + 0.8 * s) * (hi - lo)) * ramp           # starts at 0 = rest
        lq[:, j] = cv.euler_to_quat(ang, LIMIT_EULER_ORDER)
    if rule_consistent:
        for n in SPINE[1:]:
            lq[:, sk.index(n)] = lq[:, sk.index("Spine")]
        lq[:, sk.index("Neck")] = lq[:, sk.index("Head")]
        for n in ("RightShoulder", "LeftShoulder", "RightHand", "LeftHand"):
            lq[:, sk.index(n)] = [1.0, 0, 0, 0]
    # root: heading wanders and turns, small tilts
    yaw = rng.uniform(-np.pi, np.pi) + 2.0 * _smooth(rng, T, 1, 0.2)[:, 0] * ramp[:, 0]
    tilt = 0.15 * _smooth(rng, T, 2) * ramp
    lq[:, 0] = cv.euler_to_quat(np.stack([yaw, tilt[:, 0], tilt[:, 1]], -1), "zyx")
    root = np.zeros((T, 3))
    root[:, :2] = np.cumsum(0.01 * _smooth(rng, T, 2, 0.1), 0)
    root[:, 2] = sk.offsets[0, 2] + 0.03 * _smooth(rng, T, 1)[:, 0] * ramp[:, 0]
    return sk, lq, root


def make_imu(rng, gq, sk):
    """IMU orientations (T, 13, 4) from global bone rotations with a random heading and mounts,
    and the true calibration (q_ref, q_ib) in the internal convention."""
    psi = rng.uniform(-np.pi, np.pi)
    q_b = cv.quat_normalize(rng.normal(size=(13, 4)))         # sensor -> bone, internal axes
    qz = np.array([np.cos(psi / 2), 0, 0, np.sin(psi / 2)])
    G = gq[:, [sk.index(SENSOR_BONE[s]) for s in TC_SENSORS]]
    M = cv.quat_mul(cv.quat_mul(cv.quat_conj(qz), G), q_b)    # R_imu = R_z(ψ)ᵀ G R_b
    return M, np.tile(qz, (13, 1)), q_b


def scenario(seed=0, **kw):
    rng = np.random.default_rng(seed)
    sk, lq, root = make_motion(rng, **kw)
    pos, gq = forward_kinematics(sk, root, lq)
    M, q_ref, q_ib = make_imu(rng, gq, sk)
    tc = [sk.index(n) for n in TC_JOINTS]
    return SimpleNamespace(sk=sk, lq=lq, root=root, pos=pos, gq=gq, M=M, q_ref=q_ref, q_ib=q_ib,
                           gt_pos=pos[:, tc], gt_ori=gq[:, tc])


def sensor_reached(sk):
    """Joints whose position depends only on sensored bones' rotations (all strict ancestors sensored)."""
    sensored = {sk.index(b) for b in SENSOR_BONE.values()}
    out = []
    for j in range(sk.num_joints):
        p, ok = sk.parents[j], True
        while p >= 0:
            ok &= p in sensored
            p = sk.parents[p]
        out.append(ok)
    return np.array(out)


def rel(p, root_idx=0):
    return p - p[:, root_idx:root_idx + 1]


# ---------------------------------------------------------------------------
def test_bone_rotations_invert_the_calibration_relation():
    d = scenario(1)
    bones = ine.bone_rotations(d.M, d.q_ref, d.q_ib)
    G = d.gq[:, [d.sk.index(SENSOR_BONE[s]) for s in TC_SENSORS]]
    assert cv.quat_angle(bones, G).max() < 1e-9
    # in the files' Vicon frame: R_ref R_imu R_ibᵀ equals ZUP_TO_YUP G YUP_TO_ZUP
    q_ref, q_ib = ine.calibration_to_vicon(d.q_ref, d.q_ib)
    back = ine.calibration_from_vicon(q_ref, q_ib)
    assert cv.quat_angle(back[0], d.q_ref).max() < 1e-12 and cv.quat_angle(back[1], d.q_ib).max() < 1e-12
    R = cv.quat_to_mat(q_ref[0]) @ cv.quat_to_mat(d.M[100, 4]) @ cv.quat_to_mat(q_ib[4]).T
    np.testing.assert_allclose(R, cv.ZUP_TO_YUP @ cv.quat_to_mat(G[100, 4]) @ cv.YUP_TO_ZUP, atol=1e-12)


def test_exact_calibration_joints_within_5mm():
    # general motion: every joint a sensor chain reaches (legs, feet, Spine, toes) is exact
    d = scenario(2)
    est = ine.InertialEstimator(d.sk, d.q_ref, d.q_ib)
    out = est.solve(d.M, d.root)
    pos, _ = ine.solve_pose(ine.bone_rotations(d.M, d.q_ref, d.q_ib), d.sk, d.root)
    reached = sensor_reached(d.sk)
    assert {"LeftFoot", "RightToe_End", "Spine"} <= {n for n, r in zip(d.sk.names, reached) if r}
    err = np.linalg.norm(rel(pos) - rel(d.pos), axis=-1) * 1000
    assert err[:, reached].max() < 1e-9                 # mm; measured 3.3e-12
    np.testing.assert_allclose(out["joints"], pos[:, [d.sk.index(n) for n in TC_JOINTS]])
    # the upper body follows the interpolation rule: not exact on arbitrary spines, but close
    assert 1.0 < err[:, ~reached].mean() < 80.0
    # motion whose unsensored bones move as the rule says: all 21 joints + end sites exact
    d = scenario(3, rule_consistent=True)
    pos, gq = ine.solve_pose(ine.bone_rotations(d.M, d.q_ref, d.q_ib), d.sk, d.root)
    assert np.abs(pos - d.pos).max() * 1000 < 5.0
    assert cv.quat_angle(gq, d.gq).max() < 1e-6


def test_unsensored_bone_rule():
    sk = default_skeleton(1.7)
    T = 4
    rng = np.random.default_rng(0)
    qa, qd, qh = (cv.quat_normalize(rng.normal(size=(T, 4))) for _ in range(3))
    G = ine.global_rotations({"Hips": qa, "Spine3": qd, "Head": qh, "RightArm": qa}, sk)
    for k, n in enumerate(("Spine", "Spine1", "Spine2"), start=1):
        ang_a = cv.quat_angle(qa, G[:, sk.index(n)])
        np.testing.assert_allclose(ang_a, k / 4 * cv.quat_angle(qa, qd), atol=1e-9)
        np.testing.assert_allclose(cv.quat_angle(G[:, sk.index(n)], qd), (4 - k) / 4 * cv.quat_angle(qa, qd),
                                   atol=1e-9)
    np.testing.assert_allclose(cv.quat_angle(qd, G[:, sk.index("Neck")]), 0.5 * cv.quat_angle(qd, qh), atol=1e-9)
    # shoulders take the sternum's rotation; a missing forearm follows the upper arm, the hand follows it
    for n, src in (("LeftShoulder", qd), ("RightShoulder", qd), ("RightForeArm", qa), ("RightHand", qa),
                   ("LeftArm", qd), ("Head_End", qh)):
        assert cv.quat_angle(G[:, sk.index(n)], src).max() < 1e-9, n
    # a root without its sensor takes the sternum's rotation
    G = ine.global_rotations({"Spine3": qd}, sk)
    assert cv.quat_angle(G[:, 0], qd).max() < 1e-9


@pytest.mark.parametrize("seed", [4, 5])
def test_calibration_from_tpose_recovers_mounts(seed):
    d = scenario(seed)
    calib = slice(0, HOLD)
    # pose only (a user's recording): heading from the knee hinge
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = ine._calibrate(d.M[calib], None, "tpose", imu_motion=d.M)
    assert r["info"]["heading_method"] == "knee hinge axis"
    err = np.degrees(cv.quat_angle(r["q_ib"], d.q_ib))
    assert err.max() < 0.1, err                          # degrees; measured 0.041
    # without ground truth the world's heading is the subject's facing at calibration:
    # R_ref is the true one turned by the subject's initial heading
    q0 = d.gq[0, 0]                                    # pelvis at the hold: a pure heading
    assert np.degrees(cv.quat_angle(q0, cv.rotvec_to_quat([0, 0, cv.quat_to_rotvec(q0)[2]]))) < 1e-6
    expect = cv.quat_mul(cv.quat_conj(q0), d.q_ref[0])
    assert np.degrees(cv.quat_angle(r["q_ref"], expect)).max() < 0.1     # measured 0.041
    assert r["residual_deg"].max() < 1e-9          # a perfectly still hold (float precision; measured 7e-14)
    # told where the subject faced, the world heading is recovered too
    yaw0 = cv.quat_to_rotvec(q0)[2]
    r_f = ine._calibrate(d.M[calib], None, "tpose", imu_motion=d.M, facing=yaw0)
    assert np.degrees(cv.quat_angle(r_f["q_ref"], d.q_ref)).max() < 0.1  # measured 0.041
    np.testing.assert_allclose(np.degrees(cv.quat_angle(r_f["q_ib"], d.q_ib)), err, atol=1e-6)
    # the public wrapper gives the same
    q_ref, q_ib, res = ine.calibrate_from_pose(d.M[calib], imu_quat_motion=d.M)
    np.testing.assert_allclose(q_ib, r["q_ib"])
    # ground truth over moving frames: joint least squares, exact
    win = slice(0, 400)
    r = ine._calibrate(d.M[win], d.gt_ori[win][:, [TC_JOINTS.index(SENSOR_BONE[s]) for s in TC_SENSORS]])
    assert r["info"]["heading_method"].startswith("ground truth")
    assert np.degrees(cv.quat_angle(r["q_ib"], d.q_ib)).max() < 1.5e-5   # measured 6.2e-6
    assert r["residual_deg"].max() < 1e-5           # the 1-D search's resolution (measured 4.3e-6)
    # ground truth of a static hold cannot fix the heading: it falls back to the knees
    r = ine._calibrate(d.M[calib], d.gt_ori[calib][:, [TC_JOINTS.index(SENSOR_BONE[s]) for s in TC_SENSORS]],
                       imu_motion=d.M)
    assert r["info"]["gt_contrast"] < 1e-6 and r["info"]["heading_method"] == "knee hinge axis"
    assert np.degrees(cv.quat_angle(r["q_ib"], d.q_ib)).max() < 0.1     # measured 0.041


def test_calibration_without_heading_information_warns():
    d = scenario(6)
    with pytest.warns(UserWarning, match="not observable"):
        r = ine._calibrate(d.M[:HOLD], None, "tpose")
    assert r["info"]["heading_method"].startswith("assumed")
    assert r["q_ref"][0] @ [1.0, 0, 0, 0] > 1 - 1e-12     # ψ = 0
    # the fit is exact for the assumed heading: the hold gives back the T-pose
    G = ine.bone_rotations(d.M[:HOLD], r["q_ref"], r["q_ib"])
    assert cv.quat_angle(G, np.array([1.0, 0, 0, 0])).max() < 1e-9


def test_npose_calibration():
    d = scenario(8)
    pose = ine.calibration_pose("npose")
    # left upper arm points down in the N-pose
    la = TC_SENSORS.index("L_UpArm")
    np.testing.assert_allclose(cv.quat_rotate(pose[la], [0, 1.0, 0]), [0, 0, -1.0], atol=1e-12)
    # IMU readings of an N-pose hold with the scenario's mounts: the calibration recovers them
    qz, q_b = d.q_ref[0], d.q_ib
    M_hold = cv.quat_mul(cv.quat_mul(cv.quat_conj(qz), np.broadcast_to(pose, (30, 13, 4))), q_b)
    q_ref, q_ib, _ = ine.calibrate_from_pose(M_hold, pose="npose", heading=float(2 * np.arctan2(qz[3], qz[0])))
    assert np.degrees(cv.quat_angle(q_ib, d.q_ib)).max() < 1e-6


def test_packet_loss_is_filled_by_slerp():
    d = scenario(9)
    rng = np.random.default_rng(0)
    M = d.M.copy()
    T = len(M)
    valid = rng.random((T, 13)) > 0.1                   # 10 % random loss
    valid[300:306, 2] = False                           # a 100 ms burst on the pelvis
    valid[0:3, 5] = False                               # lost at the start
    M[~valid & (rng.random((T, 13)) < 0.5)] = np.nan    # half the lost ones read NaN, half stale values
    est = ine.InertialEstimator(d.sk, d.q_ref, d.q_ib)
    out = est.solve(M, d.root, valid=valid)
    np.testing.assert_array_equal(out["lost"], ~valid)
    assert np.isfinite(out["joints"]).all()
    err = np.linalg.norm(rel(out["joints"]) - rel(d.gt_pos), axis=-1) * 1000
    reached = sensor_reached(d.sk)[[d.sk.index(n) for n in TC_JOINTS]]
    assert np.percentile(err[:, reached], 99) < 1.5 and err[:, reached].max() < 6.0   # measured 0.67, 2.9
    # a filled sample lies between its neighbours (slerp), exact at the valid ones
    filled, lost = ine.fill_gaps(M, valid)
    assert cv.quat_angle(filled[valid], d.M[valid]).max() < 1e-9
    t = 303
    a, b = cv.quat_angle(filled[t, 2], d.M[299, 2]), cv.quat_angle(filled[t, 2], d.M[306, 2])
    np.testing.assert_allclose(a + b, cv.quat_angle(d.M[299, 2], d.M[306, 2]), atol=1e-9)
    # NaN alone (no flags) is detected; frozen packets are detected with drop_repeats
    M2 = d.M.copy()
    M2[50:52, 0] = np.nan
    acc = rng.normal(size=(T, 13, 3))
    M2[101, 3], acc[101, 3] = M2[100, 3], acc[100, 3]
    _, lost2 = ine.fill_gaps(M2, acc=acc, drop_repeats=True)
    assert lost2[50:52, 0].all() and lost2[101, 3] and lost2.sum() == 3


def test_sensor_absent_for_whole_sequence():
    d = scenario(10)
    M = d.M.copy()
    M[:, TC_SENSORS.index("L_Foot")] = np.nan
    est = ine.InertialEstimator(d.sk, d.q_ref, d.q_ib)
    with pytest.warns(UserWarning, match="L_Foot"):
        out = est.solve(M, d.root)
    assert out["missing"] == ["L_Foot"]
    assert np.isfinite(out["joints"]).all()
    iF, iL = TC_JOINTS.index("LeftFoot"), TC_JOINTS.index("LeftLeg")
    assert cv.quat_angle(out["bone_quat"][:, iF], out["bone_quat"][:, iL]).max() < 1e-9
    # everything else is untouched: the left foot joint itself hangs on the (sensored) shank
    err = np.linalg.norm(rel(out["joints"]) - rel(d.gt_pos), axis=-1) * 1000
    assert err[:, iF].max() < 1e-9                         # mm; measured 2.3e-12


def test_skeleton_from_frames_handles_unaligned_bone_frames():
    d = scenario(11)
    sk21 = ine.skeleton_from_frames(d.gt_pos[:HOLD], d.gt_ori[:HOLD])
    ref = default_skeleton(1.75).subset(list(TC_JOINTS))
    np.testing.assert_allclose(sk21.offsets[1:], ref.offsets[1:], atol=1e-9)
    # bone frames rotated by a fixed per-bone offset (real Vicon bones are not world-aligned at rest)
    rng = np.random.default_rng(1)
    C = cv.quat_normalize(rng.normal(size=(21, 4)))
    ori = cv.quat_mul(d.gt_ori, C)
    sk_u = ine.skeleton_from_frames(d.gt_pos[:HOLD], ori[:HOLD])
    loc = np.empty_like(ori)
    for j, p in enumerate(sk_u.parents):
        loc[:, j] = ori[:, j] if p < 0 else cv.quat_mul(cv.quat_conj(ori[:, p]), ori[:, j])
    pos, _ = forward_kinematics(sk_u, d.gt_pos[:, 0], loc)
    assert np.abs(pos - d.gt_pos).max() < 1e-9


def fake_sequence(d, lose=None):
    T = len(d.M)
    valid = np.ones((T, 13), bool) if lose is None else lose
    imu = SimpleNamespace(names=TC_SENSORS, quat=d.M, acc=None, gyro=None, mag=None, valid=valid)
    return SimpleNamespace(imu=imu, gt_pos=d.gt_pos, gt_ori=d.gt_ori, calib_ref=d.q_ref, calib_bone=d.q_ib,
                           bvh_path=None, fps=FPS, manifest={})


def test_estimate_sequence_files_pose_and_defaults():
    d = scenario(12)
    seq = fake_sequence(d)
    r = ine.estimate_sequence(seq)
    assert r.info["calibration"].startswith("files") and r.info["bone_lengths"].startswith("ground truth")
    reached = sensor_reached(d.sk)[[d.sk.index(n) for n in TC_JOINTS]]
    per = np.array([r.errors["per_joint_rel_mm"][n] for n in TC_JOINTS])
    assert per[reached].max() < 1e-9 and r.errors["mpjpe_abs_mm"] < 30     # measured 7.6e-13, 15.3
    # with the GT root, absolute == root-relative error (root is exact)
    assert abs(r.errors["mpjpe_abs_mm"] - r.errors["mpjpe_rel_mm"]) < 1e-6
    # calibration estimated from the sequence's first second (static GT -> knee heading)
    r2 = ine.estimate_sequence(seq, calibration="pose")
    assert r2.info["calib_heading_method"] == "knee hinge axis"
    assert np.degrees(cv.quat_angle(r2.q_ib, d.q_ib)).max() < 0.1       # measured 0.048
    assert r2.errors["mpjpe_rel_mm"] < r.errors["mpjpe_rel_mm"] + 10
    # height-scaled default bones, external root offset by 10 cm: absolute error grows, relative does not
    root = d.gt_pos[:, 0] + [0.1, 0, 0]
    r3 = ine.estimate_sequence(seq, root=root, bone_lengths="default", height=1.75)
    assert r3.info["bone_lengths"].startswith("default") and r3.info["root"] == "external trajectory"
    assert abs(r3.errors["mpjpe_rel_mm"] - r.errors["mpjpe_rel_mm"]) < 1e-9   # measured 1e-13
    assert abs(r3.errors["mpjpe_abs_mm"] - 100.0) < 2.5                        # measured 1.1


def test_bone_lengths_from_the_sequence_bvh(tmp_path):
    from totalcap.sim.formats import bvh
    from totalcap.sim.core.motion import Motion

    sk = default_skeleton(1.6)
    T = 5
    bvh.write_bvh(tmp_path / "walking1_ZXY_Yup.bvh",
                  Motion(sk, np.tile(sk.offsets[0], (T, 1)), np.tile([1.0, 0, 0, 0], (T, sk.num_joints, 1)), FPS))
    d = scenario(14)
    seq = fake_sequence(d)
    seq.gt_ori = seq.gt_pos = None
    seq.bvh_path = tmp_path / "walking1_ZXY_Yup.bvh"
    r = ine.estimate_sequence(seq, calibration="files")
    assert r.info["bone_lengths"].startswith("skeleton BVH") and r.errors is None
    assert r.info["root"].startswith("origin")
    ref = sk.subset(list(TC_JOINTS))
    pos, _ = forward_kinematics(ref, np.zeros((len(d.M), 3)), local_from_global(
        ref, ine.global_rotations({SENSOR_BONE[s]: ine.bone_rotations(d.M, d.q_ref, d.q_ib)[:, i]
                                   for i, s in enumerate(TC_SENSORS)}, ref)))
    np.testing.assert_allclose(r.joints, pos, atol=1e-9)       # measured 1.3e-14


def test_on_disk_round_trip_through_the_dataset_files(tmp_path):
    """Write the synthetic sequence in the TotalCapture layout (the dataset engineer's writers, Vicon
    frame and inches on disk), read it back with load_sequence: the estimator is exact."""
    from totalcap.sim.formats import totalcapture as tcf

    d = scenario(13)
    T = 300
    folder = tmp_path / "S1" / "walking1"
    tcf.write_ground_truth(folder, d.gt_pos[:T], d.gt_ori[:T])
    acc = np.zeros((T, 13, 3))
    tcf.write_sensors(folder / "walking1_Xsens_AuxFields.sensors",
                      tcf.ImuData(TC_SENSORS, d.M[:T], acc, acc, acc, np.ones((T, 13), bool)))
    q_ref, q_ib = ine.calibration_to_vicon(d.q_ref, d.q_ib, "tc-solved")   # as the orientation file
    tcf.write_imu_calibration(folder / "s1_walking1_calib_imu_ref.txt", q_ref)
    tcf.write_imu_calibration(folder / "s1_walking1_calib_imu_bone.txt", q_ib)
    seq = tcf.load_sequence(tmp_path, "S1", "walking1")
    r = ine.estimate_sequence(seq)
    reached = sensor_reached(d.sk)[[d.sk.index(n) for n in TC_JOINTS]]
    per = np.array([r.errors["per_joint_rel_mm"][n] for n in TC_JOINTS])
    assert per[reached].max() < 1e-5, per                  # mm; measured 5.3e-6
    assert cv.quat_angle(r.bone_quat[:, 0], d.gt_ori[:T, 0]).max() < 1e-6


def _simulate(preset, seed, T=480):
    """The IMU engineer's simulator on the MuJoCo humanoid playing a synthetic motion."""
    from totalcap.sim.studio import imu
    from totalcap.sim.studio.humanoid import BodyShape, compile_humanoid
    from totalcap.sim.core.motion import Motion
    from totalcap.sim.studio.playback import iter_playback

    hum = compile_humanoid(BodyShape(), floor=False)
    _, lq, root = make_motion(np.random.default_rng(seed), T=T)
    sim = imu.ImuSimulator(hum, preset, np.random.default_rng(seed + 100))
    Q, V = [], []
    for _, data in iter_playback(hum, Motion(hum.skeleton, root, lq, FPS)):
        f = sim.step(data)
        Q.append(f.quat.copy())
        V.append(f.valid.copy())
    order = [sim.sensors.index(s) for s in TC_SENSORS]
    q_ref, q_ib = sim.true_calibration()
    q_ref, q_ib = ine.calibration_from_vicon(q_ref[order], q_ib[order])
    return np.array(Q)[:, order], np.array(V)[:, order], q_ref, q_ib


@pytest.mark.parametrize("preset,tol_deg", [("none", 2.0), ("xsens", 5.0)])
def test_tpose_calibration_on_simulated_imus(preset, tol_deg):
    """Oracle: the simulator's true mounts (MuJoCo site frames ∘ misalignment). The calibration sees
    only the IMU stream: the first second's T-pose hold and the knees over the motion."""
    for seed in (0, 1):
        Q, V, q_ref, q_ib = _simulate(preset, seed)
        filled, _ = ine.fill_gaps(Q, V)
        q_ref_est, q_ib_est, res = ine.calibrate_from_pose(filled[:HOLD], imu_quat_motion=filled)
        err = np.degrees(cv.quat_angle(q_ib_est, q_ib))
        assert err.max() < tol_deg, (preset, seed, err.round(2))
        assert np.all(res < 1.5)


@pytest.mark.slow   # ~8-17 s of rendering on the shared machine; the in-memory tests cover the default run
def test_end_to_end_on_a_generated_dataset(shared_data, tmp_path):
    """The generator (MuJoCo humanoid, IMU simulator 'none', files on disk) -> load_sequence ->
    estimate_sequence. Oracle: the ground truth the generator wrote (MuJoCo body frames)."""
    from totalcap.sim.formats import totalcapture as tcf
    from totalcap.sim.studio import generate as gen

    cfg = gen.GenerateConfig(motions=(str(shared_data / "bvh" / "bandai_walk_normal_001.bvh"),), out=str(tmp_path), subjects=1,
                             resolution=(64, 36), imu_noise="none", matte_noise="none", max_frames=120,
                             xsens_sensors=False)
    gen.generate(cfg, progress=False)
    (ref,) = tcf.discover(tmp_path)
    seq = tcf.load_sequence(tmp_path, ref.subject, ref.seq)
    for calibration in ("files", "pose"):
        r = ine.estimate_sequence(seq, calibration=calibration)
        per = r.errors["per_joint_rel_mm"]
        # legs hang on sensored bones only: exact up to the files' decimals
        for j in ("Spine", "RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot"):
            assert per[j] < 1.0, (calibration, j, per[j])
        # the upper body follows the rule for unsensored bones (shoulders fixed): a few cm at most
        assert r.errors["mpjpe_rel_mm"] < 15.0 and max(per.values()) < 40.0, per
    assert r.info["calib_heading_method"] == "ground truth of the calibration frames"


def test_xsens_preset_on_a_procedural_walk_within_40mm():
    """A procedural walk (T-pose hold first) on an unseen-size subject, read by the IMU simulator
    with the 'xsens' error model as the generator does; ground truth from MuJoCo's body frames.
    Every calibration path stays within the 40 mm target (root-relative MPJPE, 21 joints)."""
    from totalcap.sim.studio import imu, motions
    from totalcap.sim.formats.totalcapture import ImuData
    from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, compile_humanoid
    from totalcap.sim.studio.playback import iter_playback

    hum = compile_humanoid(SUBJECT_SHAPES["tall_slim"], floor=False)
    m = motions.library(3, 8.0, hum.skeleton, names=["walking2"])["walking2"]
    sim = imu.ImuSimulator(hum, "xsens", np.random.default_rng(5))
    body = [hum.body_ids[j] for j in TC_JOINTS]
    rec = {k: [] for k in ("quat", "acc", "gyro", "mag", "valid", "pos", "ori")}
    for _, dd in iter_playback(hum, m):
        f = sim.step(dd)
        for k in ("quat", "acc", "gyro", "mag", "valid"):
            rec[k].append(getattr(f, k).copy())
        rec["pos"].append(dd.xpos[body].copy())
        rec["ori"].append(dd.xquat[body].copy())
    a = {k: np.array(v) for k, v in rec.items()}
    q_ref, q_ib = ine.calibration_from_vicon(*sim.calibration())
    seq = SimpleNamespace(imu=ImuData(tuple(sim.sensors), a["quat"], a["acc"], a["gyro"], a["mag"], a["valid"]),
                          gt_pos=a["pos"], gt_ori=a["ori"], calib_ref=q_ref, calib_bone=q_ib, bvh_path=None,
                          fps=FPS, manifest=None)
    errs = {}
    for cal in ("files", "pose"):
        errs[cal] = ine.estimate_sequence(seq, calibration=cal).errors["mpjpe_rel_mm"]
    # a user's recording: no orientations, no files; T-pose + knee heading, told the facing direction
    skel = ine.skeleton_from_frames(a["pos"][:HOLD], a["ori"][:HOLD])
    R0 = cv.quat_to_mat(a["ori"][0, 0])
    user = SimpleNamespace(**{**vars(seq), "gt_ori": None, "calib_ref": None, "calib_bone": None})
    r = ine.estimate_sequence(user, calibration="pose", skeleton=skel, facing=float(np.arctan2(R0[1, 0], R0[0, 0])))
    assert r.info["calib_heading_method"] == "knee hinge axis"
    errs["tpose"] = r.errors["mpjpe_rel_mm"]
    assert max(errs.values()) < 40.0, errs
