"""Retargeting, resampling and grounding (totalcap.sim.studio.retarget): name maps, rest-pose correction,
round trips through other rest poses, analytic resampling, grounding, and real BVH walking."""

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, UserError
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.retarget import (
    JOINT_MAPS,
    contact_points,
    detect_scheme,
    ground,
    load_joint_map,
    prepare_motion,
    resample,
    retarget,
)
from totalcap.sim.core.skeleton import Skeleton, local_from_global
from totalcap.sim.core.topology import END_SITES, TC_JOINTS, default_skeleton

Z = np.array([0.0, 0.0, 1.0])


def _first(spec):
    return spec.split("|")[0]


def _scheme_skeleton(scheme: str, prefix: str = "") -> tuple[Skeleton, dict]:
    """The default skeleton restricted to the joints a scheme maps, renamed to the scheme's names."""
    tgt = default_skeleton(1.75)
    jmap = JOINT_MAPS[scheme]
    keep = [n for n in tgt.names if n in jmap]
    sub = tgt.subset(keep)
    names, rename = [], {}
    for n in sub.names:
        spec = _first(jmap[n])
        if spec.endswith(".end"):
            new = f"{prefix}{spec[:-4]}_End"
        else:
            new = prefix + spec
        names.append(new)
        rename[n] = new
    ends = {rename[n] for n in sub.names if _first(jmap[n]).endswith(".end")}
    ends |= {rename[n] for n in sub.end_sites}
    return Skeleton(tuple(names), sub.parents, sub.offsets, frozenset(ends)), rename


def _random_motion(skel: Skeleton, rng, T=12, amp=0.4, fps=30.0) -> Motion:
    rv = amp * rng.normal(size=(T, skel.num_joints, 3))
    for j, n in enumerate(skel.names):
        if n in skel.end_sites:
            rv[:, j] = 0
    lq = cv.rotvec_to_quat(rv)
    root = rng.normal(size=(T, 3)) * 0.3 + [0, 0, 1.0]
    return Motion(skel, root, lq, fps)


# ---------------------------------------------------------------------------
# name maps
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("scheme", sorted(JOINT_MAPS))
def test_maps_are_injective_and_detected(scheme):
    jmap = JOINT_MAPS[scheme]
    assert set(jmap) <= set(TC_JOINTS) | set(END_SITES)
    firsts = [_first(v) for v in jmap.values()]
    assert len(set(firsts)) == len(firsts), "two target joints share a source joint"
    skel, _ = _scheme_skeleton(scheme)
    assert detect_scheme(skel.names) == scheme


def test_mixamo_prefix_detected_and_resolved():
    skel, rename = _scheme_skeleton("mixamo", prefix="mixamorig:")
    assert skel.names[0] == "mixamorig:Hips"
    assert detect_scheme(skel.names) == "mixamo"
    m = _random_motion(skel, np.random.default_rng(0))
    out, rep = retarget(m)
    assert rep.scheme == "mixamo"
    assert rep.mapped["LeftForeArm"] == "mixamorig:LeftForeArm"
    assert rep.missing == ["Spine2"] and rep.dropped == []


@pytest.mark.parametrize("scheme", sorted(JOINT_MAPS))
def test_each_scheme_round_trips_limbs(scheme):
    """A motion on a skeleton named after the scheme (same bones) retargets onto the default skeleton
    with every limb exact; chains the scheme lacks (spine segments) are interpolated."""
    skel, rename = _scheme_skeleton(scheme)
    rng = np.random.default_rng(1)
    m = _random_motion(skel, rng)
    out, rep = retarget(m, default_skeleton(1.75))
    assert rep.scheme == scheme
    assert rep.mapped == {t: s for t, s in rename.items()}
    assert sorted(rep.missing) == sorted(set(default_skeleton(1.75).names) - set(rename))
    assert rep.scale == pytest.approx(1.0)
    ps, _ = m.fk()
    pt, _ = out.fk()
    tn = out.skeleton.names
    for limb in ("RightArm", "RightForeArm", "RightHand", "RightHand_End", "LeftHand",
                 "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe_End", "RightToe_End"):
        root = "RightShoulder" if "Right" in limb and ("Arm" in limb or "Hand" in limb) else \
            "LeftShoulder" if "Arm" in limb or "Hand" in limb else "Hips"
        rel_s = ps[:, skel.index(rename[limb])] - ps[:, skel.index(rename[root])]
        rel_t = pt[:, tn.index(limb)] - pt[:, tn.index(root)]
        np.testing.assert_allclose(rel_t, rel_s, atol=1e-9, err_msg=f"{scheme} {limb}")
    # where the scheme lacks spine segments, the target bends its longer chain smoothly instead of
    # at one joint: the neck moves by less than a third of (chain length x chest-vs-pelvis bend)
    _, gs = m.fk()
    neck = "Neck" if "Neck" in rename else "Spine3"     # 3ds Max Biped's Neck carries the collars: Spine3
    err = np.linalg.norm(pt[:, tn.index(neck)] - ps[:, skel.index(rename[neck])], axis=-1)
    bend = cv.quat_angle(gs[:, skel.index(rename["Spine3"])], gs[:, skel.index(rename["Spine"])])
    chain = np.linalg.norm(out.skeleton.offsets[[tn.index(j) for j in ("Spine1", "Spine2", "Spine3")]].sum(0))
    assert np.all(err <= 0.35 * chain * bend + 1e-9)
    if not rep.missing:
        assert err.max() < 1e-9


