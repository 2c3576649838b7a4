"""Acclaim ASF (skeleton) + AMC (motion) files in: the native format of the CMU and HDM05 databases.

:func:`parse_asf_amc` turns the pair into the same raw structure the BVH reader gives
(:class:`totalcap.sim.formats.bvh.BVHFile`: file units, file axes, degrees), so unit and up-axis
detection, the conversion to a :class:`~totalcap.sim.core.motion.Motion` (metres, Z up,
quaternions w x y z), the joint-name schemes and the reports are shared with BVH.
:func:`read_asf_amc` does both steps.

What an ASF/AMC pair means here
-------------------------------
* ``:units``: ``length L`` says the lengths are inches times ``1/L`` (CMU and HDM05: ``0.45``,
  so a file unit is ``0.0254 / 0.45`` m ≈ 0.0564 m; the default unit of :func:`parse_asf_amc`
  is ``0.0254 / L`` metres, the CMU convention); ``angle deg|rad`` the unit of ``axis``,
  ``orientation`` and the AMC rotations (an AMC ``:RADIANS`` / ``:DEGREES`` line overrides it);
  ``mass`` is not used.
* Rotations: an order string ``XYZ`` with angles ``(x, y, z)`` is the rotation about the fixed
  axes X, then Y, then Z: ``R = R_z(z) R_y(y) R_x(x)`` (column vectors).
* Each bone has a rest ``direction`` (unit vector, world axes), a ``length`` and an ``axis``
  (its local frame ``C``, Euler angles in the given order). Its AMC values ``M`` (its ``dof``
  axes, in its local frame; axes without a dof are 0, composed in the ``axis`` order) turn it:
  ``W_bone = W_parent C M C⁻¹`` and the bone's end is its start plus ``length · W_bone ·
  direction``. The root's local frame comes from its ``orientation`` (rotation order ``axis``),
  its AMC values follow ``:root order`` (``TX TY TZ RX RY RZ``), its translation is its world
  position.
* As a BVH-like joint tree: one joint per bone, named after it, at the bone's *start* (so
  ``lfemur`` is the hip, ``ltibia`` the knee), with the offset of its parent bone
  (``direction × length``; bones under the root start at the root); a leaf bone's end is an end
  site ``<bone>_End``. Rest frames are world aligned, so a joint's local rotation is
  ``C M C⁻¹`` (``orientation``-conjugated for the root), written as Z Y X Euler channels.
* AMC has no frame rate; ``fps`` (default 120, the CMU and HDM05 rate) gives it.

Checked: every value a finite number, lengths ``>= 0``, directions not zero, every bone in the
hierarchy once, every frame listing each bone with dofs once with its dof count of values, frame
numbers consecutive; each problem a :class:`~totalcap.sim.core.errors.FormatError` naming the file
and line.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, UserError
from totalcap.sim.core.motion import Motion
from totalcap.sim.formats import text as tx
from totalcap.sim.formats.bvh import MAX_ROTATION_DEG, BVHFile

__all__ = ["parse_asf_amc", "read_asf_amc", "asf_beside", "parse_motion_file", "read_motion_file", "is_acclaim",
           "DEFAULT_FPS"]

DEFAULT_FPS = 120.0
"""Frame rate of an AMC file (which does not store one): the CMU and HDM05 rate."""

_ROT_DOF = {"rx": 0, "ry": 1, "rz": 2}


@dataclass
class _Bone:
    name: str
    line: int
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    length: float = 0.0
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    order: str = "xyz"
    dof: tuple[str, ...] = ()


@dataclass
class _Asf:
    path: Path
    bones: dict[str, _Bone]
    children: dict[str, list[str]]
    length: float = 1.0
    radians: bool = False
    root_order: tuple[str, ...] = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis: str = "xyz"
    root_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    root_orientation: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _order(word: str, path, line: int, what: str) -> str:
    o = word.lower()
    if len(o) != 3 or sorted(o) != ["x", "y", "z"]:
        raise FormatError(path, line, f"{what}: rotation order must be a permutation of XYZ, got {word!r}")
    return o


def _sections(path: Path, lines: list[str]) -> dict[str, list[tuple[int, str]]]:
    """``{keyword: [(line number, text), ...]}`` of the ASF's ``:keyword`` sections, comments cut."""
    out: dict[str, list[tuple[int, str]]] = {}
    cur = None
    for i, raw in enumerate(lines, 1):
        ln = raw.split("#", 1)[0].strip()
        if not ln:
            continue
        if ln.startswith(":"):
            word, _, rest = ln[1:].partition(" ")
            cur = word.lower()
            out.setdefault(cur, [])
            if rest.strip():
                out[cur].append((i, rest.strip()))
        elif cur is None:
            raise FormatError(path, i, f"text before the first ':' section: {ln!r}")
        else:
            out[cur].append((i, ln))
    for need in ("bonedata", "hierarchy"):
        if need not in out:
            raise FormatError(path, None, f"no :{need} section (not an ASF skeleton file)")
    return out


