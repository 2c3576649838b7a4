"""BVH reader/writer: analytic oracle, scipy FK oracle on real files, round trips,
unit/up detection, malformed input (one test per defect, asserting the line)."""
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from totalcap.sim.core import conventions as cv
from totalcap.sim.formats.bvh import UNITS_M, detect_unit, detect_up_axis, parse_bvh, read_bvh, write_bvh
from totalcap.sim.core.errors import FormatError
from totalcap.sim.core.motion import Motion

# real files, under the ``shared_data`` fixture (tests/conftest.py)
CMU = "bvh/cmu_131_01_start_walk_stop.bvh"
BANDAI = "bvh/bandai_walk_normal_001.bvh"

# A tiny skeleton in cm, Y up. Frame 1: root at (10, 90, 5), knee bent 90° about X, chest
# rotated Yrotation 90 then Xrotation 90 (intrinsic). Frame 2: root turned 90° about Y as well.
TINY = """HIERARCHY
ROOT hip
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT knee
  {
    OFFSET 0 -40 0
    CHANNELS 3 Xrotation Zrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
  JOINT chest
  {
    OFFSET 0 50 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 0 30 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
10 90 5 0 0 0 90 0 0 90 90 0
10 90 5 0 0 90 90 0 0 90 90 0
"""
TINY_EXPECTED_FILE = np.array([  # hip, knee, knee_End, chest, chest_End in file units (cm, Y up)
    [[10, 90, 5], [10, 50, 5], [10, 50, -35], [10, 140, 5], [40, 140, 5]],
    # root Ry(90): knee_End = knee + Ry90 Rx90 (0,-40,0) = knee + (-40,0,0);
    # chest_End = chest + Ry90 (Ry90 Rx90 (0,30,0)) = chest + Ry90 (30,0,0) = chest + (0,0,-30)
    [[10, 90, 5], [10, 50, 5], [-30, 50, 5], [10, 140, 5], [10, 140, -25]],
], dtype=float)


def write(tmp_path, text, name="t.bvh", newline="\n"):
    p = tmp_path / name
    p.write_bytes(text.replace("\n", newline).encode())
    return p


# ---------------------------------------------------------------------------
# Analytic oracle
# ---------------------------------------------------------------------------
def test_tiny_file_against_hand_computed_positions(tmp_path):
    b = parse_bvh(write(tmp_path, TINY))
    assert b.names == ("hip", "knee", "knee_End", "chest", "chest_End")
    assert b.end_sites == ("knee_End", "chest_End")
    assert b.channels[1] == ("Xrotation", "Zrotation", "Yrotation")
    np.testing.assert_allclose(b.fk(), TINY_EXPECTED_FILE, atol=1e-12)
    m = b.to_motion(unit_m=0.01, up="y")
    pos, _ = m.fk()
    # internal frame: metres, Z up: (x, y, z)_file -> (x, -z, y) * 0.01
    expected = TINY_EXPECTED_FILE[..., [0, 2, 1]] * [1, -1, 1] * 0.01
    np.testing.assert_allclose(pos, expected, atol=1e-12)
    assert m.skeleton.end_sites == {"knee_End", "chest_End"}
    assert m.fps == 25.0 and m.meta["unit_m"] == 0.01 and m.meta["up_axis"] == "y"
    assert not m.meta["unit_detected"] and not m.meta["up_detected"]


def test_tiny_file_line_endings_tabs_blank_lines_and_inline_braces(tmp_path):
    ref = parse_bvh(write(tmp_path, TINY)).fk()
    variants = {
        "crlf": (TINY, "\r\n"),
        "cr": (TINY, "\r"),
        "tabs_blank": (TINY.replace("  ", "\t").replace("\nMOTION", "\n\n\nMOTION").replace("0.04\n", "0.04\n\n")
                       + "\n\n", "\n"),
        "inline_braces": (re.sub(r"\n\s*\{", " {", TINY), "\n"),
        "messy_header": (TINY.replace("Frames: 2", "Frames:\t2").replace("Frame Time: 0.04", "frame time:0.04"),
                         "\n"),
    }
    for name, (text, nl) in variants.items():
        b = parse_bvh(write(tmp_path, text, name + ".bvh", nl))
        np.testing.assert_allclose(b.fk(), ref, atol=1e-12, err_msg=name)