def test_user_map_files(tmp_path):
    j = tmp_path / "map.json"
    j.write_text('{"Hips": "pelvis",\n "Spine": "torso"}\n')
    assert load_joint_map(j) == {"Hips": "pelvis", "Spine": "torso"}
    t = tmp_path / "map.txt"
    t.write_text("# target source\nHips pelvis\nSpine,  torso   # comment\n\n")
    assert load_joint_map(t) == {"Hips": "pelvis", "Spine": "torso"}
    bad = tmp_path / "bad.txt"
    bad.write_text("Hips pelvis\nSpine\n")
    with pytest.raises(FormatError) as e:
        load_joint_map(bad)
    assert e.value.line == 2
    dup = tmp_path / "dup.txt"
    dup.write_text("Hips a\nSpine b\nHips c\n")
    with pytest.raises(FormatError) as e:
        load_joint_map(dup)
    assert e.value.line == 3
    bj = tmp_path / "bad.json"
    bj.write_text('{"Hips": "pelvis",\n "Spine": 3}\n')
    with pytest.raises(FormatError) as e:
        load_joint_map(bj)
    assert e.value.line == 2
    bj.write_text('{"Hips": "pelvis",\n "Spine" "x"}\n')
    with pytest.raises(FormatError) as e:
        load_joint_map(bj)
    assert e.value.line == 2


def test_user_map_errors_and_unknown_scheme():
    skel, _ = _scheme_skeleton("cmu")
    m = _random_motion(skel, np.random.default_rng(2))
    with pytest.raises(UserError, match="Elbow"):
        retarget(m, default_skeleton(1.75), {"Hips": "Hips", "Elbow": "LeftElbow"})
    with pytest.raises(UserError, match="root"):
        retarget(m, default_skeleton(1.75), {"Hips": "NoSuchJoint"})
    with pytest.raises(UserError, match="scheme"):
        detect_scheme(["a", "b", "c"])
    out, rep = retarget(m, default_skeleton(1.75), {"Hips": "Hips", "LeftUpLeg": "LeftHip", "LeftLeg": "LeftKnee"})
    assert rep.scheme == "user" and "LeftElbow" in rep.dropped and "RightArm" in rep.missing


# ---------------------------------------------------------------------------
# rest-pose correction
# ---------------------------------------------------------------------------
def _other_rest_source(tgt: Skeleton, motion_t: Motion, rng, twist: bool, facing: float = 1.1) -> Motion:
    """The same motion on a source skeleton with another rest pose: bone j's rest frame is
    Q_j (a facing turn, then a random swing of the bone; plus a random twist if asked), so
    G_s = G_t Q_jᵀ and the source offsets are Q_parent · target offsets."""
    Qroot = cv.quat_to_mat(cv.axis_angle_to_quat(Z, np.array(facing)))
    J = tgt.num_joints
    Q = []
    for j in range(J):
        kids = tgt.children(j)
        if len(kids) == 1:
            d = Qroot @ tgt.offsets[kids[0]]
            ds = d + 0.7 * rng.normal(size=3) * np.linalg.norm(d)
            R = cv.quat_to_mat(cv.rotation_between(d, ds)) @ Qroot
            if twist:
                R = R @ cv.quat_to_mat(cv.axis_angle_to_quat(tgt.offsets[kids[0]], np.array(rng.uniform(-3, 3))))
            Q.append(R)
        else:
            Q.append(Qroot)
    Q = np.stack(Q)
    off = np.array([tgt.offsets[0]] + [Q[tgt.parents[j]] @ tgt.offsets[j] for j in range(1, J)])
    src = Skeleton(tgt.names, tgt.parents, off, tgt.end_sites)
    _, G_t = motion_t.fk()
    G_s = cv.mat_to_quat(cv.quat_to_mat(G_t) @ np.swapaxes(Q, -1, -2))
    return Motion(src, motion_t.root_pos, local_from_global(src, G_s), motion_t.fps)


