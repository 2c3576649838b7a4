"""BVH motion files in and out.

Reading is two steps: :func:`parse_bvh` gives the raw file content
(:class:`BVHFile`: names, offsets in file units, per-joint channels, values in
file units and degrees), and :meth:`BVHFile.to_motion` converts it, once, to the
project's conventions (:mod:`totalcap.sim.core.conventions`: metres, Z up, quaternions w x y z)
as a :class:`totalcap.sim.core.motion.Motion`. :func:`read_bvh` does both.

What a BVH file means here
--------------------------
* Every joint has its own ``CHANNELS`` list, in its own order; any subset of
  ``Xposition Yposition Zposition Xrotation Yrotation Zrotation`` (a position
  channel at most once). Rotation channels are **intrinsic in the listed order,
  in degrees**: channels ``Zrotation Xrotation Yrotation`` mean
  ``L = R_z(a1) @ R_x(a2) @ R_y(a3)`` (column vectors).
* A position channel **replaces** that component of the joint's ``OFFSET`` for
  the frame (it is not added to it). The root's position channels are its world
  position. The Bandai-Namco files confirm this reading: every non-root joint
  there has 6 channels whose translations repeat the joint's ``OFFSET``.
* Local frames are world-aligned at rest (every rotation zero gives the rest
  pose made of the offsets), so converting to another world frame ``p' = A p``
  conjugates the local rotations, ``L' = A L Aᵀ``, and rotates the offsets.
* ``End Site`` blocks become joints named ``<Parent>_End`` (``<Parent>_End1``,
  ... if that name is taken), with no channels, listed in ``Skeleton.end_sites``.

Translation channels on non-root joints (:meth:`BVHFile.to_motion`)
--------------------------------------------------------------------
A :class:`Motion` has fixed offsets, so each such joint is handled as follows and
reported in ``meta['translation_channels'][joint]``:

* ``'constant'``: the values vary by at most 1e-4 m: their mean becomes the
  offset (the channel values win over the ``OFFSET`` line). Bandai: every joint
  but ``Hips``.
* ``'absorbed'``: the values vary, and every ancestor up to the root has this
  chain as its only child (Bandai's ``Hips`` under a static ``joint_Root`` that
  carries no other joint). The ``OFFSET`` line becomes the offset and the
  difference, rotated by the parent's global rotation, is added to the root
  translation: the joint and its whole subtree keep their exact file positions;
  the ancestors in between (listed in ``meta['displaced_joints']``) move with it
  (Bandai's ``joint_Root`` then follows the subject at floor level).
* ``'mean'``: the values vary and the joint cannot be absorbed: the mean becomes
  the offset and ``max_deviation_m`` says how far the file's positions are lost.

Checked ranges (:mod:`totalcap.sim.formats.text`)
-------------------------------------------------
The file is UTF-8 (a byte-order mark dropped). Joints nest at most :data:`MAX_DEPTH` levels;
``OFFSET`` values and position channels are within ±1e7 file units (10 km in millimetres),
rotation channels within ±:data:`MAX_ROTATION_DEG` degrees, ``Frame Time`` within
:data:`~totalcap.sim.formats.text.FRAME_TIME_S`; once the unit is known,
:meth:`BVHFile.to_motion` checks positions against ±10 km.

Unit and up-axis detection (:func:`detect_unit`, :func:`detect_up_axis`)
------------------------------------------------------------------------
Both look at the file's own forward kinematics (translations per frame) on up to
64 frames spread over the motion, not at the rest pose: rest poses are often not
standing (Bandai's rest pose has every bone along its parent's x axis).

* Up axis: the median over those frames of ``head - mean(feet)``, with head and
  feet found by name (``head``; ``foot``/``toe``/``ankle``), snapped to the nearest
  of ±x, ±y, ±z. Without such names: minus the sum of ``leaf - root`` over the leaf
  joints (two feet outweigh one head, the hands cancel). Limits: a subject who is
  lying or upside down in most frames, or a skeleton without those names whose
  root is not at the pelvis, is misread; pass ``up=``.
* Unit: the standing height is the median over the frames of the joints' extent
  along the up axis; the unit is the one of m, cm, mm, inch and the CMU unit
  (``0.0254 / 0.45`` m ≈ 0.0564 m, the ASF "length 0.45" inch scale of the cgspeed
  conversions) that makes it closest to 1.7 m (ratio in log scale). Limits: the
  candidates are a factor 2.25-10 apart, so subjects between about 1.1 m and 2.6 m
  are told apart, but a child in inches reads as CMU units; a skeleton without a
  head-top end site reads ~10 % short (harmless). Pass ``unit_m=``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, atomic_write_text
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics
from totalcap.sim.formats import text as tx

__all__ = ["BVHFile", "parse_bvh", "detect_unit", "detect_up_axis", "standing_height", "read_bvh", "write_bvh",
           "UNITS_M"]

UNITS_M: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": cv.INCH, "cmu": cv.INCH / 0.45}
"""Candidate units for :func:`detect_unit`, metres per file unit."""

_TYPICAL_HEIGHT_M = 1.7
_CONSTANT_TOL_M = 1e-4
_DETECT_FRAMES = 64

MAX_DEPTH = 256
"""Deepest accepted joint nesting (real skeletons are under 30 levels deep)."""
MAX_ROTATION_DEG = 1e6
"""Largest accepted ``|rotation channel|``, degrees."""
_MAX_FILE_UNITS = tx.MAX_POSITION_M / 0.001  # the smallest unit of UNITS_M is the millimetre

_CHANNELS = {f"{a}{kind}".lower(): f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")


@dataclass(frozen=True)
class BVHFile:
    """The raw content of a BVH file (file units, file axes, degrees).

    Attributes:
        path: the file read.
        names: ``J`` joint names in file order (depth first), end sites included
            (named ``<Parent>_End``).
        parents: ``(J,)`` int parent index, ``-1`` for the root.
        offsets: ``(J, 3)`` ``OFFSET`` values, file units.
        channels: per joint the canonical channel names in file order
            (``'Xposition'``, ..., ``'Zrotation'``); ``()`` for end sites.
        end_sites: names of the end-site joints.
        frame_time: seconds per frame (``Frame Time:``).
        values: ``(T, C)`` float, the MOTION block (file units and degrees),
            columns in the order of ``channels`` flattened.
        lines: ``(J,)`` 1-based line of each joint's declaration (for messages).
    """

    path: str
    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[str, ...]
    frame_time: float
    values: np.ndarray
    lines: tuple[int, ...] = ()

    @property
    def num_frames(self) -> int:
        return self.values.shape[0]

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def _columns(self) -> list[int]:
        """First value column of each joint."""
        starts, c = [], 0
        for ch in self.channels:
            starts.append(c)
            c += len(ch)
        return starts

    def skeleton(self) -> Skeleton:
        """The joint tree with the ``OFFSET`` values (file units and axes)."""
        return Skeleton(self.names, self.parents, self.offsets, frozenset(self.end_sites))

    def local_rotations(self, frames=slice(None)) -> np.ndarray:
        """``(T, J, 4)`` local rotations w x y z in the file's axes (intrinsic channel order)."""
        vals = self.values[frames]
        T = vals.shape[0]
        q = np.zeros((T, self.num_joints, 4))
        q[..., 0] = 1.0
        for j, (ch, c0) in enumerate(zip(self.channels, self._columns())):
            rot = [(k, name[0].lower()) for k, name in enumerate(ch) if name.endswith("rotation")]
            if not rot:
                continue
            ang = np.deg2rad(vals[:, [c0 + k for k, _ in rot]])
            order = "".join(a for _, a in rot)
            if len(rot) == 3 and order[0] != order[1] and order[1] != order[2]:
                q[:, j] = cv.euler_to_quat(ang, order, intrinsic=True)
            else:  # fewer than three rotation channels, or a repeated axis: the plain product
                qj = q[:, j]
                for n, a in enumerate(order):
                    axis = np.broadcast_to(np.eye(3)["xyz".index(a)], (T, 3))
                    qj = cv.quat_mul(qj, cv.axis_angle_to_quat(axis, ang[:, n]))
                q[:, j] = qj
        return q

    def local_translations(self, frames=slice(None)) -> np.ndarray:
        """``(T, J, 3)`` each joint's translation in its parent frame, file units: the
        ``OFFSET`` with every component that has a position channel replaced by it.
        The root's is its world position."""
        vals = self.values[frames]
        t = np.broadcast_to(self.offsets, (vals.shape[0],) + self.offsets.shape).copy()
        for j, (ch, c0) in enumerate(zip(self.channels, self._columns())):
            for k, name in enumerate(ch):
                if name.endswith("position"):
                    t[:, j, "XYZ".index(name[0])] = vals[:, c0 + k]
        return t

    def fk(self, frames=slice(None)) -> np.ndarray:
        """``(T, J, 3)`` joint positions exactly as the file defines them (file units and axes)."""
        t = self.local_translations(frames)
        pos, _ = forward_kinematics(self.skeleton(), t[:, 0], self.local_rotations(frames), offsets=t)
        return pos

    def _detect_frames(self) -> np.ndarray:
        T = self.num_frames
        return np.unique(np.linspace(0, T - 1, min(T, _DETECT_FRAMES)).round().astype(int))

    def to_motion(self, unit_m: float | None = None, up: str | None = None) -> Motion:
        """The motion in the project's conventions: metres, Z up, quaternions w x y z.

        Args:
            unit_m: metres per file unit; detected (:func:`detect_unit`) when None.
            up: the file's up axis ('y', 'z', '-z', ...); detected when None.

        Returns:
            A :class:`Motion` (``root_pos (T, 3)`` m, ``local_quat (T, J, 4)`` w x y z,
            end sites kept as joints in ``skeleton.end_sites``) whose ``meta`` has
            'source', 'unit_m', 'up_axis', 'fps_source', 'unit_detected',
            'up_detected', 'translation_channels' and 'displaced_joints' (see the
            module docstring for the translation channels of non-root joints).
        """
        up_detected = up is None
        up = detect_up_axis(self) if up is None else up.lower()
        A = cv.up_axis_to_zup(up)
        unit_detected = unit_m is None
        unit_m = detect_unit(self, up) if unit_m is None else float(unit_m)
        if not unit_m > 0:
            raise ValueError(f"unit_m must be positive, got {unit_m}")
        self._check_extent(unit_m)

        lq = self.local_rotations()
        tr = self.local_translations()
        root_pos = tr[:, 0].copy()
        offsets = self.offsets.astype(float).copy()
        trans_info, displaced = {}, []
        moving = [j for j in range(1, self.num_joints) if any(c.endswith("position") for c in self.channels[j])]
        if moving:
            _, gq = forward_kinematics(self.skeleton(), root_pos, lq)
            n_children = np.bincount(self.parents[1:], minlength=self.num_joints)
            for j in moving:
                mean = tr[:, j].mean(0)
                dev = float(np.max(np.linalg.norm(tr[:, j] - mean, axis=-1))) * unit_m
                chain = self._ancestors(j)
                if dev <= _CONSTANT_TOL_M:
                    offsets[j], mode = mean, "constant"
                elif all(n_children[a] == 1 for a in chain):
                    offsets[j], mode = self.offsets[j], "absorbed"
                    root_pos += cv.quat_rotate(gq[:, self.parents[j]], tr[:, j] - self.offsets[j])
                    displaced += [self.names[a] for a in chain if self.names[a] not in displaced]
                else:
                    offsets[j], mode = mean, "mean"
                trans_info[self.names[j]] = {"mode": mode, "max_deviation_m": dev}

        qA = cv.mat_to_quat(A)
        skel = Skeleton(self.names, self.parents, offsets @ A.T * unit_m, frozenset(self.end_sites))
        fps_source = 1.0 / self.frame_time
        fps = float(round(fps_source)) if abs(fps_source - round(fps_source)) <= 5e-4 * fps_source else fps_source
        meta = {
            "source": self.path, "format": "bvh", "unit_m": unit_m, "up_axis": up, "fps_source": fps_source,
            "unit_detected": unit_detected, "up_detected": up_detected,
            "channels": {n: list(c) for n, c in zip(self.names, self.channels) if c},
            "translation_channels": trans_info, "displaced_joints": displaced,
        }
        return Motion(skel, root_pos @ A.T * unit_m, cv.quat_mul(cv.quat_mul(qA, lq), cv.quat_conj(qA)),
                      fps=fps, name=Path(self.path).stem, meta=meta)

    def _check_extent(self, unit_m: float) -> None:
        """FormatError when an offset or a root position lies beyond ±MAX_POSITION_M metres."""
        lim = tx.MAX_POSITION_M / unit_m
        tr = self.local_translations()
        for what, v in (("OFFSET", self.offsets), ("position channels", tr)):
            if v.size and np.abs(v).max() > lim:
                raise FormatError(self.path, None, f"{what}: {np.abs(v).max():g} file units = "
                                                   f"{np.abs(v).max() * unit_m:g} m, beyond ±{tx.MAX_POSITION_M:g} m")

    def _ancestors(self, j: int) -> list[int]:
        out, p = [], int(self.parents[j])
        while p >= 0:
            out.append(p)
            p = int(self.parents[p])
        return out


