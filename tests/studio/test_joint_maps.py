"""Joint maps of the common exporters (totalcap.sim.studio.joint_maps): each exporter's naming is
detected, and a BVH file in it retargets to the same pose as the TotalCapture-named original.

The fixtures are written by the tests: the default (TotalCapture) skeleton, restricted to the
joints an exporter has, renamed to its names, with the extra joints it writes (props, fingers,
twist bones: leaves; CMU's hip joints: a bone split in two; Unreal's ``spine_03``/``neck_02``,
Perception Neuron's and Vicon's ``Neck1``: a spine or neck bone split in two, the extra joint
carrying part of the bone's rotation, its twist). The oracle is the original written with
TotalCapture names and retargeted with the TotalCapture map: the exporter's file describes
the same pose (a twist about a bone's own axis moves nothing below it), so it must retarget
to the same joint positions and, with the extra joints composed, the same rotations.
"""

from dataclasses import dataclass

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import UserError
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.core.topology import default_skeleton
from totalcap.sim.formats.bvh import read_bvh, write_bvh
from totalcap.sim.studio.joint_maps import (JOINT_MAPS, NameLookup, detect_scheme, match_scheme, normalise_name,
                                            score_schemes)
from totalcap.sim.studio.retarget import retarget

# Measured on these fixtures (BVH written with 10 significant digits, seeds 0, 3, 5): position
# differences up to 1.5e-10 m and rotation differences up to 3.3e-10 rad between an exporter's file
# and the original (Unreal, its extra joints composed); twice that here. Without the composition
# the Unreal file's Spine1 and Neck rotations are off by the extra joints' twist, up to 0.6 rad.
POS_TOL_M = 3e-10
ROT_TOL_RAD = 7e-10

# name prefix/namespace an exporter writes before every joint
PREFIX = {"mixamo": "mixamorig:", "vicon": "Subject01:", "optitrack": "Skeleton1_", "biped": "Bip01 "}

# extra joints: ("leaf", TC parent, name) | ("split", TC child, name): a joint halfway up the bone
# that ends at the child; a split under a spine/neck joint with one child carries that joint's twist
EXTRAS = {
    "cmu": [("split", "LeftUpLeg", "LHipJoint"), ("split", "RightUpLeg", "RHipJoint"),
            ("split", "Neck", "lowerneck"), ("split", "LeftHand_End", "lhand"), ("leaf", "LeftHand", "LThumb"),
            ("split", "RightHand_End", "rhand")],
    "cmu_asf": [("split", "LeftUpLeg", "lhipjoint"), ("split", "RightUpLeg", "rhipjoint"),
                ("split", "Head", "upperneck"), ("leaf", "LeftHand", "lthumb")],
    "xsens_mvn": [("leaf", "RightHand", "Prop1"), ("leaf", "LeftHand", "Prop2")],
    "mixamo": [("leaf", "LeftHand", "LeftHandThumb1"), ("leaf", "RightHand", "RightHandThumb1")],
    "rokoko": [("leaf", "LeftHand", "LeftFinger1Metacarpal")],
    "perception_neuron": [("split", "Head", "Neck1"), ("leaf", "RightHand", "RightHandThumb1"),
                          ("leaf", "RightHand", "RightInHandIndex")],
    "vicon": [("split", "Head", "Neck1"), ("leaf", "LeftHand", "LeftHandIndex1")],
    "unreal": [("split", "Spine2", "spine_03"), ("split", "Head", "neck_02"),
               ("leaf", "LeftArm", "upperarm_twist_01_l"), ("leaf", "RightLeg", "calf_twist_01_r")],
    "biped": [("leaf", "LeftHand", "L Finger0")],
    "sfu": [("leaf", "LeftHand", "LeftHandThumb"), ("leaf", "RightHand", "RightHandThumb")],
}
_TWIST_PARENTS = ("Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head")


def _first(spec: str) -> str:
    return spec.split("|")[0]