def test_apose_source_in_tpose_gives_identity_target():
    """A source whose rest has the arms down 45° (and faces -Y), posed in a T-pose, retargets to the
    target's T-pose: identity local rotations everywhere but the root (which faces -Y)."""
    tgt = default_skeleton(1.75)
    T = 3
    tpose = Motion(tgt, np.tile([0, 0, 1.0], (T, 1)), np.tile([1.0, 0, 0, 0], (T, tgt.num_joints, 1)), 30.0)
    face = cv.quat_to_mat(cv.axis_angle_to_quat(Z, np.array(-np.pi / 2)))
    # A-pose rest: each arm chain's offsets rotated 45° down about the forward axis (in the source frame)
    J = tgt.num_joints
    Q = np.tile(face, (J, 1, 1))
    for j, n in enumerate(tgt.names):
        if any(n.startswith(f"{s}{seg}") for s in ("Left", "Right") for seg in ("Arm", "ForeArm", "Hand")):
            sgn = 1.0 if n.startswith("Left") else -1.0
            Q[j] = face @ cv.rot_x(-sgn * np.pi / 4)
    off = np.array([tgt.offsets[0]] + [Q[tgt.parents[j]] @ tgt.offsets[j] for j in range(1, J)])
    src_sk = Skeleton(tgt.names, tgt.parents, off, tgt.end_sites)
    assert src_sk.rest_positions()[tgt.index("LeftHand"), 2] < src_sk.rest_positions()[tgt.index("LeftArm"), 2] - 0.2
    _, G_t = tpose.fk()
    G_s = cv.mat_to_quat(face @ cv.quat_to_mat(G_t) @ np.swapaxes(Q, -1, -2))
    src = Motion(src_sk, tpose.root_pos, local_from_global(src_sk, G_s), 30.0)
    # the source's own arm rotations are far from identity (it raises its arms)
    assert cv.quat_angle(src.local_quat[:, tgt.index("LeftArm")]).min() > 0.7
    out, rep = retarget(src, tgt, JOINT_MAPS["totalcapture"])
    ang = cv.quat_angle(out.local_quat[:, 1:])
    assert ang.max() < 1e-9
    np.testing.assert_allclose(cv.quat_to_mat(out.local_quat[:, 0]), np.broadcast_to(face, (T, 3, 3)), atol=1e-9)


@pytest.mark.parametrize("twist", [False, True])
def test_round_trip_through_another_rest_pose(twist):
    """target -> source with other rest (facing + per-bone swings [+ twists]) -> target recovers the
    positions exactly; with swing-only rest differences the rotations too."""
    from totalcap.sim.studio.motions import walking

    tgt = default_skeleton(1.75)
    m = walking(tgt, np.random.default_rng(4), 4.0)
    src = _other_rest_source(tgt, m, np.random.default_rng(5), twist)
    out, rep = retarget(src, tgt, JOINT_MAPS["totalcapture"], twist="rest")
    p0, g0 = m.fk()
    p1, g1 = out.fk()
    np.testing.assert_allclose(p1, p0, atol=1e-9)
    if not twist:
        body = [j for j, n in enumerate(tgt.names) if n not in tgt.end_sites]
        assert cv.quat_angle(g0[:, body], g1[:, body]).max() < 1e-8


