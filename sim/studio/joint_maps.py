"""Built-in joint maps of the common motion-capture exporters, name lookup, and scheme scoring.

A joint map is ``{target_joint: source_joint}`` onto the TotalCapture joints
(:data:`totalcap.sim.core.topology.TC_JOINTS` and its end sites). A source name may list
alternatives separated by ``|`` (the first present is used) and may be ``"<Joint>.end"``:
the ``End Site`` child of ``<Joint>``, whatever the reader called it.

Name lookup (:class:`NameLookup`), tier by tier, the first hit wins:

1. the exact name;
2. without a namespace (``mixamorig:Hips``, ``mixamorig1:Hips``, ``Subject01:Hips`` match ``Hips``);
3. normalised: lower case, without ``_``, ``-``, ``.`` and spaces (``Spine_01`` = ``spine01``,
   ``Bip01 L Thigh`` = ``bip01lthigh``);
4. normalised after the skeleton's common prefix (the text up to the first separator that at
   least 60 % of the joints share: OptiTrack's ``Skeleton1_``, 3ds Max's ``Bip01 ``) is cut.

Scoring (:func:`score_schemes`): each map entry (``.end`` alternatives aside) weighs
:data:`CORE_WEIGHT` (2 for the core joints: hips, the spine chain, neck, head, both arms and
legs; 1 for collars and end sites). A scheme's *score* is the weighted fraction of its entries
found in the source. Schemes are ranked by the weight found minus the weight missing (so a
larger map that finds everything, Mixamo's with ``Spine2``, beats a smaller one that also fits,
SFU's without it), then by the number of source joints the map uses, then by the exporter's
marker joints (:data:`MARKERS`: names only that exporter writes, e.g. Perception Neuron's
``RightInHandIndex``), then by the order of :data:`JOINT_MAPS`. The best is usable when its
score is at least :data:`MIN_SCORE` and it finds the root (``Hips``).

Extra spine and neck joints (``spine_03`` of the Unreal mannequin, ``neck_02``, Perception
Neuron's ``Neck1``) are left out of the maps on purpose: the retargeter composes every source
joint lying on the chain between two mapped joints into the target bone above it
(:func:`totalcap.sim.studio.retarget.retarget`).
"""
from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from totalcap.sim.core.errors import UserError
from totalcap.sim.core.skeleton import Skeleton

__all__ = ["JOINT_MAPS", "MARKERS", "CORE_WEIGHT", "MIN_SCORE", "NameLookup", "SchemeMatch", "score_schemes",
           "match_scheme", "detect_scheme", "normalise_name"]

_TC_CORE = ("Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head",
            "RightShoulder", "RightArm", "RightForeArm", "RightHand",
            "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
            "RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot")

MIN_SCORE = 0.5
"""The least weighted fraction of a map's entries a usable scheme finds."""

CORE_WEIGHT = {j: 2.0 for j in _TC_CORE if "Shoulder" not in j}
"""Weight of a target joint in the score (2 for the core joints; 1 for the others)."""


def _sided(template: dict[str, str]) -> dict[str, str]:
    """Expand ``{side}`` / ``{s}`` / ``{S}`` placeholders for Right/R/r and Left/L/l."""
    out = {}
    for side, s in (("Right", "R"), ("Left", "L")):
        for k, v in template.items():
            out[k.format(side=side)] = v.format(side=side, S=s, s=s.lower())
    return out


def _limbs(shoulder, arm, forearm, hand, hand_end, upleg, leg, foot, toe_end) -> dict[str, str]:
    """The arm and leg entries of a map, from templates with ``{side}``/``{S}``/``{s}``."""
    return _sided({"{side}Shoulder": shoulder, "{side}Arm": arm, "{side}ForeArm": forearm, "{side}Hand": hand,
                   "{side}Hand_End": hand_end, "{side}UpLeg": upleg, "{side}Leg": leg, "{side}Foot": foot,
                   "{side}Toe_End": toe_end})