@dataclass
class _Fixture:
    orig: Motion          # TotalCapture names, the joints the exporter has
    exp: Motion           # the exporter's names and extra joints, the same pose
    composed: set         # extra joints on a chain
    leaves: set           # extra leaf joints


def _twist(axis: np.ndarray, rng, T: int) -> np.ndarray:
    return cv.axis_angle_to_quat(np.broadcast_to(axis / np.linalg.norm(axis), (T, 3)), rng.uniform(-0.6, 0.6, T))


def _original(S: Skeleton, twisted_children: list[str], rng, T: int):
    """``(motion, A, {joint: twist})``: random local rotations ``A · T`` on ``S``, ``T`` a twist about
    the bone to the joint's only child for the parents of ``twisted_children``, else identity."""
    A = cv.rotvec_to_quat(0.35 * rng.normal(size=(T, S.num_joints, 3)))
    A[:, [S.index(e) for e in S.end_sites]] = [1.0, 0, 0, 0]
    tw = {S.names[S.parents[S.index(c)]]: _twist(S.offsets[S.index(c)], rng, T) for c in twisted_children}
    lq = A.copy()
    for n, q in tw.items():
        lq[:, S.index(n)] = cv.quat_mul(A[:, S.index(n)], q)
    root = np.array([0.0, 0.0, 1.0]) + 0.2 * rng.normal(size=(T, 3))
    return Motion(S, root, lq, 30.0), A, tw


def _fixture(scheme: str, seed: int = 0, T: int = 10) -> _Fixture:
    """The original on the default skeleton's joints that ``scheme`` maps, and the exporter's version."""
    rng = np.random.default_rng(seed)
    jmap = JOINT_MAPS[scheme]
    S = default_skeleton(1.75).subset([n for n in default_skeleton(1.75).names if n in jmap])
    kids = {n: [S.names[c] for c in S.children(S.index(n))] for n in S.names}
    extras = EXTRAS.get(scheme, [])
    split_above = {child: name for kind, child, name in extras if kind == "split"}
    twist_split = {S.names[S.parents[S.index(c)]]: n for c, n in split_above.items()
                   if S.names[S.parents[S.index(c)]] in _TWIST_PARENTS and len(kids[S.names[S.parents[S.index(c)]]]) == 1}
    orig, A, tw = _original(S, [kids[n][0] for n in twist_split], rng, T)
    lq, root = orig.local_quat, orig.root_pos

    prefix = PREFIX.get(scheme, "")
    names, parents, offsets, ends, rots = [], [], [], [], []
    leaves, composed = set(), set()

    def add(name, parent, offset, rot, end=False):
        names.append(name)
        parents.append(parent)
        offsets.append(np.asarray(offset, float))
        rots.append(rot)
        if end:
            ends.append(name)
        return len(names) - 1

    def emit(n, parent):
        j = S.index(n)
        off = S.offsets[j]
        if n in split_above:
            x = split_above[n]
            pn = S.names[S.parents[j]]
            rot = tw[pn] if twist_split.get(pn) == x else np.tile([1.0, 0, 0, 0], (T, 1))
            parent = add(prefix + x, parent, 0.5 * off, rot)
            composed.add(prefix + x)
            off = 0.5 * off
        spec = _first(jmap[n])
        if n in S.end_sites and spec.endswith(".end"):
            add(f"{prefix}{spec[:-4]}_End", parent, off, np.tile([1.0, 0, 0, 0], (T, 1)), end=True)
            return
        rot = A[:, j] if n in twist_split else lq[:, j]
        if n in S.end_sites:          # the exporter writes a real joint there, with its own end site
            rot = cv.rotvec_to_quat(0.3 * rng.normal(size=(T, 3)))
        me = add(prefix + spec, parent, off, rot)
        if n in S.end_sites:
            add(f"{prefix}{spec}_End", me, 0.02 * off / np.linalg.norm(off), np.tile([1.0, 0, 0, 0], (T, 1)), True)
        for c in kids[n]:
            emit(c, me)
        for kind, par, leaf in extras:
            if kind == "leaf" and par == n:
                lj = add(prefix + leaf, me, [0.03, 0.0, -0.02], cv.rotvec_to_quat(0.5 * rng.normal(size=(T, 3))))
                add(f"{prefix}{leaf}_End", lj, [0.0, 0.0, -0.03], np.tile([1.0, 0, 0, 0], (T, 1)), True)
                leaves.add(prefix + leaf)

    emit(S.names[0], -1)
    E = Skeleton(tuple(names), np.array(parents), np.array(offsets), frozenset(ends))
    exp = Motion(E, root, np.stack(rots, 1), 30.0)
    return _Fixture(orig, exp, composed, leaves)