def test_twist_from_data_fixes_a_rest_pose_that_is_not_upright():
    """A source whose rest pose lies on its side with randomly twisted bone frames (like Bandai's):
    the automatic twist fix recovers the motion's rotations to a few degrees."""
    from totalcap.sim.studio.motions import walking

    tgt = default_skeleton(1.75)
    m = walking(tgt, np.random.default_rng(6), 5.0)
    rng = np.random.default_rng(7)
    src = _other_rest_source(tgt, m, rng, twist=True, facing=0.4)
    # tip the whole source rest over: rotate its world by 90° about X (rest no longer upright)
    A = cv.rot_x(np.pi / 2)
    qA = cv.mat_to_quat(A)
    lying = Skeleton(src.skeleton.names, src.skeleton.parents, src.skeleton.offsets @ A.T, src.skeleton.end_sites)
    lq = src.local_quat.copy()
    lq[:, 1:] = cv.quat_mul(cv.quat_mul(qA, lq[:, 1:]), cv.quat_conj(qA))
    lq[:, 0] = cv.quat_mul(lq[:, 0], cv.quat_conj(qA))    # the world stays Z up: the root undoes the tip
    src2 = Motion(lying, src.root_pos, lq, src.fps)
    np.testing.assert_allclose(src2.fk()[0], src.fk()[0], atol=1e-9)
    p0, g0 = m.fk()
    out_no, _ = retarget(src2, tgt, JOINT_MAPS["totalcapture"], twist="rest")
    out, _ = retarget(src2, tgt, JOINT_MAPS["totalcapture"])
    np.testing.assert_allclose(out.fk()[0], p0, atol=1e-9)
    body = [j for j, n in enumerate(tgt.names) if n not in tgt.end_sites and len(tgt.children(j)) == 1]
    err_no = np.degrees(cv.quat_angle(out_no.fk()[1][:, body], g0[:, body])).mean(0)
    err = np.degrees(cv.quat_angle(out.fk()[1][:, body], g0[:, body])).mean(0)
    assert err_no.max() > 30          # the rest pose alone gets some twists badly wrong
    assert np.median(err) < 5 and err.max() < 25, err


def test_root_translation_scaled_by_leg_length():
    tgt = default_skeleton(1.75)
    small = default_skeleton(1.40)
    m = _random_motion(small, np.random.default_rng(3))
    out, rep = retarget(m, tgt, JOINT_MAPS["totalcapture"], twist="rest")
    assert rep.scale == pytest.approx(1.75 / 1.40)
    np.testing.assert_allclose(out.root_pos, m.root_pos * 1.75 / 1.40, atol=1e-12)
    assert cv.quat_angle(out.local_quat[:, :21], m.local_quat[:, :21]).max() < 1e-9


# ---------------------------------------------------------------------------
# resampling and grounding
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("fps", [24.0, 30.0, 59.94, 120.0])
def test_resample_exact_on_analytic_motion(fps):
    tgt = default_skeleton(1.75)
    dur = 1.7
    n = int(dur * fps) + 1
    ts = np.arange(n) / fps
    axis = np.array([0.3, -0.5, 0.8])
    w = 2.3  # rad/s, constant angular velocity
    lq = np.tile([1.0, 0, 0, 0], (n, tgt.num_joints, 1))
    lq[:, tgt.index("LeftForeArm")] = cv.axis_angle_to_quat(np.broadcast_to(axis, (n, 3)), w * ts)
    root = np.stack([0.5 * ts ** 3 - ts, 2 * ts ** 2, 1 + 0.1 * ts], -1)   # a cubic: the spline is exact
    m = Motion(tgt, root, lq, fps)
    r = resample(m, 60.0)
    t60 = np.arange(r.num_frames) / 60.0
    assert r.fps == 60.0 and t60[-1] <= ts[-1] + 1e-9 and ts[-1] - t60[-1] < 1 / 60
    want = cv.axis_angle_to_quat(np.broadcast_to(axis, (len(t60), 3)), w * t60)
    # the quaternion spline is exact at the source frames; between them, for this rotation of
    # 2.3 rad/s, within the cubic's interpolation error of sin / cos of the half angle (9e-9 rad at 24 fps)
    assert cv.quat_angle(r.local_quat[:, tgt.index("LeftForeArm")], want).max() < 1e-7
    np.testing.assert_allclose(r.root_pos, np.stack([0.5 * t60 ** 3 - t60, 2 * t60 ** 2, 1 + 0.1 * t60], -1),
                               atol=1e-9)