def _units_root(asf: _Asf, sec: dict) -> None:
    p = asf.path
    for i, ln in sec.get("units", []):
        key, *vals = ln.split()
        if key.lower() == "length" and vals:
            asf.length = tx.to_float(vals[0], p, i, "units length")
            tx.check_range(asf.length, p, i, "units length", 1e-6, 1e6)
        elif key.lower() == "angle" and vals:
            if vals[0].lower() not in ("deg", "rad"):
                raise FormatError(p, i, f"units angle: expected deg or rad, got {vals[0]!r}")
            asf.radians = vals[0].lower() == "rad"
    for i, ln in sec.get("root", []):
        key, *vals = ln.split()
        k = key.lower()
        if k == "order":
            asf.root_order = tuple(v.lower() for v in vals)
            if sorted(asf.root_order) != sorted(set(asf.root_order)) or \
                    not set(asf.root_order) <= {"tx", "ty", "tz", "rx", "ry", "rz"}:
                raise FormatError(p, i, f"root order: expected some of TX TY TZ RX RY RZ once each, got {vals}")
        elif k == "axis":
            asf.root_axis = _order(vals[0] if vals else "", p, i, "root axis")
        elif k in ("position", "orientation"):
            v = np.array(tx.floats(" ".join(vals), p, i, 3, f"root {k}"))
            setattr(asf, f"root_{k}", v)


def _bone_line(b: _Bone, key: str, vals: list[str], p, i: int) -> None:
    if key == "name":
        b.name = vals[0] if vals else ""
    elif key == "direction":
        b.direction = np.array(tx.floats(" ".join(vals), p, i, 3, f"bone {b.name} direction"))
        if np.linalg.norm(b.direction) < 1e-12:
            raise FormatError(p, i, f"bone {b.name} direction: zero vector")
        b.direction = b.direction / np.linalg.norm(b.direction)
    elif key == "length":
        b.length = tx.to_float(vals[0] if vals else "", p, i, f"bone {b.name} length")
        tx.check_range(b.length, p, i, f"bone {b.name} length", 0.0, 1e7)
    elif key == "axis":
        if len(vals) != 4:
            raise FormatError(p, i, f"bone {b.name} axis: expected 3 angles and an order, got {vals}")
        b.axis = np.array(tx.floats(" ".join(vals[:3]), p, i, 3, f"bone {b.name} axis"))
        b.order = _order(vals[3], p, i, f"bone {b.name} axis")
    elif key == "dof":
        b.dof = tuple(v.lower() for v in vals)
        bad = [v for v in b.dof if v not in _ROT_DOF]
        if bad or len(set(b.dof)) != len(b.dof):
            raise FormatError(p, i, f"bone {b.name} dof: only rx ry rz, once each, are supported, got {vals}")


def _bonedata(asf: _Asf, rows: list[tuple[int, str]]) -> None:
    p = asf.path
    cur = None
    for i, ln in rows:
        key, *vals = ln.split()
        key = key.lower()
        if key == "begin":
            cur = _Bone("", i)
        elif key == "end":
            if cur is None or not cur.name:
                raise FormatError(p, i, "bone block without a name")
            if cur.name in asf.bones or cur.name == "root":
                raise FormatError(p, i, f"bone {cur.name!r} defined twice")
            asf.bones[cur.name] = cur
            cur = None
        elif cur is not None:
            _bone_line(cur, key, vals, p, i)
    if cur is not None:
        raise FormatError(p, cur.line, f"bone {cur.name or '?'}: no 'end'")