JOINT_MAPS: dict[str, dict[str, str]] = {
    "totalcapture": {
        **{j: j for j in _TC_CORE},
        "Head_End": "Head_End|HeadEnd|Head.end",
        **_sided({"{side}Hand_End": "{side}Hand_End|{side}HandEnd|{side}Hand.end",
                  "{side}Toe_End": "{side}Toe_End|{side}ToeBase|{side}Foot.end"}),
    },
    "cmu": {     # the cgspeed / MotionBuilder-friendly BVH conversions of the CMU database
        "Hips": "Hips", "Spine": "lowerback|LowerBack", "Spine1": "Chest|Spine", "Spine3": "Chest2|Spine1",
        "Neck": "Neck", "Head": "Head", "Head_End": "Head.end",
        **_limbs("{side}Collar", "{side}Shoulder", "{side}Elbow", "{side}Wrist",
                 "{S}Fingers|{s}hand.end|{side}Wrist.end",
                 "{side}Hip", "{side}Knee", "{side}Ankle", "{side}Toe|{side}Ankle.end"),
    },
    "cmu_asf": {   # the CMU / HDM05 ASF bone names (one joint per bone, at its start)
        "Hips": "root", "Spine": "lowerback", "Spine1": "upperback", "Spine3": "thorax", "Neck": "lowerneck",
        "Head": "head", "Head_End": "head.end",
        **_limbs("{s}clavicle", "{s}humerus", "{s}radius", "{s}wrist", "{s}fingers|{s}hand.end|{s}hand",
                 "{s}femur", "{s}tibia", "{s}foot", "{s}toes|{s}foot.end"),
    },
    "xsens_mvn": {   # MVN Studio / Analyze BVH export
        "Hips": "Hips", "Spine": "Chest", "Spine1": "Chest2", "Spine2": "Chest3", "Spine3": "Chest4",
        "Neck": "Neck", "Head": "Head", "Head_End": "Head.end",
        **_limbs("{side}Collar", "{side}Shoulder", "{side}Elbow", "{side}Wrist", "{side}Wrist.end",
                 "{side}Hip", "{side}Knee", "{side}Ankle", "{side}Toe|{side}Ankle.end"),
    },
    "xsens_mvn_segments": {   # MVN segment names (MVNX, newer BVH exports)
        "Hips": "Pelvis", "Spine": "L5", "Spine1": "L3", "Spine2": "T12", "Spine3": "T8", "Neck": "Neck",
        "Head": "Head", "Head_End": "Head.end",
        **_limbs("{side}Shoulder", "{side}UpperArm", "{side}ForeArm", "{side}Hand", "{side}Hand.end",
                 "{side}UpperLeg", "{side}LowerLeg", "{side}Foot", "{side}Toe|{side}Foot.end"),
    },
    "mixamo": {
        "Hips": "Hips", "Spine": "Spine", "Spine1": "Spine1", "Spine3": "Spine2", "Neck": "Neck", "Head": "Head",
        "Head_End": "HeadTop_End|Head.end",
        **_limbs("{side}Shoulder", "{side}Arm", "{side}ForeArm", "{side}Hand", "{side}HandMiddle1|{side}Hand.end",
                 "{side}UpLeg", "{side}Leg", "{side}Foot", "{side}ToeBase|{side}Toe_End|{side}Foot.end"),
    },
    "rokoko": {
        "Hips": "Hips", "Spine": "Spine1", "Spine1": "Spine2", "Spine2": "Spine3", "Spine3": "Spine4",
        "Neck": "Neck", "Head": "Head", "Head_End": "HeadTip|Head.end",
        **_limbs("{side}Shoulder", "{side}Arm", "{side}ForeArm", "{side}Hand", "{side}Hand.end",
                 "{side}Thigh", "{side}Shin", "{side}Foot", "{side}Toe|{side}Foot.end"),
    },
    "perception_neuron": {   # Axis Neuron (Spine..Spine3) and Axis Studio (Spine..Spine2, Neck1)
        "Hips": "Hips", "Spine": "Spine", "Spine1": "Spine1", "Spine2": "Spine2", "Spine3": "Spine3",
        "Neck": "Neck", "Head": "Head", "Head_End": "Head.end",
        **_limbs("{side}Shoulder", "{side}Arm", "{side}ForeArm", "{side}Hand", "{side}HandMiddle1|{side}Hand.end",
                 "{side}UpLeg", "{side}Leg", "{side}Foot", "{side}Foot.end"),
    },
    "optitrack": {   # Motive's native names, after the skeleton asset's prefix
        "Hips": "Hip", "Spine": "Ab", "Spine3": "Chest", "Neck": "Neck", "Head": "Head", "Head_End": "Head.end",
        **_limbs("{S}Shoulder", "{S}UArm", "{S}FArm", "{S}Hand", "{S}Hand.end",
                 "{S}Thigh", "{S}Shin", "{S}Foot", "{S}Toe|{S}Foot.end"),
    },
    "vicon": {   # Shogun / Blade (subject namespace 'Name:')
        **{j: j for j in _TC_CORE},
        "Head_End": "Head_End|Head.end",
        **_sided({"{side}Hand_End": "{side}HandMiddle1|{side}Hand_End|{side}Hand.end",
                  "{side}Toe_End": "{side}ToeBase|{side}Toe_End|{side}Foot.end"}),
    },
    "unreal": {   # UE4 (spine_01..03) and UE5 (spine_01..05, neck_02) mannequins
        "Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_02", "Spine2": "spine_04",
        "Spine3": "spine_05|spine_03", "Neck": "neck_01", "Head": "head", "Head_End": "head.end",
        **_limbs("clavicle_{s}", "upperarm_{s}", "lowerarm_{s}", "hand_{s}", "middle_01_{s}|hand_{s}.end",
                 "thigh_{s}", "calf_{s}", "foot_{s}", "ball_{s}|foot_{s}.end"),
    },
    "biped": {   # 3ds Max Biped, after the 'Bip01 ' prefix
        "Hips": "Pelvis", "Spine": "Spine", "Spine1": "Spine1", "Spine2": "Spine2", "Spine3": "Neck",
        "Head": "Head", "Head_End": "HeadNub|Head.end",
        **_limbs("{S} Clavicle", "{S} UpperArm", "{S} Forearm", "{S} Hand", "{S} Finger2|{S} Finger1|{S} Hand.end",
                 "{S} Thigh", "{S} Calf", "{S} Foot", "{S} Toe0|{S} Foot.end"),
    },
    "bandai": {
        "Hips": "Hips", "Spine": "Spine", "Spine3": "Chest", "Neck": "Neck", "Head": "Head", "Head_End": "Head.end",
        **_limbs("Shoulder_{S}", "UpperArm_{S}", "LowerArm_{S}", "Hand_{S}", "Hand_{S}.end",
                 "UpperLeg_{S}", "LowerLeg_{S}", "Foot_{S}", "Toes_{S}|Foot_{S}.end"),
    },
    "lafan1": {
        "Hips": "Hips", "Spine": "Spine", "Spine1": "Spine1", "Spine3": "Spine2", "Neck": "Neck", "Head": "Head",
        "Head_End": "Head.end",
        **_limbs("{side}Shoulder", "{side}Arm", "{side}ForeArm", "{side}Hand", "{side}Hand.end",
                 "{side}UpLeg", "{side}Leg", "{side}Foot", "{side}Toe|{side}Foot.end"),
    },
    "sfu": {
        "Hips": "Hips", "Spine": "Spine", "Spine3": "Spine1", "Neck": "Neck", "Head": "Head", "Head_End": "Head.end",
        **_limbs("{side}Shoulder", "{side}Arm", "{side}ForeArm", "{side}Hand", "{S}_Wrist_End|{side}Hand.end",
                 "{side}UpLeg", "{side}Leg", "{side}Foot", "{side}ToeBase|{side}Foot.end"),
    },
}
"""scheme -> {target joint: source joint}; see the module docstring for ``|`` and ``.end``."""

