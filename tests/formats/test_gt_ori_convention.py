"""The bone-frame convention of gt_skel_gbl_ori.txt: the real files' ('tc-solved') both ways, the
old 'rest-identity', detection from the first second, the manifest key and the calib_imu_bone
relation. Fixtures are written by the tests (no real dataset files)."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS, tc_skeleton
from totalcap.sim.formats import totalcapture as tc

J = {n: i for i, n in enumerate(TC_JOINTS)}
SPINE = ("Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck")
LEGS = ("RightUpLeg", "RightLeg", "LeftUpLeg", "LeftLeg")
RIGHT_ARM = ("RightShoulder", "RightArm", "RightForeArm")
LEFT_ARM = ("LeftShoulder", "LeftArm", "LeftForeArm")


def _tpose(T=90, heading=np.pi / 2, droop_deg=25.0, rng=None):
    """Internal rest-identity bone rotations of a held T-pose, arms ``droop_deg`` below horizontal,
    the body turned ``heading`` about Z (π/2: facing internal +Y = Vicon −Z, the real recording)."""
    h = cv.axis_angle_to_quat(np.array([0.0, 0, 1]), np.array(heading))
    G = np.tile(h, (T, 21, 1))
    for side, s in (("Right", 1.0), ("Left", -1.0)):
        d = cv.axis_angle_to_quat(np.array([1.0, 0, 0]), np.array(s * np.radians(droop_deg)))
        for b in ("Arm", "ForeArm", "Hand"):
            G[:, J[side + b]] = cv.quat_mul(h, d)
    if rng is not None:       # a few degrees of sway
        G = cv.quat_mul(G, cv.rotvec_to_quat(rng.normal(0, np.radians(2), G.shape[:2] + (3,))))
    return G


def test_rest_frames_point_to_the_child_as_the_real_files():
    """FORMATS.md: in each bone's own frame the child is −Z (spine, neck), +Z (legs), +X (right arm),
    −X (left arm); the frames are derived from the skeleton's rest pose."""
    sk = tc_skeleton(1.8)
    rest = sk.rest_positions()
    C = tc.gt_rest_frames(sk)
    child = {"Hips": "Spine", "Spine": "Spine1", "Spine1": "Spine2", "Spine2": "Spine3", "Spine3": "Neck",
             "Neck": "Head", "RightUpLeg": "RightLeg", "RightLeg": "RightFoot", "LeftUpLeg": "LeftLeg",
             "LeftLeg": "LeftFoot", "RightShoulder": "RightArm", "RightArm": "RightForeArm",
             "RightForeArm": "RightHand", "LeftShoulder": "LeftArm", "LeftArm": "LeftForeArm",
             "LeftForeArm": "LeftHand"}
    want = {**{b: (0, 0, -1) for b in SPINE}, **{b: (0, 0, 1) for b in LEGS},
            **{b: (1, 0, 0) for b in RIGHT_ARM}, **{b: (-1, 0, 0) for b in LEFT_ARM}}
    for b, axis in want.items():
        d = rest[sk.index(child[b])] - rest[sk.index(b)]
        local = cv.quat_rotate(cv.quat_conj(C[J[b]]), d / np.linalg.norm(d))
        np.testing.assert_allclose(local, axis, atol=1e-12, err_msg=b)
    # straight bones: one common frame, X right (−Y internal), Y back (−X), Z down
    np.testing.assert_allclose(cv.quat_to_mat(C[J["Spine2"]]), [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-12)
    assert np.max(cv.quat_angle(C, C[:1])) < 1e-9
    np.testing.assert_allclose(tc.gt_rest_frames(), tc.gt_rest_frames(tc_skeleton()), atol=0)


def test_real_tpose_reads_as_measured():
    """Facing Vicon −Z (the real recording's T-pose), spine and legs are 90° about Vicon X, rotation
    vector (1.57, 0, 0) rad (FORMATS.md); R_x(−90°) on the right brings them to identity."""
    q = tc.gt_ori_from_internal(_tpose(T=1), "tc-solved")
    for b in SPINE + LEGS:
        np.testing.assert_allclose(cv.quat_to_rotvec(q[0, J[b]]), [np.pi / 2, 0, 0], atol=1e-9, err_msg=b)
        fixed = cv.quat_mul(q[0, J[b]], cv.axis_angle_to_quat(np.array([1.0, 0, 0]), np.array(-np.pi / 2)))
        assert cv.quat_angle(fixed) < 1e-9
    # the pelvis turning is a rotation about the vertical Vicon Y after that fix
    turned = tc.gt_ori_from_internal(_tpose(T=1, heading=np.pi / 2 + 0.4), "tc-solved")[0, J["Hips"]]
    fixed = cv.quat_mul(turned, cv.axis_angle_to_quat(np.array([1.0, 0, 0]), np.array(-np.pi / 2)))
    np.testing.assert_allclose(cv.quat_to_rotvec(fixed), [0, 0.4, 0], atol=1e-9)


@pytest.mark.parametrize("convention", tc.GT_ORI_CONVENTIONS)
@pytest.mark.parametrize("order", tc.QUAT_ORDERS)
def test_round_trip_both_conventions(tmp_path, convention, order):
    rng = np.random.default_rng(5)
    G = _tpose(T=80, rng=rng)
    G[60:] = cv.quat_normalize(rng.normal(size=(20, 21, 4)))       # after the first second: anything
    pos = rng.uniform(-2, 2, (80, 21, 3))
    tc.write_ground_truth(tmp_path, pos, G, order, convention)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                            # the first second matches: no warning
        back = tc.read_gt_ori(tmp_path / "gt_skel_gbl_ori.txt", order)
        given = tc.read_gt_ori(tmp_path / "gt_skel_gbl_ori.txt", order, convention)
    assert np.max(cv.quat_angle(back, G)) < 1e-9 and np.max(cv.quat_angle(given, G)) < 1e-9
    # the file holds gt_ori_from_internal (canonical, 10 decimals)
    line = (tmp_path / "gt_skel_gbl_ori.txt").read_text().splitlines()[1].split("\t")[J["Hips"]]
    q = np.array([float(x) for x in line.split()])
    q = q[[3, 0, 1, 2]] if order == "xyzw" else q
    assert cv.quat_angle(q, tc.gt_ori_from_internal(G[0, J["Hips"]][None], convention)[0]) < 1e-9


def test_detection_and_its_warnings(tmp_path):
    G = _tpose(T=120, rng=np.random.default_rng(1))
    tc.write_ground_truth(tmp_path, np.zeros((120, 21, 3)), G, convention="rest-identity")
    path = tmp_path / "gt_skel_gbl_ori.txt"
    q = tc._read_gt_ori(path, "xyzw", "rest-identity", None, None)[0]
    found, scores = tc.detect_gt_ori_convention(tc.gt_ori_from_internal(q, "rest-identity"))
    assert found == "rest-identity" and scores["rest-identity"] > 0.95 and abs(scores["tc-solved"]) < 0.2
    # a manifest claiming tc-solved: detected, read as rest-identity, a warning naming the file
    with pytest.warns(UserWarning, match=r"gt_skel_gbl_ori\.txt.*manifest says 'tc-solved'.*'rest-identity'"):
        back = tc.read_gt_ori(path, expected="tc-solved")
    assert np.max(cv.quat_angle(back, G)) < 1e-9
    # the option overrides (and says that the file does not look like it)
    with pytest.warns(UserWarning, match="read as 'tc-solved' as asked"):
        wrong = tc.read_gt_ori(path, convention="tc-solved")
    assert np.median(cv.quat_angle(wrong, G)) > np.radians(60)
    # nothing upright (random rotations): the expected convention, with a warning
    tc.write_ground_truth(tmp_path / "r", np.zeros((30, 21, 3)),
                          cv.quat_normalize(np.random.default_rng(2).normal(size=(30, 21, 4))))
    with pytest.warns(UserWarning, match="fit no convention clearly"):
        tc.read_gt_ori(tmp_path / "r" / "gt_skel_gbl_ori.txt", expected="tc-solved")


def _lying_motion(T=120, seed=3):
    """``(global rotations (T, 21, 4), positions (T, 21, 3))`` of the default skeleton lying down
    (turned 90° about the internal Y axis) and moving its joints by up to 0.5 rad: no standing pose
    (and read in 'rest-identity', a 'tc-solved' file of it stands upright)."""
    from totalcap.sim.core.skeleton import forward_kinematics

    sk = tc_skeleton()
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None, None] / 60.0
    local = cv.rotvec_to_quat(0.5 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, (1, len(sk.names), 3)) * t
                                           + rng.uniform(0, 6.3, (1, len(sk.names), 3))))
    local[:, 0] = cv.quat_mul(cv.axis_angle_to_quat(np.array([0.0, 1, 0]), np.array(np.pi / 2)), local[:, 0])
    pos, glob = forward_kinematics(sk, np.tile([0.0, 0, 0.2], (T, 1)), local)
    idx = [sk.index(n) for n in TC_JOINTS]
    return glob[:, idx], pos[:, idx]