def test_resample_keeps_angular_acceleration_smooth():
    """A 30 fps joint swinging sinusoidally about a fixed axis, resampled to 60 fps: the 60 Hz
    angular acceleration (second differences, what a simulated gyro / accelerometer sees) follows
    the analytic one within 2 % of its peak. Slerp between source frames would put all of each
    frame's velocity change in every other 60 Hz frame (about twice the peak there, 0 between)."""
    tgt = default_skeleton(1.75)
    fps, A, f = 30.0, 0.8, 1.5                       # rad, Hz
    ts = np.arange(int(2.0 * fps) + 1) / fps
    axis = np.array([0.0, 1.0, 0.0])
    lq = np.tile([1.0, 0, 0, 0], (len(ts), tgt.num_joints, 1))
    j = tgt.index("LeftLeg")
    lq[:, j] = cv.axis_angle_to_quat(np.broadcast_to(axis, (len(ts), 3)), A * np.sin(2 * np.pi * f * ts))
    r = resample(Motion(tgt, np.zeros((len(ts), 3)), lq, fps), 60.0)
    q = r.local_quat[:, j]
    theta = 2 * np.arctan2(q[:, 1:] @ axis, q[:, 0])
    t60 = np.arange(len(q)) / 60.0
    np.testing.assert_allclose(theta, A * np.sin(2 * np.pi * f * t60), atol=5e-4)      # 1e-4 inside
    alpha = (theta[2:] - 2 * theta[1:-1] + theta[:-2]) * 60.0 ** 2
    want = -A * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * t60[1:-1])
    peak = A * (2 * np.pi * f) ** 2
    inner = slice(6, -6)                             # the spline's end conditions
    assert np.abs(alpha - want)[inner].max() < 0.02 * peak


def test_ground_one_shift_keeps_jumps():
    tgt = default_skeleton(1.75)
    T = 300
    t = np.arange(T) / 60.0
    jump = np.where((t > 2) & (t < 2.5), 0.3 * np.sin((t - 2) / 0.5 * np.pi), 0.0)
    root = np.stack([t, 0 * t, tgt.offsets[0, 2] + 0.25 + jump], -1)   # 25 cm too high, with a jump
    m = Motion(tgt, root, np.tile([1.0, 0, 0, 0], (T, tgt.num_joints, 1)), 60.0)
    g = ground(m)
    low = contact_points(g)[..., 2].min(1)
    np.testing.assert_allclose(low[~(jump > 0)], 0.0, atol=1e-12)
    np.testing.assert_allclose(low, jump, atol=1e-12)        # the jump is still 30 cm high
    assert g.meta["ground_shift_m"] == pytest.approx(-0.25)


# ---------------------------------------------------------------------------
# real files
# ---------------------------------------------------------------------------
@pytest.fixture
def real_bvh(shared_data):
    """``read_bvh`` of a file of ``../shared/data/bvh`` by name (the folder absent: skipped)."""
    from totalcap.sim.formats.bvh import read_bvh

    return lambda name: read_bvh(shared_data / "bvh" / name)


def _walk_checks(m: Motion, min_speed=0.8):
    """Feet alternate, arms swing against the legs, knees bend forward, in the frames where the
    root moves faster than min_speed (m/s)."""
    pos, gq = m.fk()
    n = m.skeleton.names
    P = lambda j: pos[:, n.index(j)]                          # noqa: E731
    from scipy.ndimage import gaussian_filter1d

    vel = gaussian_filter1d(np.gradient(P("Hips")[:, :2], axis=0) * m.fps, m.fps * 0.3, axis=0)
    speed = np.linalg.norm(vel, axis=-1)
    # the longest stretch of frames faster than min_speed
    fast = np.concatenate([[0], (speed > min_speed).astype(int), [0]])
    edges = np.flatnonzero(np.diff(fast))
    a, b = max(zip(edges[::2], edges[1::2]), key=lambda e: e[1] - e[0])
    walk = np.zeros(len(speed), bool)
    walk[a:b] = True
    assert walk.sum() > m.fps * 1.2, "no walking found"
    d = vel / np.maximum(speed, 1e-9)[:, None]
    feet = np.sum((P("LeftFoot")[:, :2] - P("RightFoot")[:, :2]) * d, -1)
    hands = np.sum((P("LeftHand")[:, :2] - P("RightHand")[:, :2]) * d, -1)
    fw = feet[walk]
    changes = np.sum(np.diff(np.sign(fw[np.abs(fw) > 0.05])) != 0)
    steps_expected = walk.sum() / m.fps * 1.2                 # >= 1.2 steps per second
    assert changes >= min(steps_expected - 1, 3), (changes, walk.sum())
    # the arms swing against the legs: anti-correlated once slow drifts (a hand held back) are removed
    hp = lambda x: x - gaussian_filter1d(x, m.fps * 0.5)     # noqa: E731
    corr = np.corrcoef(hp(feet)[walk], hp(hands)[walk])[0, 1]
    assert corr < -0.3, corr
    # knees: ahead of the hip-ankle line, along the pelvis's forward axis, when flexed
    fwd = cv.quat_rotate(gq[:, n.index("Hips")], np.array([1.0, 0, 0]))
    for s in ("Left", "Right"):
        h, k, a = P(f"{s}UpLeg"), P(f"{s}Leg"), P(f"{s}Foot")
        u = (a - h) / np.linalg.norm(a - h, axis=-1, keepdims=True)
        off = (k - h) - np.sum((k - h) * u, -1, keepdims=True) * u
        flex = np.linalg.norm(off, axis=-1) > 0.03
        sel = walk & flex
        ahead = np.sum(off * fwd, -1)[sel] > 0
        assert sel.sum() > 10 and ahead.mean() > 0.95, (s, ahead.mean())