MARKERS: dict[str, tuple[str, ...]] = {
    "totalcapture": (),
    "cmu": ("LHipJoint", "RHipJoint", "lowerneck", "lhand", "rhand", "LThumb", "RThumb"),
    "cmu_asf": ("lhipjoint", "rhipjoint", "upperneck", "lthumb", "rthumb"),
    "xsens_mvn": ("Prop1", "Prop2", "Prop3", "Prop4"),
    "xsens_mvn_segments": ("L5", "L3", "T12", "T8"),
    "mixamo": ("HeadTop_End", "LeftHandThumb1", "RightHandThumb1", "LeftToeBase", "RightToeBase"),
    "rokoko": ("LeftThigh", "RightThigh", "Spine4"),
    "perception_neuron": ("RightInHandIndex", "LeftInHandIndex", "RightHandThumb1", "LeftHandThumb1", "Neck1"),
    "optitrack": ("Ab", "LUArm", "RUArm"),
    "vicon": ("Neck1", "LeftToeBase", "RightToeBase", "LeftHandIndex1", "RightHandIndex1"),
    "unreal": ("root", "ik_foot_root", "spine_03", "neck_02", "upperarm_twist_01_l", "upperarm_twist_01_r"),
    "biped": ("Bip01", "L Toe0", "R Toe0", "HeadNub"),
    "bandai": ("joint_Root",),
    "lafan1": ("LeftToe", "RightToe"),
    "sfu": ("L_Wrist_End", "R_Wrist_End", "LeftHandThumb", "RightHandThumb"),
}
"""scheme -> joint names that only that exporter writes (a tie-break of :func:`score_schemes`)."""