def test_root_with_rotation_channels_only_and_zero_channel_joint(tmp_path):
    text = """HIERARCHY
ROOT r
{
\tOFFSET 1 2 3
\tCHANNELS 3 Yrotation Xrotation Zrotation
\tJOINT fixed
\t{
\t\tOFFSET 0 1 0
\t\tCHANNELS 0
\t\tJOINT tip
\t\t{
\t\t\tOFFSET 2 0 0
\t\t\tCHANNELS 1 Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 0 1
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 1
Frame Time: 0.5
0 0 90 45
"""
    b = parse_bvh(write(tmp_path, text))
    # root rotates 90° about z: fixed at (1,2,3) + Rz90 (0,1,0) = (0,2,3); tip = fixed + Rz90 (2,0,0) = (0,4,3)
    # tip_End = tip + Rz90 Rz45 (0,0,1) = tip + (0,0,1)
    np.testing.assert_allclose(b.fk()[0], [[1, 2, 3], [0, 2, 3], [0, 4, 3], [0, 4, 4]], atol=1e-12)
    m = b.to_motion(unit_m=1.0, up="z")
    np.testing.assert_allclose(m.root_pos, [[1, 2, 3]])
    np.testing.assert_allclose(m.fk()[0][0], b.fk()[0], atol=1e-12)
    assert m.fps == 2.0


# ---------------------------------------------------------------------------
# Translation channels on non-root joints
# ---------------------------------------------------------------------------
SIX = """HIERARCHY
ROOT base
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT pelvis
  {
    OFFSET 0 100 0
    CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
    JOINT lhip
    {
      OFFSET 10 0 0
      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -90 0
      }
    }
    JOINT rhip
    {
      OFFSET -10 0 0
      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -90 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.1
"""


def six_file(tmp_path, rhip_moves):
    rng = np.random.default_rng(0)
    rows = []
    for t in range(3):
        base = [0, 0, 0, 0, 0, 10 * t]
        pelvis = [5 * t, 95 + t, -30 * t, *rng.uniform(-40, 40, 3)]  # moving: the root motion lives here
        lhip = [10, 0, 0, *rng.uniform(-40, 40, 3)]                   # constant: repeats the offset
        rhip = [-10 + (2 * t if rhip_moves else 0), 0, 0, *rng.uniform(-40, 40, 3)]
        rows.append(" ".join(f"{v:.6f}" for v in base + pelvis + lhip + rhip))
    return write(tmp_path, SIX + "\n".join(rows) + "\n")


def test_translation_channels_absorbed_constant_and_mean(tmp_path):
    b = parse_bvh(six_file(tmp_path, rhip_moves=False))
    m = b.to_motion(unit_m=0.01, up="y")
    tc = m.meta["translation_channels"]
    assert tc["pelvis"]["mode"] == "absorbed" and tc["pelvis"]["max_deviation_m"] > 0.1
    assert tc["lhip"]["mode"] == "constant" and tc["lhip"]["max_deviation_m"] < 1e-9
    assert m.meta["displaced_joints"] == ["base"]
    exact = b.fk() @ cv.YUP_TO_ZUP.T * 0.01
    pos, _ = m.fk()
    keep = [i for i, n in enumerate(m.skeleton.names) if n != "base"]
    np.testing.assert_allclose(pos[:, keep], exact[:, keep], atol=1e-12)
    # the displaced static root follows the pelvis, one declared offset below it
    gq = m.fk()[1]
    np.testing.assert_allclose(pos[:, 1] - pos[:, 0], cv.quat_rotate(gq[:, 0], m.skeleton.offsets[1]), atol=1e-12)
    np.testing.assert_allclose(m.skeleton.offsets[1], [0, 0, 1.0], atol=1e-12)  # the OFFSET line, Z up, m

    b = parse_bvh(six_file(tmp_path, rhip_moves=True))
    m = b.to_motion(unit_m=0.01, up="y")
    info = m.meta["translation_channels"]["rhip"]
    assert info["mode"] == "mean"
    # rhip x goes -10, -8, -6 cm: mean -8, max deviation 2 cm
    assert info["max_deviation_m"] == pytest.approx(0.02, abs=1e-8)
    np.testing.assert_allclose(m.skeleton.offsets[m.skeleton.index("rhip")], [-0.08, 0, 0], atol=1e-8)