def test_real_files_detected(real_bvh):
    for name, scheme in (("cmu_131_01_start_walk_stop.bvh", "cmu"), ("bandai_walk_normal_001.bvh", "bandai"),
                         ("bandai_punch_normal_001.bvh", "bandai"), ("bandai_respond_normal_001.bvh", "bandai")):
        m = real_bvh(name)
        assert detect_scheme(m.skeleton.names) == scheme


@pytest.mark.parametrize("name,missing", [("cmu_131_01_start_walk_stop.bvh", ["Spine2"]),
                                          ("bandai_walk_normal_001.bvh", ["Spine1", "Spine2"])])
def test_real_walking_retargets_to_walking(real_bvh, name, missing):
    src = real_bvh(name)
    m, rep = prepare_motion(src, default_skeleton(1.75))
    assert rep.missing == missing
    assert m.fps == 60.0 and abs(m.duration - src.duration) < 1 / 60
    # grounded: feet on the floor most of the time, rarely below it
    low = contact_points(m)[..., 2].min(1)
    assert abs(np.median(low)) < 0.015 and np.mean(low < -0.02) < 0.05, np.percentile(low, [2, 50, 98])
    _walk_checks(m)
    # the whole body is the right size: head top about 1.75 m when standing
    pos, _ = m.fk()
    head = pos[:, m.skeleton.index("Head_End"), 2]
    assert 1.6 < np.median(head) < 1.85


def test_hinges_undo_a_twist_parked_in_the_upper_arm():
    """An upright source whose upper arms and thighs carry a constant twist that their children undo (same
    positions, as some conversions write): 'hinges' (the default for upright rests) turns it back so
    elbows and knees bend about the target's flexion axes; 'rest' keeps it."""
    from totalcap.sim.studio.motions import walking

    tgt = default_skeleton(1.75)
    m = walking(tgt, np.random.default_rng(8), 6.0)
    lq = m.local_quat.copy()
    for bone, child, tw in (("RightArm", "RightForeArm", 1.2), ("LeftArm", "LeftForeArm", -0.9),
                            ("LeftUpLeg", "LeftLeg", 2.0)):
        k = tgt.offsets[tgt.index(child)]
        q = cv.axis_angle_to_quat(k, np.array(tw))
        lq[:, tgt.index(bone)] = cv.quat_mul(lq[:, tgt.index(bone)], q)
        lq[:, tgt.index(child)] = cv.quat_mul(cv.quat_conj(q), lq[:, tgt.index(child)])
    src = Motion(tgt, m.root_pos, lq, m.fps)
    np.testing.assert_allclose(src.fk()[0], m.fk()[0], atol=1e-9)
    _, g0 = m.fk()
    out, _ = retarget(src, tgt, JOINT_MAPS["totalcapture"])
    kept, _ = retarget(src, tgt, JOINT_MAPS["totalcapture"], twist="rest")
    for bone in ("RightArm", "LeftArm", "LeftUpLeg"):
        j = tgt.index(bone)
        assert np.degrees(cv.quat_angle(out.fk()[1][:, j], g0[:, j])).max() < 1e-9, bone   # measured 1.9e-13
        assert np.degrees(cv.quat_angle(kept.fk()[1][:, j], g0[:, j])).min() > 45, bone
    np.testing.assert_allclose(out.fk()[0], m.fk()[0], atol=1e-9)