_SEP = re.compile(r"[\s_\-.]+")
_PREFIX = re.compile(r"^([^\s_\-.:]+[\s_\-.]+)")


def normalise_name(name: str) -> str:
    """``name`` without namespace (``xxx:``), in lower case, without ``_ - .`` and spaces."""
    return _SEP.sub("", name.rsplit(":", 1)[-1]).lower()


def _common_prefix(names) -> str:
    """The prefix (up to and including the first separator, namespace cut) that at least 60 % of
    ``names`` (and 3 of them) share; '' when none does."""
    stripped = [n.rsplit(":", 1)[-1] for n in names]
    heads = Counter(m.group(1) for n in stripped if (m := _PREFIX.match(n)))
    if not heads:
        return ""
    head, k = heads.most_common(1)[0]
    return head if k >= max(3, 0.6 * len(stripped)) else ""


class NameLookup:
    """Source joint indices by name (see the module docstring for the tiers); ``X.end`` is the
    end-site child of ``X``."""

    def __init__(self, skel: Skeleton):
        self.skel = skel
        self.exact = {n: i for i, n in enumerate(skel.names)}
        self.nons: dict[str, int] = {}
        self.norm: dict[str, int] = {}
        self.unprefixed: dict[str, int] = {}
        prefix = _common_prefix([n for n in skel.names if n not in skel.end_sites])
        for i, n in enumerate(skel.names):
            bare = n.rsplit(":", 1)[-1]
            self.nons.setdefault(bare, i)
            self.norm.setdefault(normalise_name(bare), i)
            if prefix and bare.startswith(prefix):
                self.unprefixed.setdefault(normalise_name(bare[len(prefix):]), i)

    def _one(self, name: str) -> int | None:
        if name.endswith(".end"):
            par = self._one(name[:-4])
            if par is None:
                return None
            kids = [c for c in self.skel.children(par) if self.skel.names[c] in self.skel.end_sites]
            return kids[0] if len(kids) == 1 else None
        bare = name.rsplit(":", 1)[-1]
        for table, key in ((self.exact, name), (self.nons, bare), (self.norm, normalise_name(bare)),
                           (self.unprefixed, normalise_name(bare))):
            if key in table:
                return table[key]
        return None

    def find(self, spec: str) -> int | None:
        """The first alternative of ``spec`` (``a|b|X.end``) present, or None."""
        for alt in spec.split("|"):
            i = self._one(alt.strip())
            if i is not None:
                return i
        return None


@dataclass(frozen=True)
class SchemeMatch:
    """How well the built-in maps fit a skeleton's names (:func:`match_scheme`).

    Attributes:
        scheme: the best scheme.
        score: its weighted fraction of map entries found, 0..1.
        runner_up: the second best scheme ('' with one scheme), and ``runner_up_score`` its score.
        mapped: ``{target joint: source joint}`` of the best scheme.
        unmapped: source joints (end sites aside) that the best map does not name.
        usable: whether the best scheme reaches :data:`MIN_SCORE` and finds the root.
        reason: why it is not usable ('' when it is).
    """

    scheme: str
    score: float
    runner_up: str
    runner_up_score: float
    mapped: dict[str, str] = field(default_factory=dict)
    unmapped: list[str] = field(default_factory=list)
    usable: bool = True
    reason: str = ""