# ---------------------------------------------------------------------------
# Real files
# ---------------------------------------------------------------------------
def oracle_fk(path):
    """Independent parse + FK with scipy (file units, file axes): (names, (T, J, 3))."""
    lines = Path(path).read_text().splitlines()
    names, parents, offsets, chans, stack = [], [], [], [], []
    k = 0
    while not lines[k].strip().upper().startswith("MOTION"):
        w = lines[k].split()
        if w and w[0] in ("ROOT", "JOINT"):
            names.append(w[1]); parents.append(stack[-1] if stack else -1); chans.append([])
        elif w[:2] == ["End", "Site"]:
            names.append(names[stack[-1]] + "_End"); parents.append(stack[-1]); chans.append([])
        elif w and w[0] == "{":
            stack.append(len(names) - 1)
        elif w and w[0] == "}":
            stack.pop()
        elif w and w[0] == "OFFSET":
            offsets.append([float(x) for x in w[1:4]])
        elif w and w[0] == "CHANNELS":
            chans[-1] = w[2:]
        k += 1
    vals = np.array([[float(x) for x in ln.split()] for ln in lines[k + 3:] if ln.strip()])
    T, J = len(vals), len(names)
    pos = np.zeros((T, J, 3))
    G = np.zeros((T, J, 3, 3))
    col = 0
    for j in range(J):
        t = np.tile(offsets[j], (T, 1))
        rot_axes, rot_cols = "", []
        for c in chans[j]:
            if c.endswith("position"):
                t[:, "XYZ".index(c[0])] = vals[:, col]
            else:
                rot_axes += c[0]
                rot_cols.append(col)
            col += 1
        L = Rotation.from_euler(rot_axes, vals[:, rot_cols], degrees=True).as_matrix() if rot_axes \
            else np.tile(np.eye(3), (T, 1, 1))  # upper case: intrinsic
        if parents[j] < 0:
            pos[:, j], G[:, j] = t, L
        else:
            p = parents[j]
            pos[:, j] = pos[:, p] + np.einsum("tij,tj->ti", G[:, p], t)
            G[:, j] = G[:, p] @ L
    return names, pos


def test_real_file_against_scipy_fk(shared_bvh):
    path = shared_bvh
    names, ref = oracle_fk(path)
    m = read_bvh(path)
    assert m.skeleton.names == tuple(names)
    A, u = cv.up_axis_to_zup(m.meta["up_axis"]), m.meta["unit_m"]
    pos, _ = m.fk()
    keep = [j for j, n in enumerate(names) if n not in m.meta["displaced_joints"]]
    err = np.linalg.norm(pos[:, keep] - (ref @ A.T * u)[:, keep], axis=-1)
    assert err.max() < 1e-9  # same numbers, different arithmetic: float64 rounding only


