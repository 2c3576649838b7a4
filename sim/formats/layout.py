"""Every file name of the TotalCapture dataset layout, built and parsed here only.

The layout (FORMATS.md; what ``totalcap generate`` writes and the readers find)::

    ROOT/manifest.json                       the generator's record (config, shards, sha256)
    ROOT/calibration.cal                     the cameras
    ROOT/S1/acting1/gt_skel_gbl_pos.txt      ground-truth positions
    ROOT/S1/acting1/gt_skel_gbl_ori.txt      ground-truth orientations
    ROOT/S1/acting1/acting1_Xsens_AuxFields.sensors, s1_acting1_Xsens.sensors
    ROOT/S1/acting1/s1_acting1_calib_imu_ref.txt, s1_acting1_calib_imu_bone.txt
    ROOT/S1/acting1/acting1_ZXY_Yup.bvh      the played motion on the subject's skeleton
    ROOT/S1/acting1/TC_S1_acting1_cam1_matte.mkv ...  one matte video per camera
    ROOT/S1/acting1/shard.json               the generator's record of this sequence
    ROOT/S1/acting1/calibration.cal          this sequence's own cameras (a studio per sequence:
                                             ``generate --rig random``), preferred over the root one

Subjects are ``S<n>``; sequences lower-case letters then digits (``acting1``); cameras
``cam<k>``. Real downloads use other folders and case (:func:`classify` knows them).
"""
from __future__ import annotations

import re

MANIFEST = "manifest.json"
CALIBRATION = "calibration.cal"
SHARD_RECORD = "shard.json"
GT_POS = "gt_skel_gbl_pos.txt"
GT_ORI = "gt_skel_gbl_ori.txt"
CAPTURE_BVH = "skeleton.bvh"
CAPTURE_NPZ = "joints.npz"
CAPTURE_CSV = "joints.csv"
CAPTURE_SUMMARY = "summary.json"
"""``totalcap capture`` writes OUT/S1/acting1/<row>/{gt_skel_gbl_pos.txt, gt_skel_gbl_ori.txt, skeleton.bvh,
joints.npz, joints.csv} and OUT/S1/acting1/summary.json."""

SEQ_PATTERN = r"[a-z]+\d+"
"""A sequence name: lower-case letters then digits."""


def shard_files(subject: str, seq: str) -> dict[str, str]:
    """File names of one subject × sequence folder (relative to it), by kind
    (``gt_pos gt_ori sensors_aux sensors_xsens calib_ref calib_bone bvh``)."""
    n = subject[1:]
    return {
        "gt_pos": GT_POS, "gt_ori": GT_ORI,
        "sensors_aux": f"{seq}_Xsens_AuxFields.sensors", "sensors_xsens": f"s{n}_{seq}_Xsens.sensors",
        "calib_ref": f"s{n}_{seq}_calib_imu_ref.txt", "calib_bone": f"s{n}_{seq}_calib_imu_bone.txt",
        "bvh": f"{seq}_ZXY_Yup.bvh",
    }


def sensors_aux_name(seq: str) -> str:
    """``<seq>_Xsens_AuxFields.sensors`` (13 values per sensor)."""
    return f"{seq}_Xsens_AuxFields.sensors"


def matte_name(subject: str, seq: str, cam: int | str) -> str:
    """``TC_<subject>_<seq>_cam<k>_matte.mkv``; ``cam`` is ``k`` or ``'cam<k>'``."""
    k = cam[3:] if isinstance(cam, str) and cam.lower().startswith("cam") else cam
    return f"TC_{subject}_{seq}_cam{k}_matte.mkv"


def capture_video_name(cam: str) -> str:
    """``skeleton_<cam>.mp4``: ``totalcap capture --video CAM``'s video, in OUT/S<n>/<seq>/."""
    return f"skeleton_{cam}.mp4"


def simulated_sensors_name(seq: str) -> str:
    """``<seq>_Xsens_AuxFields_simulated.sensors.sim``: a replay's simulated IMU stream (the
    ``.sensors`` format, named so that no reader takes it for the recording's real stream)."""
    return f"{seq}_Xsens_AuxFields_simulated.sensors.sim"


def import_record_name(seq: str) -> str:
    """``<seq>_import_xsens.json``: what ``totalcap import-xsens`` did."""
    return f"{seq}_import_xsens.json"


_FILE_PATTERNS: list[tuple[str, re.Pattern]] = [
    ("gt_pos", re.compile(r"^gt_skel_gbl_pos\.txt$")),
    ("gt_ori", re.compile(r"^gt_skel_gbl_ori\.txt$")),
    ("calib", re.compile(rf"^(?:s(?P<subj>\d+)_)?(?:(?P<seq>{SEQ_PATTERN})_)?calib_imu_(?P<which>ref|bone)\.txt$")),
    ("sensors", re.compile(rf"^(?:s(?P<subj>\d+)_)?(?P<seq>{SEQ_PATTERN})_xsens(?P<rest>.*)\.sensors$")),
    ("sensors_other", re.compile(r"^.*\.sensors$")),
    ("matte", re.compile(rf"^tc_s(?P<subj>\d+)_(?P<seq>{SEQ_PATTERN})_cam(?P<cam>\d+)_matte\.(?:mkv|avi|mp4)$")),
    ("video", re.compile(rf"^tc_s(?P<subj>\d+)_(?P<seq>{SEQ_PATTERN})_cam(?P<cam>\d+)\.(?:mp4|mkv|avi)$")),
    ("bvh", re.compile(rf"^(?P<seq>{SEQ_PATTERN})_.*\.bvh$")),
    ("bvh_other", re.compile(r"^.*\.bvh$")),
]
SUBJECT_DIR = re.compile(rf"^s(?:ubject)?_?(?P<subj>\d+)(?:_(?P<seq>{SEQ_PATTERN}))?(?:[_\-].*)?$")
"""A folder named like a subject (``s1``, ``S1_vicon``, ``subject_1``), lower case."""
SEQ_DIR = re.compile(rf"^{SEQ_PATTERN}$")
"""A folder named like a sequence (``acting1``), lower case."""


def classify(name: str) -> tuple[str, str | None, str | None, str | None] | None:
    """``(kind, subject number, sequence, camera number)`` of a lower-case file name, or None.

    Kinds: ``gt_pos gt_ori calib_ref calib_bone sensors_aux sensors_xsens sensors_other matte
    video bvh bvh_other``; the other fields are None where the name does not carry them.
    """
    for kind, pat in _FILE_PATTERNS:
        m = pat.match(name)
        if m:
            g = m.groupdict()
            if kind == "calib":
                kind = "calib_" + g["which"]
            elif kind == "sensors":
                kind = "sensors_aux" if "aux" in (g.get("rest") or "") else "sensors_xsens"
            return kind, g.get("subj"), g.get("seq"), g.get("cam")
    return None