# ---------------------------------------------------------------------------
# Detection
# ---------------------------------------------------------------------------
def _name_groups(names) -> tuple[list[int], list[int]]:
    low = [n.lower() for n in names]
    head = [i for i, n in enumerate(low) if "head" in n]
    feet = [i for i, n in enumerate(low) if any(k in n for k in ("foot", "toe", "ankle"))]
    return head, feet


def _snap_axis(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("-" if v[k] < 0 else "") + "xyz"[k]


def detect_up_axis(bvh: BVHFile) -> str:
    """The file's up axis, 'x', 'y', 'z', '-x', '-y' or '-z' (see the module docstring)."""
    pos = bvh.fk(bvh._detect_frames())
    head, feet = _name_groups(bvh.names)
    if head and feet:
        v = np.median(pos[:, head].mean(1) - pos[:, feet].mean(1), axis=0)
    else:
        leaves = np.setdiff1d(np.arange(bvh.num_joints), bvh.parents)
        v = -np.median((pos[:, leaves] - pos[:, :1]).sum(1), axis=0)
    if not np.any(np.abs(v) > 0):
        raise FormatError(bvh.path, None, "cannot detect the up axis (degenerate skeleton); pass up=")
    return _snap_axis(v)


def standing_height(bvh: BVHFile, up: str | None = None) -> float:
    """Median over sampled frames of the joints' extent along the up axis, file units."""
    up = detect_up_axis(bvh) if up is None else up
    axis_vec = cv.up_axis_to_zup(up)[2]  # the file direction that becomes +Z
    h = bvh.fk(bvh._detect_frames()) @ axis_vec
    return float(np.median(h.max(1) - h.min(1)))


def detect_unit(bvh: BVHFile, up: str | None = None) -> float:
    """Metres per file unit, among :data:`UNITS_M`, from the standing height (module docstring)."""
    h = standing_height(bvh, up)
    if not h > 0:
        raise FormatError(bvh.path, None, "cannot detect the unit (zero height); pass unit_m=")
    units = np.array(list(UNITS_M.values()))
    return float(units[np.argmin(np.abs(np.log(h * units / _TYPICAL_HEIGHT_M)))])


# ---------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------
def _split_lines(text: str) -> list[str]:
    if "\n" not in text and "\r" in text:
        return text.split("\r")
    return [ln[:-1] if ln.endswith("\r") else ln for ln in text.split("\n")]


class _Parser:
    def __init__(self, path, lines):
        self.path = str(path)
        self.toks: list[tuple[str, int]] = []
        self.motion_line = None
        for i, ln in enumerate(lines, 1):
            words = _TOKEN.findall(ln)
            if words and words[0].upper() == "MOTION":
                self.motion_line = i
                break
            self.toks += [(w, i) for w in words]
        self.k = 0
        self.names, self.parents, self.offsets, self.channels, self.lines, self.end_of = [], [], [], [], [], []

    def err(self, line, msg):
        return FormatError(self.path, line, msg)

    def peek(self):
        if self.k < len(self.toks):
            return self.toks[self.k]
        if self.motion_line:
            return ("MOTION", self.motion_line)
        return ("<end of file>", self.toks[-1][1] if self.toks else 1)

    def next(self):
        t = self.peek()
        self.k += 1
        return t

    def expect(self, word, context):
        tok, line = self.next()
        if tok != word:
            raise self.err(line, f"{context}: expected '{word}', found '{tok}'")
        return line

    def rest_of_line(self, line):
        out = []
        while self.k < len(self.toks) and self.toks[self.k][1] == line and self.toks[self.k][0] not in "{}":
            out.append(self.next()[0])
        return out

    def same_line(self, line, n):
        """Up to ``n`` tokens that follow on line ``line`` (braces excluded)."""
        out = []
        while len(out) < n and self.k < len(self.toks) and self.toks[self.k][1] == line \
                and self.toks[self.k][0] not in "{}":
            out.append(self.next()[0])
        return out

    def numbers(self, line, n, field):
        words = self.same_line(line, n)
        extra = self.peek()
        if extra[1] == line and _is_float(extra[0]):
            raise self.err(line, f"{field}: expected {n} numbers, found more")
        if len(words) != n:
            raise self.err(line, f"{field}: expected {n} numbers, found {len(words)}")
        try:
            v = [float(w) for w in words]
        except ValueError:
            raise self.err(line, f"{field}: not a number in {' '.join(words)!r}") from None
        if not np.all(np.isfinite(v)):
            raise self.err(line, f"{field}: NaN or infinite value")
        tx.check_range(v, self.path, line, field, -_MAX_FILE_UNITS, _MAX_FILE_UNITS)
        return v

    def parse(self):
        tok, line = self.next()
        if tok.upper() != "HIERARCHY":
            raise self.err(line, f"expected 'HIERARCHY' at the start of the file, found '{tok}'")
        tok, line = self.next()
        if tok.upper() != "ROOT":
            raise self.err(line, f"expected 'ROOT', found '{tok}'")
        self.hierarchy(line)
        tok, line = self.peek()
        if tok != "MOTION":
            raise self.err(line, f"unexpected '{tok}' after the ROOT joint (only one ROOT is supported)"
                           if tok.upper() == "ROOT" else f"expected 'MOTION' after the hierarchy, found '{tok}'")

    def open_joint(self, line, parent, kind) -> tuple[int, str, int]:
        """Declare the joint named on ``line`` and read its ``{`` -> ``(index, kind, line)``."""
        name = " ".join(self.rest_of_line(line))
        if not name:
            raise self.err(line, f"{kind}: missing joint name")
        if name in self.names:
            first = self.lines[self.names.index(name)]
            raise self.err(line, f"{kind}: duplicate joint name {name!r} (first declared at line {first})")
        j = len(self.names)
        self.names.append(name)
        self.parents.append(parent)
        self.offsets.append(None)
        self.channels.append(None)
        self.lines.append(line)
        self.end_of.append(None)
        self.expect("{", f"{kind} {name}")
        return j, kind, line

    def hierarchy(self, line):
        """The ROOT declared on ``line`` and everything under it (a stack, not recursion)."""
        stack = [self.open_joint(line, -1, "ROOT")]
        while stack:
            j, kind, jline = stack[-1]
            name = self.names[j]
            tok, tline = self.next()
            up = tok.upper()
            if tok == "}":
                self.check_complete(j, kind)
                stack.pop()
            elif up == "OFFSET":
                self.offsets[j] = self.numbers(tline, 3, f"OFFSET of {name}")
            elif up == "CHANNELS":
                self.channels[j] = self.channel_list(tline, name)
            elif up == "JOINT":
                self.check_complete(j, kind)
                if len(stack) >= MAX_DEPTH:
                    raise self.err(tline, f"JOINT nested more than {MAX_DEPTH} levels deep")
                stack.append(self.open_joint(tline, j, "JOINT"))
            elif up == "END":
                self.check_complete(j, kind)
                tok2, _ = self.next()
                if tok2.upper() != "SITE":
                    raise self.err(tline, f"expected 'End Site', found 'End {tok2}'")
                self.end_site(tline, j)
            elif tok == "MOTION" or tok == "<end of file>":
                raise self.err(tline, f"missing '}}' closing {kind} {name} (opened at line {jline})")
            else:
                raise self.err(tline, f"{kind} {name}: unexpected '{tok}'")

    def check_complete(self, j, kind):
        if self.offsets[j] is None:
            raise self.err(self.lines[j], f"{kind} {self.names[j]}: no OFFSET")
        if self.channels[j] is None:
            raise self.err(self.lines[j], f"{kind} {self.names[j]}: no CHANNELS")

    def channel_list(self, line, name):
        words = self.same_line(line, 1)
        if not words:
            raise self.err(line, f"CHANNELS of {name}: missing channel count")
        try:
            n = int(words[0])
        except ValueError:
            raise self.err(line, f"CHANNELS of {name}: channel count {words[0]!r} is not an integer") from None
        if n < 0:
            raise self.err(line, f"CHANNELS of {name}: negative channel count {n}")
        names = self.same_line(line, n)
        while self.peek()[1] == line and self.peek()[0].lower() in _CHANNELS:  # more names than the count
            names.append(self.next()[0])
        if n != len(names):
            raise self.err(line, f"CHANNELS of {name}: count {n} does not match the {len(names)} channel names")
        out = []
        for w in names:
            c = _CHANNELS.get(w.lower())
            if c is None:
                raise self.err(line, f"CHANNELS of {name}: unknown channel name {w!r}")
            if c.endswith("position") and c in out:
                raise self.err(line, f"CHANNELS of {name}: {c} listed twice")
            out.append(c)
        return tuple(out)

    def end_site(self, line, parent):
        self.expect("{", "End Site")
        offset = None
        while True:
            tok, tline = self.next()
            if tok == "}":
                break
            if tok.upper() == "OFFSET":
                offset = self.numbers(tline, 3, "OFFSET of End Site")
            elif tok == "MOTION" or tok == "<end of file>":
                raise self.err(tline, f"missing '}}' closing the End Site opened at line {line}")
            else:
                raise self.err(tline, f"End Site: unexpected '{tok}'")
        if offset is None:
            raise self.err(line, "End Site: no OFFSET")
        self.names.append(None)  # named once every joint name is known
        self.parents.append(parent)
        self.offsets.append(offset)
        self.channels.append(())
        self.lines.append(line)
        self.end_of.append(parent)


def _is_float(w: str) -> bool:
    try:
        float(w)
        return True
    except ValueError:
        return False


def _name_end_sites(p: _Parser) -> list[str]:
    """Name the end sites ``<Parent>_End`` (``_End1``... when taken) -> their names."""
    taken = {n for n in p.names if n is not None}
    end_sites = []
    for j, par in enumerate(p.end_of):
        if par is None:
            continue
        base = f"{p.names[par]}_End"
        name, k = base, 0
        while name in taken:
            k += 1
            name = f"{base}{k}"
        taken.add(name)
        p.names[j] = name
        end_sites.append(name)
    return end_sites


def _header_line(path: Path, lines: list[str], idx: int, regex: str, field: str) -> tuple[int, str]:
    """The first non-blank line from 0-based ``idx`` on, matched by ``regex`` -> (its index, group 1)."""
    start = idx  # 1-based number of the line before
    while idx < len(lines) and not lines[idx].strip():
        idx += 1
    if idx >= len(lines):
        raise FormatError(path, start, f"{field}: missing (end of file)")
    mt = re.match(regex, lines[idx], re.IGNORECASE)
    if not mt:
        raise FormatError(path, idx + 1, f"{field}: expected '{field} <value>', found {lines[idx].strip()!r}")
    return idx, mt.group(1)


def _motion_header(path: Path, lines: list[str], m: int) -> tuple[int, int, float]:
    """``Frames:`` and ``Frame Time:`` after the MOTION line ``m`` -> (index of the last header line, T, dt)."""
    i, s = _header_line(path, lines, m, r"\s*Frames\s*:\s*(\S+)\s*$", "Frames:")
    try:
        T = int(s)
    except ValueError:
        raise FormatError(path, i + 1, f"Frames: {s!r} is not an integer") from None
    if not 0 < T <= tx.MAX_COUNT:
        raise FormatError(path, i + 1, f"Frames: must be positive, got {T}" if T <= 0 else
                          f"Frames: {T} is more than {tx.MAX_COUNT}")
    i, s = _header_line(path, lines, i + 1, r"\s*Frame\s+Time\s*:\s*(\S+)\s*$", "Frame Time:")
    try:
        frame_time = float(s)
    except ValueError:
        raise FormatError(path, i + 1, f"Frame Time: {s!r} is not a number") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise FormatError(path, i + 1, f"Frame Time: must be a positive number of seconds, got {s}")
    tx.check_range(frame_time, path, i + 1, "Frame Time", *tx.FRAME_TIME_S, "s")
    return i, T, frame_time


def _motion_values(path: Path, lines: list[str], i: int, T: int, C: int, channels) -> np.ndarray:
    """The ``T`` frame lines after line index ``i``, ``C`` values each -> ``(T, C)`` checked values."""
    rows, row_lines = [], []
    for k in range(i + 1, len(lines)):
        w = lines[k].split()
        if not w:
            continue
        if len(w) != C:
            what = "too few" if len(w) < C else "too many"
            raise FormatError(path, k + 1, f"frame {len(rows) + 1}: {what} values ({len(w)}, the channels "
                                           f"declare {C})")
        rows.append(w)
        row_lines.append(k + 1)
        if len(rows) > T:
            raise FormatError(path, k + 1, f"more frame lines than 'Frames: {T}'")
    if len(rows) < T:
        raise FormatError(path, row_lines[-1] if rows else i + 1, f"'Frames: {T}' but only {len(rows)} frame lines")
    try:
        values = np.array(rows, dtype=float).reshape(T, C)
    except ValueError:
        for r, ln in zip(rows, row_lines):
            for w in r:
                try:
                    float(w)
                except ValueError:
                    raise FormatError(path, ln, f"frame value {w!r} is not a number") from None
        raise
    bad = ~np.isfinite(values)
    if np.any(bad):
        r = int(np.nonzero(bad.any(1))[0][0])
        raise FormatError(path, row_lines[r], f"frame {r + 1}: NaN or infinite value")
    lim = np.array([_MAX_FILE_UNITS if c.endswith("position") else MAX_ROTATION_DEG for ch in channels for c in ch])
    bad = np.abs(values) > lim
    if np.any(bad):
        r, c = (int(a[0]) for a in np.nonzero(bad))
        name = [c_ for ch in channels for c_ in ch][c]
        raise FormatError(path, row_lines[r], f"frame {r + 1}: {name} value {values[r, c]:g} is out of range "
                                              f"[-{lim[c]:g}, {lim[c]:g}]")
    return values


def parse_bvh(path) -> BVHFile:
    """Read a BVH file into a :class:`BVHFile` (file units, file axes, degrees).

    Accepts any channel order per joint, 0-6 channels per joint, blank lines,
    CRLF / LF / CR line ends, tabs, braces on the keyword's line or their own.
    Raises :class:`totalcap.sim.core.errors.FormatError` naming the file and 1-based line
    (also for a file that is not UTF-8 and for the ranges of the module docstring).
    """
    path = Path(path)
    lines = _split_lines(tx.read_text(path))
    p = _Parser(path, lines)
    p.parse()
    end_sites = _name_end_sites(p)
    i, T, frame_time = _motion_header(path, lines, p.motion_line)
    values = _motion_values(path, lines, i, T, sum(len(c) for c in p.channels), p.channels)
    return BVHFile(str(path), tuple(p.names), np.array(p.parents, dtype=int), np.array(p.offsets, dtype=float),
                   tuple(p.channels), tuple(end_sites), frame_time, values, tuple(p.lines))


def read_bvh(path, unit_m: float | None = None, up: str | None = None) -> Motion:
    """:func:`parse_bvh` + :meth:`BVHFile.to_motion`: a Motion in metres, Z up, w x y z."""
    return parse_bvh(path).to_motion(unit_m=unit_m, up=up)


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------
def write_bvh(path, motion: Motion, *, up: str = "y", unit_m: float = 0.01, rotation_order: str = "ZXY") -> None:
    """Write ``motion`` as a BVH file, atomically.

    The root gets 6 channels (``Xposition Yposition Zposition`` + the rotations),
    every other joint 3 rotation channels in ``rotation_order`` (intrinsic, degrees,
    e.g. ``"ZXY"``); joints in ``skeleton.end_sites`` without children become
    ``End Site`` blocks (read back as ``<Parent>_End``). The file's frame is the
    project frame rotated so that ``up`` is up (``p_file = Aᵀ p`` with
    ``A = up_axis_to_zup(up)``), lengths in units of ``unit_m`` metres. Joints are
    written depth first, children in skeleton order.
    """
    order = rotation_order.lower()
    cv.euler_to_quat(np.zeros(3), order)  # validates the order (ValueError) before anything is written
    A = cv.up_axis_to_zup(up)
    if not unit_m > 0:
        raise ValueError(f"unit_m must be positive, got {unit_m}")
    sk = motion.skeleton
    for n in sk.names:
        if not n.strip() or n != " ".join(n.split()) or "{" in n or "}" in n:
            raise ValueError(f"joint name {n!r} cannot be written to BVH (braces or irregular whitespace)")
    rot_ch = " ".join(f"{a.upper()}rotation" for a in order)
    children = [sk.children(j) for j in range(sk.num_joints)]
    offsets = sk.offsets @ A / unit_m
    out = ["HIERARCHY"]
    written = []

    def fmt(v):
        return " ".join(f"{x:.10g}" for x in v)

    def emit(j, depth):
        ind = "\t" * depth
        if sk.names[j] in sk.end_sites and not children[j] and j != 0:
            out.extend([f"{ind}End Site", f"{ind}{{", f"{ind}\tOFFSET {fmt(offsets[j])}", f"{ind}}}"])
            return
        written.append(j)
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {fmt(offsets[j])}")
        out.append(f"{ind}\tCHANNELS {'6 Xposition Yposition Zposition ' if j == 0 else '3 '}{rot_ch}")
        for c in children[j]:
            emit(c, depth + 1)
        out.append(f"{ind}}}")

    emit(0, 0)
    qA = cv.mat_to_quat(A)
    q_file = cv.quat_mul(cv.quat_mul(cv.quat_conj(qA), motion.local_quat[:, written]), qA)
    ang = np.rad2deg(cv.quat_to_euler(q_file, order, intrinsic=True))
    T = motion.num_frames
    cols = np.concatenate([(motion.root_pos @ A / unit_m)[:, None, :], ang], axis=1).reshape(T, -1)
    out += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / motion.fps:.10g}"]
    out += [fmt(row) for row in cols]
    atomic_write_text(path, "\n".join(out) + "\n")