def test_cmu_file_content_and_detection(shared_data):
    b = parse_bvh(shared_data / CMU)
    assert b.num_frames == 994 and b.values.shape == (994, 96)
    assert len(b.names) - len(b.end_sites) == 31
    assert b.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    # per-joint orders: the cgspeed files mix ZYX and ZXY joints
    assert {c for c in b.channels[1:] if c} == {("Zrotation", "Yrotation", "Xrotation"),
                                                ("Zrotation", "Xrotation", "Yrotation")}
    np.testing.assert_allclose(b.values[0, :6], [5.2300, 16.9002, -33.8986, -5.4029, 9.8098, 10.4956])
    assert detect_up_axis(b) == "y"
    assert detect_unit(b) == pytest.approx(0.0254 / 0.45)
    m = b.to_motion()
    assert m.fps == 120.0 and m.meta["fps_source"] == pytest.approx(1 / 0.0083333)
    pos, _ = m.fk()
    head, foot = m.skeleton.index("Head"), m.skeleton.index("LeftToe")
    # standing adult-sized subject, Z up: head ~1.3-1.8 m above the feet, feet near the floor
    assert 1.2 < np.median(pos[:, head, 2] - pos[:, foot, 2]) < 1.9
    assert abs(np.median(pos[:, foot, 2])) < 0.2


def test_bandai_six_channel_joints(shared_data):
    b = parse_bvh(shared_data / BANDAI)
    assert all(len(c) == 6 for c in b.channels if c) and b.num_frames == 195
    m = b.to_motion()
    assert m.meta["unit_m"] == 0.01 and m.meta["up_axis"] == "y" and m.fps == 30.0
    tc = m.meta["translation_channels"]
    # every non-root joint's translation repeats its offset, except Hips (the root motion)
    assert tc.pop("Hips")["mode"] == "absorbed"
    assert all(v["mode"] == "constant" for v in tc.values()) and len(tc) == 20
    assert m.meta["displaced_joints"] == ["joint_Root"]


def test_read_write_read_round_trip(shared_bvh, tmp_path):
    m = read_bvh(shared_bvh)
    p1, _ = m.fk()
    for kw in ({}, {"up": "z", "unit_m": 1.0, "rotation_order": "XYZ"},
               {"up": "-z", "unit_m": cv.INCH, "rotation_order": "ZXZ"}):
        out = tmp_path / "rt.bvh"
        write_bvh(out, m, **kw)
        m2 = read_bvh(out)  # unit and up axis detected again
        assert m2.skeleton.names == m.skeleton.names
        assert m2.skeleton.end_sites == m.skeleton.end_sites
        assert m2.meta["up_axis"] == kw.get("up", "y") and m2.meta["unit_m"] == kw.get("unit_m", 0.01)
        assert m2.fps == m.fps and m2.num_frames == m.num_frames
        p2, _ = m2.fk()
        assert np.abs(p2 - p1).max() < 1e-6
    assert [f.name for f in tmp_path.iterdir()] == ["rt.bvh"]  # atomic write left no temporary


def test_write_layout_and_round_trip_of_synthetic_motion(tmp_path):
    rng = np.random.default_rng(1)
    b = parse_bvh(write(tmp_path, TINY))
    m0 = b.to_motion(unit_m=0.01, up="y")
    T = 20
    m = Motion(m0.skeleton, rng.normal(size=(T, 3)), cv.quat_normalize(rng.normal(size=(T, 5, 4))), fps=59.94)
    out = tmp_path / "w.bvh"
    write_bvh(out, m, rotation_order="YXZ")
    text = out.read_text()
    assert text.count("End Site") == 2 and "CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation" in text
    assert text.count("CHANNELS 3 Yrotation Xrotation Zrotation") == 2
    m2 = read_bvh(out, unit_m=0.01, up="y")
    assert m2.fps == pytest.approx(59.94)
    np.testing.assert_allclose(m2.fk()[0], m.fk()[0], atol=1e-9)
    with pytest.raises(ValueError, match="Euler order"):
        write_bvh(out, m, rotation_order="XXY")


# ---------------------------------------------------------------------------
# Detection across units and up axes
# ---------------------------------------------------------------------------
def test_unit_and_up_detection_on_rewritten_files(shared_data, tmp_path):
    m = read_bvh(shared_data / CMU).slice(0, 200)
    for unit_name, u in UNITS_M.items():
        for up in ("y", "z", "-z", "x", "-x", "-y"):
            out = tmp_path / f"{unit_name}_{up}.bvh"
            write_bvh(out, m, up=up, unit_m=u)
            b = parse_bvh(out)
            assert detect_up_axis(b) == up, (unit_name, up)
            assert detect_unit(b) == u, (unit_name, up)
    # overrides win and are recorded
    m2 = read_bvh(out, unit_m=0.5, up="z")
    assert m2.meta["unit_m"] == 0.5 and m2.meta["up_axis"] == "z" and not m2.meta["unit_detected"]