def test_feet_flattened_when_the_toe_landmark_differs():
    """A source whose toe joint is another landmark (the ball: shorter, higher) drives the foot bone
    the same way; matching ankle->toe directions would tilt the target's foot by the difference of
    the rest inclines, and the stance flattening removes exactly that."""
    from totalcap.sim.studio.motions import walking

    tgt = default_skeleton(1.75)
    m = walking(tgt, np.random.default_rng(9), 8.0)
    off = tgt.offsets.copy()
    for s in ("Left", "Right"):
        off[tgt.index(f"{s}Toe_End")] = [0.12, 0.0, -0.02]          # ankle -> ball, 9° down instead of 18°
    src = Motion(tgt.with_offsets(off), m.root_pos, m.local_quat, m.fps)
    _, g0 = m.fk()
    tilted, _ = retarget(src, tgt, JOINT_MAPS["totalcapture"], flatten_feet=False)
    flat, rep = retarget(src, tgt, JOINT_MAPS["totalcapture"])
    for s in ("Left", "Right"):
        j = tgt.index(f"{s}Foot")
        err_t = np.degrees(cv.quat_angle(tilted.fk()[1][:, j], g0[:, j]))
        err_f = np.degrees(cv.quat_angle(flat.fk()[1][:, j], g0[:, j]))
        want = np.degrees(np.arctan2(0.06825, 0.21) - np.arctan2(0.02, 0.12))
        np.testing.assert_allclose(err_t, want, atol=1e-9)        # measured 6.4e-14
        assert err_f.max() < 1e-6
        assert flat.meta["retarget"]["foot_pitch_deg"][f"{s}Foot"] == pytest.approx(want, abs=1e-6)



def test_lift_toes_puts_tips_on_the_floor_and_nothing_else():
    from totalcap.sim.studio.motions import walking
    from totalcap.sim.studio.retarget import lift_toes

    tgt = default_skeleton(1.75)
    m = walking(tgt, np.random.default_rng(10), 6.0)
    low = Motion(tgt, m.root_pos - [0, 0, 0.02], m.local_quat, m.fps)   # toes 2 cm into the floor in stance
    out = lift_toes(low)
    toes = [tgt.index("LeftToe_End"), tgt.index("RightToe_End")]
    p0, _ = low.fk()
    p1, _ = out.fk()
    assert p0[:, toes, 2].min() < -0.019
    np.testing.assert_allclose(p1[:, toes, 2].min(), 0.0, atol=1e-7)
    assert p1[:, toes, 2].min() > -1e-7
    others = [j for j in range(tgt.num_joints) if j not in toes]
    np.testing.assert_allclose(p1[:, others], p0[:, others], atol=1e-12)   # only the feet turn
    above = np.all(p0[:, toes, 2] >= 0, axis=1)
    np.testing.assert_allclose(p1[above], p0[above], atol=1e-12)


# ---------------------------------------------------------------------------
# the humanoid's soles: grounding and toe lifting
# ---------------------------------------------------------------------------
def _foot_geom_low(hum, m):
    """(T, 2) lowest world z of the humanoid's LeftFoot / RightFoot meshes (MuJoCo, kinematic playback)."""
    from totalcap.sim.studio.playback import geom_lowest_z, iter_playback

    gids = [next(g for g in hum.body_geom_ids if hum.model.geom_bodyid[g] == hum.body_ids[f])
            for f in ("LeftFoot", "RightFoot")]
    return np.array([geom_lowest_z(hum.model, d, gids) for _, d in iter_playback(hum, m)])


