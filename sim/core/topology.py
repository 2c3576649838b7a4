"""The TotalCapture topology: the 21 Vicon joints, the 13 Xsens sensors, the split.

Everything here is named, never indexed by magic numbers elsewhere: use
``TC_JOINTS.index("LeftFoot")`` or the dictionaries below.

The default body skeleton (:func:`default_skeleton`) is the 21 Vicon joints plus
five end sites (head top, hand tips, toe tips) that the humanoid builder needs to
size the head, hands and feet. Its rest pose is a T-pose in the project frame
(Z up, facing +X, left = +Y), metres.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core.skeleton import Skeleton

TC_JOINTS: tuple[str, ...] = (
    "Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightUpLeg", "RightLeg", "RightFoot",
    "LeftUpLeg", "LeftLeg", "LeftFoot",
)
"""The 21 Vicon joints in the order of ``gt_skel_gbl_pos.txt``."""

TC_PARENTS: dict[str, str | None] = {
    "Hips": None, "Spine": "Hips", "Spine1": "Spine", "Spine2": "Spine1", "Spine3": "Spine2",
    "Neck": "Spine3", "Head": "Neck",
    "RightShoulder": "Spine3", "RightArm": "RightShoulder", "RightForeArm": "RightArm",
    "RightHand": "RightForeArm",
    "LeftShoulder": "Spine3", "LeftArm": "LeftShoulder", "LeftForeArm": "LeftArm", "LeftHand": "LeftForeArm",
    "RightUpLeg": "Hips", "RightLeg": "RightUpLeg", "RightFoot": "RightLeg",
    "LeftUpLeg": "Hips", "LeftLeg": "LeftUpLeg", "LeftFoot": "LeftLeg",
}

TC_JOINTS16: tuple[str, ...] = (
    "Hips", "RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot",
    "Spine", "Neck", "Head", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
)
"""The 16-joint subset used by later papers for MPJPE."""

TC_SENSORS: tuple[str, ...] = (
    "Head", "Sternum", "Pelvis", "L_UpArm", "R_UpArm", "L_LowArm", "R_LowArm",
    "L_UpLeg", "R_UpLeg", "L_LowLeg", "R_LowLeg", "L_Foot", "R_Foot",
)
"""The 13 Xsens sensors in the order of the ``.sensors`` files."""

SENSOR_BONE: dict[str, str] = {
    "Head": "Head", "Sternum": "Spine3", "Pelvis": "Hips",
    "L_UpArm": "LeftArm", "R_UpArm": "RightArm", "L_LowArm": "LeftForeArm", "R_LowArm": "RightForeArm",
    "L_UpLeg": "LeftUpLeg", "R_UpLeg": "RightUpLeg", "L_LowLeg": "LeftLeg", "R_LowLeg": "RightLeg",
    "L_Foot": "LeftFoot", "R_Foot": "RightFoot",
}
"""Sensor -> the Vicon bone (joint) it is strapped to (FORMATS.md)."""

END_SITES: dict[str, str] = {
    "Head_End": "Head", "RightHand_End": "RightHand", "LeftHand_End": "LeftHand",
    "RightToe_End": "RightFoot", "LeftToe_End": "LeftFoot",
}
"""End sites of the default body skeleton -> their parent joint."""

SEQUENCES: tuple[str, ...] = tuple(f"{k}{i}" for k in ("rom", "walking", "freestyle", "acting") for i in (1, 2, 3))
TRAIN_SEQUENCES: tuple[str, ...] = ("rom1", "rom2", "rom3", "walking1", "walking3", "freestyle1", "freestyle2",
                                    "acting1", "acting2")
TEST_SEQUENCES: tuple[str, ...] = ("walking2", "freestyle3", "acting3")
SEEN_SUBJECTS: tuple[str, ...] = ("S1", "S2", "S3")
UNSEEN_SUBJECTS: tuple[str, ...] = ("S4", "S5")
SEQUENCE_TYPE_SHORT = {"walking": "W", "freestyle": "FS", "acting": "A", "rom": "ROM"}


# Segment proportions as fractions of standing height, after Drillis & Contini
# (1966) as tabulated in Winter, "Biomechanics and Motor Control of Human
# Movement" (4th ed., 2009), Fig. 4.1. A subject's BodyShape may scale them.
DEFAULT_PROPORTIONS: dict[str, float] = {
    "ankle_height": 0.039,      # floor -> ankle joint
    "shank": 0.246,             # knee -> ankle (0.285 - 0.039)
    "thigh": 0.245,             # hip joint -> knee (0.530 - 0.285)
    "hip_half_width": 0.052,    # pelvis centre -> hip joint, lateral
    "hip_drop": 0.030,          # Hips joint above the hip joints
    "spine": (0.040, 0.060, 0.060, 0.060),  # Hips->Spine, Spine->Spine1, ->Spine2, ->Spine3
    "neck": 0.050,              # Spine3 -> Neck
    "head": 0.070,              # Neck -> Head (skull base)
    "head_top": 0.100,          # Head -> top of head
    "clavicle_up": 0.035,       # Spine3 -> shoulder (clavicle base), up
    "clavicle_side": 0.020,     # Spine3 -> shoulder, lateral
    "shoulder_half_width": 0.110,  # clavicle base -> glenohumeral joint (biacromial 0.259 H)
    "upper_arm": 0.186,
    "forearm": 0.146,
    "hand": 0.108,
    "foot_forward": 0.120,      # ankle -> toe tip, forward
}


def default_skeleton(height: float = 1.75, proportions: dict | None = None) -> Skeleton:
    """The 21-joint TotalCapture body (plus five end sites) for a subject of ``height`` metres.

    The rest pose is a T-pose, Z up, facing +X, arms along ±Y, feet on z = 0 at the
    ankle height (the toe end sites lie on the floor). ``proportions`` overrides
    entries of :data:`DEFAULT_PROPORTIONS` (fractions of height).
    """
    P = dict(DEFAULT_PROPORTIONS)
    if proportions:
        unknown = set(proportions) - set(P)
        if unknown:
            raise KeyError(f"unknown proportions: {sorted(unknown)}")
        P.update(proportions)
    H = float(height)
    hip_z = (P["ankle_height"] + P["shank"] + P["thigh"]) * H
    sp = [s * H for s in P["spine"]]
    off = {
        "Hips": (0.0, 0.0, hip_z + P["hip_drop"] * H),
        "Spine": (0.0, 0.0, sp[0]), "Spine1": (0.0, 0.0, sp[1]), "Spine2": (0.0, 0.0, sp[2]),
        "Spine3": (0.0, 0.0, sp[3]),
        "Neck": (0.0, 0.0, P["neck"] * H), "Head": (0.0, 0.0, P["head"] * H),
        "Head_End": (0.0, 0.0, P["head_top"] * H),
    }
    for side, s in (("Right", -1.0), ("Left", 1.0)):
        off[f"{side}Shoulder"] = (0.0, s * P["clavicle_side"] * H, P["clavicle_up"] * H)
        off[f"{side}Arm"] = (0.0, s * P["shoulder_half_width"] * H, 0.0)
        off[f"{side}ForeArm"] = (0.0, s * P["upper_arm"] * H, 0.0)
        off[f"{side}Hand"] = (0.0, s * P["forearm"] * H, 0.0)
        off[f"{side}Hand_End"] = (0.0, s * P["hand"] * H, 0.0)
        off[f"{side}UpLeg"] = (0.0, s * P["hip_half_width"] * H, -P["hip_drop"] * H)
        off[f"{side}Leg"] = (0.0, 0.0, -P["thigh"] * H)
        off[f"{side}Foot"] = (0.0, 0.0, -P["shank"] * H)
        off[f"{side}Toe_End"] = (P["foot_forward"] * H, 0.0, -P["ankle_height"] * H)
    parents_by_name = dict(TC_PARENTS)
    parents_by_name.update(END_SITES)
    names = list(TC_JOINTS)
    # put each end site right after its parent's subtree position: append at the end (parents first holds)
    names += list(END_SITES)
    parents = [-1 if parents_by_name[n] is None else names.index(parents_by_name[n]) for n in names]
    return Skeleton(tuple(names), np.array(parents), np.array([off[n] for n in names]), frozenset(END_SITES))


def tc_skeleton(height: float = 1.75, proportions: dict | None = None) -> Skeleton:
    """Only the 21 Vicon joints of :func:`default_skeleton` (the ground-truth skeleton)."""
    return default_skeleton(height, proportions).subset(list(TC_JOINTS))