def _through_bvh(m: Motion, path) -> Motion:
    write_bvh(path, m, up="y", unit_m=0.01, rotation_order="ZXY")
    return read_bvh(path, unit_m=0.01, up="y")


@pytest.mark.parametrize("scheme", sorted(JOINT_MAPS))
def test_exporter_file_detected_and_retargets_like_the_original(scheme, tmp_path):
    fx = _fixture(scheme)
    orig = _through_bvh(fx.orig, tmp_path / "orig.bvh")
    exp = _through_bvh(fx.exp, tmp_path / f"{scheme}.bvh")
    assert detect_scheme(exp.skeleton) == scheme
    m = match_scheme(exp.skeleton)
    assert m.usable and m.score == pytest.approx(1.0) and m.runner_up != scheme
    tgt = default_skeleton(1.75)
    ro, rep_o = retarget(orig, tgt, JOINT_MAPS["totalcapture"])
    re_, rep = retarget(exp, tgt)
    assert rep.scheme == scheme
    assert rep.missing == rep_o.missing
    assert set(rep.composed) == fx.composed
    assert set(rep.dropped) == fx.leaves
    po, go = ro.fk()
    pe, ge = re_.fk()
    assert np.abs(pe - po).max() < POS_TOL_M
    assert cv.quat_angle(ge, go).max() < ROT_TOL_RAD


def test_extra_spine_and_neck_joints_are_composed(tmp_path):
    """Unreal's spine_03 and neck_02 carry the twist of the bone they split: composed into the
    target's Spine1 and Neck, the rotations are the original's; the twist is not lost."""
    fx = _fixture("unreal", seed=3)
    exp = _through_bvh(fx.exp, tmp_path / "ue5.bvh")
    orig = _through_bvh(fx.orig, tmp_path / "orig.bvh")
    tgt = default_skeleton(1.75)
    ro, _ = retarget(orig, tgt, JOINT_MAPS["totalcapture"])
    re_, rep = retarget(exp, tgt)
    assert rep.composed["spine_03"] == "Spine1" and rep.composed["neck_02"] == "Neck"
    _, go = ro.fk()
    _, ge = re_.fk()
    for j in ("Spine1", "Neck", "Spine3", "Head"):
        k = tgt.index(j)
        assert cv.quat_angle(ge[:, k], go[:, k]).max() < ROT_TOL_RAD, j
    # the twist the extra joints carry is real: the mapped joint's own rotation differs from it
    src_sk = exp.skeleton
    _, gs = exp.fk()
    tw = cv.quat_angle(gs[:, src_sk.index("spine_02")], gs[:, src_sk.index("spine_03")])
    assert tw.max() > 0.2