@pytest.mark.parametrize("height", [1.75, 1.55])
def test_contact_points_are_the_humanoid_soles(height):
    """The grounding's contact points are the humanoid's actual lowest foot geometry: per frame and foot,
    their lowest point is MuJoCo's lowest point of the foot mesh (heel behind the ankle included; float32
    vertices there), and a
    grounded walk keeps those meshes out of the floor in its stances (heel strikes included)."""
    from totalcap.sim.studio.humanoid import BodyShape, compile_humanoid
    from totalcap.sim.studio.motions import walking

    hum = compile_humanoid(BodyShape(height=height), floor=True)
    sk = hum.skeleton
    m = walking(sk, np.random.default_rng(11), 3.0)
    # heel strikes: the feet turned toe-up by 20° in a quarter of the frames
    lq = m.local_quat.copy()
    T = m.num_frames
    up = (np.arange(T) // 10) % 4 == 0
    for f in ("LeftFoot", "RightFoot"):
        j = sk.index(f)
        lq[up, j] = cv.quat_mul(lq[up, j], cv.axis_angle_to_quat(np.tile([0.0, 1.0, 0.0], (up.sum(), 1)),
                                                                  np.full(up.sum(), -0.35)))
    m = Motion(sk, m.root_pos + [0, 0, 0.1], lq, m.fps)
    g = ground(m)
    cp = contact_points(g)[..., 2]
    k = cp.shape[1] // 2
    mesh = _foot_geom_low(hum, g)
    np.testing.assert_allclose(np.stack([cp[:, :k].min(1), cp[:, k:].min(1)], 1), mesh, atol=1e-6)  # float32 mesh
    low = mesh.min(1)
    assert np.percentile(low, 20) > -1e-6 and low.min() > -0.01, np.percentile(low, [0, 5, 20, 50])
    # a heel point under the ankle (at the ankle height below it) misses the toe-up heel behind it
    ankle = g.fk()[0][:, [sk.index("LeftFoot"), sk.index("RightFoot")], 2]
    under = ankle + sk.offsets[[sk.index("LeftToe_End"), sk.index("RightToe_End")], 2]
    assert np.min(under[up] - mesh[up]) > 0.005 * height / 1.75, np.min(under[up] - mesh[up])


def test_lift_toes_clearance_follows_the_source_toes():
    """With a clearance the front of each foot is lifted to it (as high as a flat foot allows at most);
    frames already above it are untouched."""
    from totalcap.sim.studio.humanoid import BodyShape, compile_humanoid
    from totalcap.sim.studio.motions import walking
    from totalcap.sim.studio.retarget import foot_sole, lift_toes

    sk = compile_humanoid(BodyShape(), floor=True).skeleton
    m = walking(sk, np.random.default_rng(12), 4.0)
    m = Motion(sk, m.root_pos - [0, 0, 0.03], m.local_quat, m.fps)       # feet 3 cm into the floor
    T = m.num_frames
    clear = np.stack([0.02 * (1 + np.sin(np.arange(T) / 9.0)), np.full(T, 0.01)], 1)
    out = lift_toes(m, clearance=clear)
    p0, g0 = m.fk()
    p1, g1 = out.fk()
    for side, f in enumerate(("LeftFoot", "RightFoot")):
        j = sk.index(f)
        front = np.vstack([sk.offsets[sk.index(f[:-4] + "Toe_End")],
                           [v for v in foot_sole(sk, f) if v[0] > 0]])
        z0 = p0[:, j, 2] + cv.quat_rotate(g0[:, j, None], front[None])[..., 2].min(1)
        z1 = p1[:, j, 2] + cv.quat_rotate(g1[:, j, None], front[None])[..., 2].min(1)
        want = np.maximum(0.0, np.minimum(clear[:, side], p0[:, j, 2] + front[:, 2].min()))
        lifted = z0 < want
        assert lifted.sum() > 10
        np.testing.assert_allclose(z1[lifted], want[lifted], atol=1e-7)
        np.testing.assert_allclose(z1[~lifted], z0[~lifted], atol=1e-12)
    others = [j for j, n in enumerate(sk.names) if "Foot" not in n and "Toe" not in n]
    np.testing.assert_allclose(p1[:, others], p0[:, others], atol=1e-12)


@pytest.mark.parametrize("name", ["cmu_131_01_start_walk_stop.bvh", "bandai_walk_normal_001.bvh"])
def test_real_walking_moves_at_walking_speed_without_toe_drag(real_bvh, name):
    """The root walks at a walking speed, and the toes do not graze the floor through the swing (the
    toes lifted to the bare floor in swing slid 0.65 m per 'contact' on the Bandai walk)."""
    from scipy.ndimage import gaussian_filter1d
    from totalcap.sim.studio.playback import foot_skate

    src = real_bvh(name)
    m, rep = prepare_motion(src, default_skeleton(1.75))
    v = gaussian_filter1d(np.gradient(m.root_pos[:, :2], axis=0) * m.fps, m.fps * 0.3, axis=0)
    fast = np.percentile(np.linalg.norm(v, axis=1), 90)
    assert 1.0 < fast < 1.6, fast
    pos, _ = m.fk()
    toes = pos[:, [m.skeleton.index("LeftToe_End"), m.skeleton.index("RightToe_End")]]
    assert 0.0 < foot_skate(toes, m.fps) < 60.0