def test_up_detection_without_body_part_names(tmp_path):
    # a standing stick figure, Y up, joints named a..: leaf rule (two feet below, one head above)
    text = """HIERARCHY
ROOT a
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
 JOINT b
 { OFFSET 10 -45 0 CHANNELS 3 Zrotation Xrotation Yrotation
   JOINT c { OFFSET 0 -45 0 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 0 -5 5 } } }
 JOINT d
 { OFFSET -10 -45 0 CHANNELS 3 Zrotation Xrotation Yrotation
   JOINT e { OFFSET 0 -45 0 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 0 -5 5 } } }
 JOINT f
 { OFFSET 0 50 0 CHANNELS 3 Zrotation Xrotation Yrotation
   JOINT g { OFFSET 0 30 0 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 0 10 0 } } }
}
MOTION
Frames: 1
Frame Time: 0.01
0 95 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
"""
    b = parse_bvh(write(tmp_path, text))
    assert detect_up_axis(b) == "y"
    assert detect_unit(b) == 0.01  # 185 units tall -> cm


# ---------------------------------------------------------------------------
# End-site naming
# ---------------------------------------------------------------------------
def test_end_site_names_are_unique(tmp_path):
    text = """HIERARCHY
ROOT Head
{
  OFFSET 0 0 0
  CHANNELS 3 Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 1 0
  }
  End Site
  {
    OFFSET 0 2 0
  }
  JOINT Head_End
  {
    OFFSET 1 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
  }
}
MOTION
Frames: 1
Frame Time: 0.01
0 0 0 0 0 0
"""
    b = parse_bvh(write(tmp_path, text))
    assert b.names == ("Head", "Head_End1", "Head_End2", "Head_End")
    assert b.end_sites == ("Head_End1", "Head_End2")


# ---------------------------------------------------------------------------
# Malformed input: FormatError naming the file and the line
# ---------------------------------------------------------------------------
def tiny_lines():
    return TINY.splitlines()


def assert_format_error(tmp_path, lines, line, match):
    p = write(tmp_path, "\n".join(lines) + "\n", "bad.bvh")
    with pytest.raises(FormatError) as ei:
        parse_bvh(p)
    e = ei.value
    assert e.line == line, str(e)
    assert str(e).startswith(f"{p}:{line}: "), str(e)
    assert re.search(match, str(e)), str(e)


def edit(lines, lineno, new):
    """Replace 1-based line ``lineno``; ``new=None`` deletes it."""
    out = list(lines)
    if new is None:
        del out[lineno - 1]
    else:
        out[lineno - 1] = new
    return out


def test_error_missing_closing_brace(tmp_path):
    L = tiny_lines()
    assert L[23] == "}" and L[24] == "MOTION"
    assert_format_error(tmp_path, edit(L, 24, None), 24, r"missing '\}' closing ROOT hip \(opened at line 2\)")


def test_error_missing_opening_brace(tmp_path):
    L = tiny_lines()
    assert L[6] == "  {"
    assert_format_error(tmp_path, edit(L, 7, None), 7, r"JOINT knee: expected '\{', found 'OFFSET'")


def test_error_channel_count_mismatch(tmp_path):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 9, "    CHANNELS 4 Xrotation Zrotation Yrotation"), 9,
                        r"CHANNELS of knee: count 4 does not match the 3 channel names")


def test_error_unknown_channel_name(tmp_path):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 9, "    CHANNELS 3 Xrotation Wrotation Yrotation"), 9,
                        r"unknown channel name 'Wrotation'")


def test_error_duplicate_joint_name(tmp_path):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 15, "  JOINT knee"), 15,
                        r"duplicate joint name 'knee' \(first declared at line 6\)")