def test_mvn_spine_bend_over_chest_to_chest4(tmp_path):
    """An Xsens MVN file whose spine bend is spread over Chest..Chest4 is read as MVN (not CMU),
    Chest3/Chest4 are mapped, not dropped, and the upper body is the original's."""
    fx = _fixture("xsens_mvn", seed=5)
    exp = _through_bvh(fx.exp, tmp_path / "mvn.bvh")
    rows = score_schemes(exp.skeleton)
    assert rows[0][0] == "xsens_mvn" and rows[1][1] < rows[0][1]
    tgt = default_skeleton(1.75)
    re_, rep = retarget(exp, tgt)
    assert rep.mapped["Spine2"] == "Chest3" and rep.mapped["Spine3"] == "Chest4"
    assert "Chest3" not in rep.dropped and "Chest4" not in rep.dropped
    ro, _ = retarget(_through_bvh(fx.orig, tmp_path / "o.bvh"), tgt, JOINT_MAPS["totalcapture"])
    upper = [tgt.index(j) for j in ("Neck", "Head", "LeftHand", "RightHand", "LeftForeArm", "RightForeArm")]
    assert np.abs(re_.fk()[0][:, upper] - ro.fk()[0][:, upper]).max() < POS_TOL_M


def test_cmu_and_mvn_are_told_apart():
    cmu = ["Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RHipJoint", "RightHip", "RightKnee",
           "RightAnkle", "RightToe", "lowerback", "Chest", "Chest2", "lowerneck", "Neck", "Head", "LeftCollar",
           "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers", "RightCollar", "RightShoulder",
           "RightElbow", "RightWrist", "rhand", "RFingers"]
    mvn = ["Hips", "Chest", "Chest2", "Chest3", "Chest4", "Neck", "Head", "RightCollar", "RightShoulder", "RightElbow",
           "RightWrist", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "RightHip", "RightKnee",
           "RightAnkle", "RightToe", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "Prop1"]
    assert detect_scheme(cmu) == "cmu"
    assert detect_scheme(mvn) == "xsens_mvn"
    assert match_scheme(mvn).runner_up == "cmu"


@pytest.mark.parametrize("names,scheme", [
    (["mixamorig1:Hips", "mixamorig1:Spine", "mixamorig1:Spine1", "mixamorig1:Spine2", "mixamorig1:Neck",
      "mixamorig1:Head", "mixamorig1:LeftShoulder", "mixamorig1:LeftArm", "mixamorig1:LeftForeArm",
      "mixamorig1:LeftHand", "mixamorig1:RightShoulder", "mixamorig1:RightArm", "mixamorig1:RightForeArm",
      "mixamorig1:RightHand", "mixamorig1:LeftUpLeg", "mixamorig1:LeftLeg", "mixamorig1:LeftFoot",
      "mixamorig1:LeftToeBase", "mixamorig1:RightUpLeg", "mixamorig1:RightLeg", "mixamorig1:RightFoot",
      "mixamorig1:RightToeBase"], "mixamo"),
    (["PELVIS", "SPINE_01", "Spine_02", "spine_03", "NECK_01", "HEAD", "Clavicle_L", "UpperArm_L", "LowerArm_L",
      "Hand_L", "Clavicle_R", "UpperArm_R", "LowerArm_R", "Hand_R", "Thigh_L", "Calf_L", "Foot_L", "Ball_L",
      "Thigh_R", "Calf_R", "Foot_R", "Ball_R"], "unreal"),
])
def test_case_prefix_and_separator_tolerance(names, scheme):
    assert detect_scheme(names) == scheme


def test_name_lookup_tiers():
    sk = Skeleton(("Bip01", "Bip01 Pelvis", "Bip01 L Thigh", "Bip01 Spine"), np.array([-1, 0, 1, 1]),
                  np.zeros((4, 3)))
    look = NameLookup(sk)
    assert look.find("Pelvis") == 1 and look.find("L Thigh") == 2 and look.find("bip01_spine") == 3
    assert look.find("Nope|L Thigh") == 2 and look.find("Nope") is None
    assert normalise_name("ns:Left_Up-Leg.x") == "leftuplegx"


def test_unusable_names_give_a_reason():
    m = match_scheme(["a", "b", "b_End"])
    assert not m.usable and "cannot tell the joint naming scheme" in m.reason
    assert m.unmapped == ["a", "b", "b_End"] or m.unmapped == ["a", "b"]
    with pytest.raises(UserError, match="scheme"):
        detect_scheme(["a", "b"])