def _skeleton_of(names) -> Skeleton:
    if isinstance(names, Skeleton):
        return names
    names = list(names)
    return Skeleton(tuple(names), np.array([-1] + [0] * (len(names) - 1)), np.zeros((len(names), 3)))


def _score(look: NameLookup, jmap: dict[str, str]) -> tuple[float, float, dict[str, str]]:
    """``(weight found, weight of all entries, {target: source} found)``; entries that are only
    ``.end`` alternatives do not count, nor do entries found on an end site (the BVH reader names
    every end site ``<Parent>_End``, which would match the TotalCapture names of any file)."""
    num = den = 0.0
    found = {}
    for tname, spec in jmap.items():
        alts = [a for a in spec.split("|") if not a.endswith(".end")]
        if not alts:
            continue
        w = CORE_WEIGHT.get(tname, 1.0)
        s = look.find("|".join(alts))
        if s is not None and look.skel.names[s] in look.skel.end_sites:
            continue
        den += w
        if s is not None:
            num += w
            found[tname] = look.skel.names[s]
    return num, den, found


def score_schemes(names) -> list[tuple[str, float, dict[str, str]]]:
    """Every built-in scheme as ``(scheme, score, {target: source found})``, best first (see the
    module docstring for the score and its tie-breaks). ``names``: joint names or a Skeleton
    (a Skeleton resolves ``X.end`` entries to its end sites)."""
    skel = _skeleton_of(names)
    look = NameLookup(skel)
    marker_look = {normalise_name(n) for n in skel.names}
    rows = []
    for order, (scheme, jmap) in enumerate(JOINT_MAPS.items()):
        num, den, found = _score(look, jmap)
        markers = sum(normalise_name(m) in marker_look for m in MARKERS.get(scheme, ()))
        key = (round(2 * num - den, 9), len(set(found.values())), markers, -order)
        rows.append((key, scheme, num / den if den else 0.0, found))
    rows.sort(key=lambda r: r[0], reverse=True)
    return [(scheme, score, found) for _, scheme, score, found in rows]


def match_scheme(names) -> SchemeMatch:
    """The best built-in scheme for ``names`` (joint names or a Skeleton), its score, the
    runner-up, and whether it is usable (never raises)."""
    skel = _skeleton_of(names)
    rows = score_schemes(skel)
    best, score, found = rows[0]
    second = rows[1] if len(rows) > 1 else ("", 0.0, {})
    look = NameLookup(skel)
    mapped = {t: skel.names[i] for t, spec in JOINT_MAPS[best].items() if (i := look.find(spec)) is not None}
    used = set(mapped.values())
    unmapped = [n for n in skel.names if n not in used and n not in skel.end_sites]
    reason = ""
    if score < MIN_SCORE:
        reason = (f"cannot tell the joint naming scheme of a skeleton with joints {list(skel.names)[:8]}"
                  f"{'...' if skel.num_joints > 8 else ''}; best match {best!r} finds {score:.0%} of its joints "
                  f"(at least {MIN_SCORE:.0%} needed). Pass a joint map file "
                  f"(JSON {{\"TargetJoint\": \"SourceJoint\"}} or two columns)")
    elif "Hips" not in mapped:
        reason = f"scheme {best!r} finds no root joint (its map says {JOINT_MAPS[best]['Hips']!r})"
    return SchemeMatch(best, float(score), second[0], float(second[1]), mapped, unmapped, not reason, reason)


def detect_scheme(names) -> str:
    """The usable built-in scheme that best matches ``names`` (joint names or a Skeleton); raises
    :class:`~totalcap.sim.core.errors.UserError` saying why when there is none."""
    m = match_scheme(names)
    if not m.usable:
        raise UserError(m.reason)
    return m.scheme