@pytest.mark.parametrize("convention", tc.GT_ORI_CONVENTIONS)
def test_detection_from_the_positions_when_nobody_stands(tmp_path, convention):
    """A recording that starts lying down: the first frames' uprightness is no guide (a 'tc-solved'
    file of it even stands upright read as 'rest-identity': 11 HDM05 lie-down takes of the training
    data were misread so), but the bone rotations read in the right convention turn each rest bone
    onto the direction to its child in gt_skel_gbl_pos.txt (cosine 1.0; the other about 0), and that
    decides."""
    G, P = _lying_motion()
    q = tc.gt_ori_from_internal(G, convention)
    other = next(c for c in tc.GT_ORI_CONVENTIONS if c != convention)
    upright = {"tc-solved": "rest-identity", "rest-identity": None}[convention]
    assert tc.detect_gt_ori_convention(q)[0] == upright                 # uprightness: wrong, or unclear
    found, agree = tc.detect_gt_ori_convention_from_positions(q, P)
    assert found == convention and agree[convention] > 0.999 and agree[other] < 0.5, agree
    folder = tmp_path / "S1" / "acting1"
    tc.write_ground_truth(folder, P, G, convention=convention)
    (tmp_path / "manifest.json").write_text(json.dumps({tc.MANIFEST_CONVENTION_KEY: convention}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")                                   # decided, as the manifest says: no warning
        seq = tc.read_sequence_files(tmp_path, "S1", "acting1")
    assert seq.gt_ori_convention == convention and np.max(cv.quat_angle(seq.gt_ori, G)) < 1e-6
    with pytest.warns(UserWarning, match="point at their children.*read as"):   # a manifest saying otherwise
        assert tc.resolve_gt_ori_convention(q, "f.txt", expected=other, gt_pos=P) == convention


def _dataset(tmp_path, convention, manifest):
    """A one-sequence dataset: a T-pose then motion, IMUs with mounts, calibration files written in
    ``convention`` with R_bone_file = R_ref R_imu R_ibᵀ."""
    rng = np.random.default_rng(7)
    T = 90
    G = _tpose(T=T, rng=rng)
    folder = tmp_path / "S1" / "walking1"
    tc.write_ground_truth(folder, rng.uniform(-1, 1, (T, 21, 3)), G, convention=convention)
    psi = 0.7
    q_ref_int = np.tile(cv.axis_angle_to_quat(np.array([0.0, 0, 1]), np.array(psi)), (13, 1))
    q_ib_int = cv.quat_normalize(rng.normal(size=(13, 4)))
    bones = G[:, [J[SENSOR_BONE[s]] for s in TC_SENSORS]]
    M = cv.quat_mul(cv.quat_mul(cv.quat_conj(q_ref_int), bones), q_ib_int)    # G = R_ref M R_ibᵀ
    acc = np.zeros((T, 13, 3))
    tc.write_sensors(folder / "walking1_Xsens_AuxFields.sensors", tc.ImuData(TC_SENSORS, M, acc, acc, acc,
                                                                               np.ones((T, 13), bool)))
    tc.write_imu_calibration(folder / "s1_walking1_calib_imu_ref.txt", tc.imu_calibration_to_vicon(q_ref_int))
    tc.write_imu_calibration(folder / "s1_walking1_calib_imu_bone.txt",
                             tc.bone_calibration_from_internal(q_ib_int, TC_SENSORS, convention))
    if manifest is not None:
        (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    return G, M


@pytest.mark.parametrize("convention", tc.GT_ORI_CONVENTIONS)
def test_calibration_files_follow_the_convention(tmp_path, convention):
    """The files' relation holds in the file's own frames, and load_sequence gives internal ones."""
    G, M = _dataset(tmp_path, convention, {"fps": 60, tc.MANIFEST_CONVENTION_KEY: convention})
    folder = tmp_path / "S1" / "walking1"
    _, ref = tc.read_imu_calibration(folder / "s1_walking1_calib_imu_ref.txt")
    _, ib = tc.read_imu_calibration(folder / "s1_walking1_calib_imu_bone.txt")
    q_file = tc._read_gt_ori(folder / "gt_skel_gbl_ori.txt", "xyzw", convention, None, None)[0]
    q_file = tc.gt_ori_from_internal(q_file, convention)
    rel = cv.quat_mul(cv.quat_mul(ref, M), cv.quat_conj(ib))          # R_ref R_imu R_ibᵀ, Vicon frame
    assert np.max(cv.quat_angle(rel, q_file[:, [J[SENSOR_BONE[s]] for s in TC_SENSORS]])) < 1e-8
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        seq = tc.load_sequence(tmp_path, "S1", "walking1")
    assert seq.gt_ori_convention == convention
    assert np.max(cv.quat_angle(seq.gt_ori, G)) < 1e-9
    internal = cv.quat_mul(cv.quat_mul(seq.calib_ref, seq.imu.quat), cv.quat_conj(seq.calib_bone))
    # the .sensors file holds 8 decimals: measured 1.7e-8 rad
    assert np.max(cv.quat_angle(internal, G[:, [J[SENSOR_BONE[s]] for s in TC_SENSORS]])) < 4e-8


def test_manifest_key_and_defaults(tmp_path):
    # no manifest (a real download): detected; an old manifest without the key means rest-identity
    _dataset(tmp_path / "real", "tc-solved", None)
    assert tc.load_sequence(tmp_path / "real", "S1", "walking1").gt_ori_convention == "tc-solved"
    assert tc.manifest_gt_ori_convention({"fps": 60}) == "rest-identity"
    assert tc.manifest_gt_ori_convention(None) is None
    _dataset(tmp_path / "old", "rest-identity", {"fps": 60})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tc.load_sequence(tmp_path / "old", "S1", "walking1").gt_ori_convention == "rest-identity"
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text(json.dumps({tc.MANIFEST_CONVENTION_KEY: "yup"}))
    with pytest.raises(tc.FormatError, match="gt_ori_convention"):
        tc.read_manifest(tmp_path / "bad")
    with pytest.raises(ValueError, match="convention"):
        tc.gt_ori_to_internal(np.array([1.0, 0, 0, 0]), "identity")