def _hierarchy(asf: _Asf, rows: list[tuple[int, str]]) -> None:
    p = asf.path
    known = set(asf.bones) | {"root"}
    parent_of: dict[str, str] = {}
    for i, ln in rows:
        words = ln.split()
        if words[0].lower() in ("begin", "end"):
            continue
        par, kids = words[0], words[1:]
        for n in [par] + kids:
            if n not in known:
                raise FormatError(p, i, f"hierarchy: unknown bone {n!r}")
        for k in kids:
            if k in parent_of or k == "root":
                raise FormatError(p, i, f"hierarchy: bone {k!r} has two parents")
            parent_of[k] = par
        asf.children.setdefault(par, []).extend(kids)
    orphans = sorted(set(asf.bones) - set(parent_of))
    if orphans:
        raise FormatError(p, None, f"hierarchy: bones {orphans} are not attached to the root")


def _parse_asf(path: Path) -> _Asf:
    lines = tx.read_lines(path, fallback="latin-1")   # ASCII fields; comments may be Latin-1
    sec = _sections(path, lines)
    asf = _Asf(path, {}, {})
    _units_root(asf, sec)
    _bonedata(asf, sec["bonedata"])
    _hierarchy(asf, sec["hierarchy"])
    return asf


def _tree(asf: _Asf) -> tuple[list[str], list[int], np.ndarray, list[str], list[int]]:
    """Depth-first joints ``(names, parents, offsets (J, 3) file units, end sites, lines)``."""
    names, parents, offsets, ends, lines = [], [], [], [], []
    stack = [("root", -1, asf.root_position)]
    seen = set()
    while stack:
        n, par, off = stack.pop()
        if n in seen:
            raise FormatError(asf.path, None, f"hierarchy: bone {n!r} is its own ancestor")
        seen.add(n)
        j = len(names)
        names.append(n)
        parents.append(par)
        offsets.append(off)
        lines.append(asf.bones[n].line if n in asf.bones else 0)
        b = asf.bones.get(n)
        tip = b.direction * b.length if b is not None else np.zeros(3)
        kids = asf.children.get(n, [])
        if not kids and b is not None:
            end = f"{n}_End"
            while end in asf.bones or end in names:
                end += "_"
            names.append(end)
            parents.append(j)
            offsets.append(tip)
            ends.append(end)
            lines.append(b.line)
        for k in reversed(kids):
            stack.append((k, j, tip if b is not None else np.zeros(3)))
    return names, parents, np.array(offsets, float), ends, lines


def _parse_amc(path: Path, asf: _Asf) -> tuple[dict[str, np.ndarray], bool, list[int]]:
    """``({bone: (T, n_dof) values}, radians, 1-based line of each frame)`` of an AMC file."""
    lines = tx.read_lines(path, fallback="latin-1")   # ASCII fields; comments may be Latin-1
    ndof = {n: len(b.dof) for n, b in asf.bones.items() if b.dof}
    ndof["root"] = len(asf.root_order)
    radians = asf.radians
    frames: list[dict[str, list[float]]] = []
    frame_lines: list[int] = []
    for i, raw in enumerate(lines, 1):
        ln = raw.split("#", 1)[0].strip()
        if not ln:
            continue
        if ln.startswith(":"):
            if ln.lower().startswith(":radians"):
                radians = True
            elif ln.lower().startswith(":degrees"):
                radians = False
            continue
        words = ln.split()
        if len(words) == 1 and words[0].isdigit():
            k = tx.to_int(words[0], path, i, "frame number")
            if frames and k != prev + 1:
                raise FormatError(path, i, f"frame number {k} after {prev}: frames must be consecutive")
            prev = k
            frames.append({})
            frame_lines.append(i)
            continue
        if not frames:
            raise FormatError(path, i, f"values before the first frame number: {ln!r}")
        name = words[0]
        if name not in ndof:
            known = "unknown bone" if name not in asf.bones else "bone without dof in the ASF"
            raise FormatError(path, i, f"{known} {name!r}")
        if name in frames[-1]:
            raise FormatError(path, i, f"frame {prev}: bone {name!r} listed twice")
        frames[-1][name] = tx.floats(" ".join(words[1:]), path, i, ndof[name], f"{name} values")
    if not frames:
        raise FormatError(path, None, "no frames (not an AMC motion file)")
    out = {}
    for name in ndof:
        for f, fl in zip(frames, frame_lines):
            if name not in f:
                raise FormatError(path, fl, f"frame misses bone {name!r}")
        out[name] = np.array([f[name] for f in frames], float).reshape(len(frames), ndof[name])
    lim = np.pi / 180 * MAX_ROTATION_DEG if radians else MAX_ROTATION_DEG
    for name, v in out.items():
        cols = [k for k, d in enumerate(asf.root_order if name == "root" else asf.bones[name].dof)
                if d.startswith("r")]
        if cols and np.abs(v[:, cols]).max() > lim:
            r = int(np.nonzero(np.abs(v[:, cols]).max(1) > lim)[0][0])
            raise FormatError(path, frame_lines[r], f"{name}: rotation beyond ±{lim:g}")
    return out, radians, frame_lines