def test_error_too_few_values(tmp_path):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 29, "10 90 5 0 0 90 90 0 0 90 90"), 29, r"frame 2: too few values \(11")


def test_error_too_many_values(tmp_path):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 28, L[27] + " 7"), 28, r"frame 1: too many values \(13")


@pytest.mark.parametrize("bad", ["nan", "NaN", "inf", "-inf"])
def test_error_nan_or_inf_value(tmp_path, bad):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 29, f"10 90 5 0 {bad} 90 90 0 0 90 90 0"), 29, r"frame 2: NaN or infinite")


def test_error_nan_offset(tmp_path):
    assert_format_error(tmp_path, edit(tiny_lines(), 4, "  OFFSET 0 nan 0"), 4, r"OFFSET of hip: NaN or infinite")


def test_error_zero_frames(tmp_path):
    assert_format_error(tmp_path, edit(tiny_lines(), 26, "Frames: 0"), 26, r"Frames: must be positive, got 0")


def test_error_non_numeric_offset(tmp_path):
    assert_format_error(tmp_path, edit(tiny_lines(), 8, "    OFFSET 0 -4O 0"), 8, r"OFFSET of knee: not a number")


def test_error_offset_wrong_count(tmp_path):
    assert_format_error(tmp_path, edit(tiny_lines(), 8, "    OFFSET 0 -40"), 8, r"OFFSET of knee: expected 3 numbers")


def test_error_missing_motion(tmp_path):
    L = tiny_lines()[:24]
    assert_format_error(tmp_path, L, 24, r"expected 'MOTION' after the hierarchy, found '<end of file>'")
    assert_format_error(tmp_path, tiny_lines()[:25], 25, r"Frames:: missing")


@pytest.mark.parametrize("ft", ["0", "-0.04", "abc", "nan"])
def test_error_bad_frame_time(tmp_path, ft):
    assert_format_error(tmp_path, edit(tiny_lines(), 27, f"Frame Time: {ft}"), 27, r"Frame Time:")


def test_error_non_numeric_frame_value(tmp_path):
    assert_format_error(tmp_path, edit(tiny_lines(), 29, "10 90 5 0 0 90 x 0 0 90 90 0"), 29, r"'x' is not a number")


def test_error_fewer_and_more_frame_lines(tmp_path):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 26, "Frames: 3"), 29, r"'Frames: 3' but only 2 frame lines")
    assert_format_error(tmp_path, edit(L, 26, "Frames: 1"), 29, r"more frame lines than 'Frames: 1'")


def test_error_header_and_structure(tmp_path):
    L = tiny_lines()
    assert_format_error(tmp_path, edit(L, 1, "HIERARCH"), 1, r"expected 'HIERARCHY'")
    assert_format_error(tmp_path, edit(L, 9, None), 6, r"JOINT knee: no CHANNELS")
    assert_format_error(tmp_path, edit(L, 12, "      OFFSETT 0 -40 0"), 12, r"End Site: unexpected 'OFFSETT'")
    assert_format_error(tmp_path, edit(L, 9, "    CHANNELS 2 Xposition Xposition"), 9, r"Xposition listed twice")
    assert_format_error(tmp_path, edit(L, 9, "    CHANNELS 2 Xrotation Zrotation Yrotation"), 9,
                        r"count 2 does not match the 3 channel names")
    assert_format_error(tmp_path, edit(L, 8, "    OFFSET 0 -40 0 1"), 8, r"expected 3 numbers, found more")
    assert_format_error(tmp_path, edit(L, 26, "Frame: 2"), 26, r"Frames:")
    assert_format_error(tmp_path, edit(L, 2, "ROOT"), 2, r"ROOT: missing joint name")
    assert_format_error(tmp_path, L[:24] + ["ROOT other", "{", "}"] + L[24:], 25, r"only one ROOT")


def test_error_missing_file(tmp_path):
    with pytest.raises(FormatError, match="cannot read"):
        parse_bvh(tmp_path / "nope.bvh")