def _euler(angles_xyz: np.ndarray, order: str) -> np.ndarray:
    """Quaternions of rotations about the fixed axes in ``order``; ``angles_xyz (..., 3)`` radians
    about x, y, z."""
    return cv.euler_to_quat(angles_xyz[..., ["xyz".index(c) for c in order]], order, intrinsic=False)


def _local_rotations(asf: _Asf, names: list[str], amc: dict[str, np.ndarray], radians: bool, T: int) -> np.ndarray:
    """``(T, J, 4)`` local rotations w x y z (world-aligned rest frames, file axes) of the joints."""
    to_rad = 1.0 if radians else np.pi / 180.0
    lq = np.zeros((T, len(names), 4))
    lq[..., 0] = 1.0
    for j, n in enumerate(names):
        if n == "root":
            dofs, order, axis = asf.root_order, asf.root_axis, asf.root_orientation
        elif n in asf.bones:
            b = asf.bones[n]
            dofs, order, axis = b.dof, b.order, b.axis
        else:
            continue
        ang = np.zeros((T, 3))
        for k, d in enumerate(dofs):
            if d in _ROT_DOF:
                ang[:, _ROT_DOF[d]] = amc[n][:, k] * to_rad
        C = _euler(axis * to_rad, order)
        lq[:, j] = cv.quat_mul(cv.quat_mul(C, _euler(ang, order)), cv.quat_conj(C))
    return lq


def asf_beside(amc_path) -> Path:
    """The ASF skeleton of ``amc_path``: ``<stem>.asf`` beside it, else ``<subject>.asf`` (CMU's
    ``86_01.amc`` -> ``86.asf``), else the only ``.asf`` in its folder, else the one ``.asf`` whose
    name the clip's name starts with at a ``_`` (HDM05's ``HDM_mm_squat_001_120.amc`` ->
    ``HDM_mm.asf``, the longest such name); UserError when none fits."""
    amc_path = Path(amc_path)
    folder = amc_path.parent
    for cand in (amc_path.with_suffix(".asf"), folder / f"{amc_path.stem.split('_')[0]}.asf"):
        if cand.is_file():
            return cand
    found = sorted(folder.glob("*.asf")) + sorted(folder.glob("*.ASF"))
    if len(found) == 1:
        return found[0]
    prefixed = [f for f in found if amc_path.stem.lower().startswith(f.stem.lower() + "_")]
    if prefixed:
        return max(prefixed, key=lambda f: len(f.stem))
    raise UserError(f"no ASF skeleton found for {amc_path} (looked for {amc_path.stem}.asf, "
                    f"{amc_path.stem.split('_')[0]}.asf, or a single .asf in {folder}); pass it with --asf"
                    if not found else f"several .asf files beside {amc_path}: {[f.name for f in found]}; "
                                      "pass the skeleton with --asf")


def parse_asf_amc(asf_path, amc_path, fps: float = DEFAULT_FPS) -> tuple[BVHFile, float]:
    """Read an ASF skeleton and an AMC motion into ``(BVHFile, unit_m)``: the raw structure of the
    BVH reader (file units, file axes, degrees; ``path`` the AMC file) and the metres per file unit
    that the ASF's ``:units length`` says (``0.0254 / length``). See the module docstring.

    Raises :class:`~totalcap.sim.core.errors.FormatError` naming the file and line.
    """
    asf_path, amc_path = Path(asf_path), Path(amc_path)
    tx.check_range(fps, amc_path, None, "fps", 1.0 / tx.FRAME_TIME_S[1], 1.0 / tx.FRAME_TIME_S[0], "Hz")
    asf = _parse_asf(asf_path)
    names, parents, offsets, ends, lines = _tree(asf)
    amc, radians, _ = _parse_amc(amc_path, asf)
    T = len(amc["root"])
    lq = _local_rotations(asf, names, amc, radians, T)
    channels, cols = [], []
    rot = ("Zrotation", "Yrotation", "Xrotation")
    for j, n in enumerate(names):
        if n in ends or (n != "root" and not asf.bones[n].dof):
            channels.append(())
            continue
        deg = np.degrees(cv.quat_to_euler(lq[:, j], "zyx", intrinsic=True))
        if n == "root":
            pos = np.tile(asf.root_position, (T, 1))
            for k, d in enumerate(asf.root_order):
                if d.startswith("t"):
                    pos[:, "xyz".index(d[1])] = amc["root"][:, k]
            channels.append(("Xposition", "Yposition", "Zposition") + rot)
            cols += [pos, deg]
        else:
            channels.append(rot)
            cols.append(deg)
    values = np.concatenate(cols, axis=1)
    bvh = BVHFile(str(amc_path), tuple(names), np.array(parents, int), offsets, tuple(channels), tuple(ends),
                  1.0 / float(fps), values, tuple(lines))
    return bvh, cv.INCH / asf.length


def read_asf_amc(asf_path, amc_path, unit_m: float | None = None, up: str | None = None,
                 fps: float = DEFAULT_FPS) -> Motion:
    """:func:`parse_asf_amc` + :meth:`~totalcap.sim.formats.bvh.BVHFile.to_motion`: a Motion in
    metres, Z up, quaternions w x y z. ``unit_m`` defaults to the ASF's unit (``0.0254 / length``),
    ``up`` to the detected axis (Y for CMU); ``meta['format']`` is ``'asf_amc'``, ``meta['asf']``
    the skeleton file."""
    bvh, asf_unit = parse_asf_amc(asf_path, amc_path, fps=fps)
    m = bvh.to_motion(unit_m=asf_unit if unit_m is None else unit_m, up=up)
    m.meta.update({"format": "asf_amc", "asf": str(asf_path), "unit_detected": False})
    return m


def is_acclaim(path) -> bool:
    """Whether ``path`` names an Acclaim file (``.amc`` motion or ``.asf`` skeleton), by its suffix."""
    return Path(path).suffix.lower() in (".amc", ".asf")


def parse_motion_file(path, amc=None) -> tuple[BVHFile, float | None]:
    """A BVH file, an AMC motion (its skeleton found by :func:`asf_beside`) or an ASF skeleton with
    its motion ``amc``, as ``(BVHFile, unit_m)``: ``unit_m`` the ASF's metres per file unit, None
    for BVH (then detected)."""
    from totalcap.sim.formats.bvh import parse_bvh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".asf":
        if amc is None:
            raise UserError(f"{path} is an ASF skeleton without motion: give its AMC file (--amc FILE.amc)")
        return parse_asf_amc(path, amc)
    if amc is not None:
        raise UserError(f"--amc goes with an ASF skeleton file, not {path.name}")
    if suffix == ".amc":
        return parse_asf_amc(asf_beside(path), path)
    return parse_bvh(path), None


def read_motion_file(path, amc=None, unit_m: float | None = None, up: str | None = None) -> Motion:
    """:func:`parse_motion_file` then :meth:`~totalcap.sim.formats.bvh.BVHFile.to_motion` (``unit_m``
    default: the ASF's unit, detected for BVH): a Motion in metres, Z up, quaternions w x y z."""
    bvh, file_unit = parse_motion_file(path, amc)
    given = unit_m is not None
    m = bvh.to_motion(unit_m=unit_m if given else file_unit, up=up)
    if file_unit is not None:
        m.meta.update({"format": "asf_amc", "unit_detected": False})
    return m
