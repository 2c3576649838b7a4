"""ASF/AMC reading (totalcap.sim.formats.asf_amc): a hand-written 3-bone pair against hand-computed
joint positions; a CMU-named skeleton written by the test, detected and retargeted like a BVH;
``inspect`` and ``generate`` on AMC files; malformed files named by line."""
import json

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, UserError
from totalcap.sim.formats.asf_amc import asf_beside, parse_asf_amc, read_asf_amc, read_motion_file

ASF = """# hand-written test skeleton
:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  three bones, Y up
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name lfemur
    direction 0 -1 0
    length 9
    axis 0 0 90 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
    id 2
    name ltibia
    direction 0 -1 0
    length 9
    axis 0 0 0 XYZ
    dof rx
  end
  begin
    id 3
    name lowerback
    direction 0 2 0
    length 4.5
    axis 0 0 0 XYZ
    dof rx ry rz
  end
:hierarchy
  begin
    root lfemur lowerback
    lfemur ltibia
  end
"""

AMC = """#!OML:ASF t.asf
:FULLY-SPECIFIED
:DEGREES
1
root 0 18 0 0 0 0
lfemur 0 0 0
ltibia 0
lowerback 0 0 0
2
root 0 18 0 0 0 0
lfemur 0 90 0
ltibia 0
lowerback 0 0 0
3
root 1 18 2 0 90 0
lfemur 0 0 0
ltibia 90
lowerback 0 0 0
"""

# Hand-computed, file units and axes (Y up). Frame 2: lfemur's frame is turned 90° about Z
# (axis 0 0 90), so its ry = 90° turns about world -X: the thigh (0,-1,0) points to +Z.
# Frame 3: the root turned 90° about Y, the knee bent 90° about X: R_y(90) R_x(90) (0,-1,0) = (-1,0,0).
EXPECTED = {   # joint: (frame 1, frame 2, frame 3)
    "root": [(0, 18, 0), (0, 18, 0), (1, 18, 2)],
    "lfemur": [(0, 18, 0), (0, 18, 0), (1, 18, 2)],
    "ltibia": [(0, 9, 0), (0, 18, 9), (1, 9, 2)],
    "ltibia_End": [(0, 0, 0), (0, 18, 18), (-8, 9, 2)],
    "lowerback": [(0, 18, 0), (0, 18, 0), (1, 18, 2)],
    "lowerback_End": [(0, 22.5, 0), (0, 22.5, 0), (1, 22.5, 2)],
}


@pytest.fixture
def pair(tmp_path):
    (tmp_path / "t.asf").write_text(ASF)
    (tmp_path / "t.amc").write_text(AMC)
    return tmp_path / "t.asf", tmp_path / "t.amc"


def test_hand_written_pair_gives_hand_computed_positions(pair):
    bvh, unit = parse_asf_amc(*pair)
    assert unit == pytest.approx(0.0254 / 0.45)
    assert bvh.names == tuple(EXPECTED) and bvh.end_sites == ("ltibia_End", "lowerback_End")
    assert bvh.frame_time == pytest.approx(1 / 120)
    pos = bvh.fk()
    for j, n in enumerate(bvh.names):
        np.testing.assert_allclose(pos[:, j], np.array(EXPECTED[n], float), atol=1e-9, err_msg=n)
    # as a Motion: metres, Z up (the file's Y up), the CMU unit
    m = read_asf_amc(*pair)
    assert m.meta["format"] == "asf_amc" and m.meta["up_axis"] == "y" and m.fps == 120.0
    A = cv.up_axis_to_zup("y")
    want = np.array([EXPECTED[n] for n in bvh.names], float).transpose(1, 0, 2) @ A.T * unit
    np.testing.assert_allclose(m.fk()[0], want, atol=1e-9)


def test_asf_found_beside_the_amc(pair, tmp_path):
    asf, amc = pair
    assert asf_beside(amc) == asf
    sub = tmp_path / "86"
    sub.mkdir()
    (sub / "86.asf").write_text(ASF)
    (sub / "86_01.amc").write_text(AMC)
    assert asf_beside(sub / "86_01.amc") == sub / "86.asf"
    np.testing.assert_allclose(read_motion_file(sub / "86_01.amc").fk()[0], read_asf_amc(*pair).fk()[0])
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "x.amc").write_text(AMC)
    with pytest.raises(UserError, match="no ASF"):
        asf_beside(lone / "x.amc")


def test_hdm05_layout_two_skeletons_and_a_latin1_comment(pair, tmp_path):
    """HDM05 keeps several actors' skeletons in one folder (HDM_mm.asf, HDM_tr.asf) and names
    each clip after its actor; some AMC headers name a folder in Latin-1 ("für")."""
    for actor in ("HDM_mm", "HDM_tr"):
        (tmp_path / f"{actor}.asf").write_text(ASF)
    amc = tmp_path / "HDM_tr_grabHighR_025_120.amc"
    amc.write_bytes(AMC.replace("#!OML:ASF t.asf", "#!OML:ASF X:\\f\u00fcr Bonn\\t.asf").encode("latin-1"))
    assert b"\xfc" in amc.read_bytes()
    assert asf_beside(amc) == tmp_path / "HDM_tr.asf"
    np.testing.assert_allclose(read_motion_file(amc).fk()[0], read_asf_amc(*pair).fk()[0])
    with pytest.raises(UserError, match="several .asf"):
        asf_beside(tmp_path / "other_01.amc")


@pytest.mark.parametrize("where,old,new,field", [
    ("asf", "length 9\n    axis 0 0 90", "length -9\n    axis 0 0 90", "length"),
    ("asf", "direction 0 -1 0\n    length 9\n    axis 0 0 90", "direction 0 0 0\n    length 9\n    axis 0 0 90",
     "direction"),
    ("asf", "lfemur ltibia", "lfemur knee", "unknown bone"),
    ("asf", "dof rx\n", "dof rx l\n", "dof"),
    ("asf", "axis 0 0 0 XYZ\n    dof rx\n", "axis 0 0 0 XYY\n    dof rx\n", "order"),
    ("amc", "2\nroot", "4\nroot", "consecutive"),
    ("amc", "ltibia 90", "ltibia 90 1", "expected 1 numbers"),
    ("amc", "ltibia 90", "shin 90", "unknown bone"),
    ("amc", "ltibia 90", "ltibia x", "not a number"),
    ("amc", "ltibia 90", "ltibia nan", "NaN"),
])
def test_malformed_files_name_the_line(pair, where, old, new, field):
    """Each error names the file and the line that was changed."""
    asf, amc = pair
    f = asf if where == "asf" else amc
    text = f.read_text()
    assert old in text
    bad = text.replace(old, new, 1)
    f.write_text(bad)
    line = next(i for i, (a, b) in enumerate(zip(text.splitlines(), bad.splitlines()), 1) if a != b)
    with pytest.raises(FormatError, match=field) as e:
        parse_asf_amc(asf, amc)
    assert e.value.line == line and e.value.path == str(f)


# ---------------------------------------------------------------------------
# a CMU-named skeleton (bone names, directions roughly those of the CMU ASF files), Y up, facing +Z
# ---------------------------------------------------------------------------
def _cmu_bones():
    """``[(name, parent, direction, length, axis, dof)]`` of a CMU-like T-pose skeleton (x: left)."""
    out = [("lowerback", "root", (0, 1, 0), 2.0, (0, 0, 0), "rx ry rz"),
           ("upperback", "lowerback", (0, 1, 0), 2.0, (0, 0, 0), "rx ry rz"),
           ("thorax", "upperback", (0, 1, 0), 2.0, (0, 0, 0), "rx ry rz"),
           ("lowerneck", "thorax", (0, 1, 0), 1.5, (0, 0, 0), "rx ry rz"),
           ("upperneck", "lowerneck", (0, 1, 0), 1.5, (0, 0, 0), "rx ry rz"),
           ("head", "upperneck", (0, 1, 0), 1.5, (0, 0, 0), "rx ry rz")]
    for s, x in (("l", 1.0), ("r", -1.0)):
        out += [(f"{s}hipjoint", "root", (x, -1, 0.3), 2.4, (0, 0, 0), ""),
                (f"{s}femur", f"{s}hipjoint", (0.34 * x, -0.94, 0), 7.0, (0, 0, 20 * x), "rx ry rz"),
                (f"{s}tibia", f"{s}femur", (0.34 * x, -0.94, 0), 7.2, (0, 0, 20 * x), "rx"),
                (f"{s}foot", f"{s}tibia", (0.1 * x, -0.3, 0.95), 2.2, (-90, 7 * x, 20 * x), "rx rz"),
                (f"{s}toes", f"{s}foot", (0, 0, 1), 1.1, (-90, 0, 0), "rx"),
                (f"{s}clavicle", "thorax", (x, 0.1, 0), 3.5, (0, 0, -20 * x), "ry rz"),
                (f"{s}humerus", f"{s}clavicle", (x, 0, 0), 5.0, (0, 0, 90 * x), "rx ry rz"),
                (f"{s}radius", f"{s}humerus", (x, 0, 0), 3.5, (0, 0, 90 * x), "rx"),
                (f"{s}wrist", f"{s}radius", (x, 0, 0), 1.8, (0, 0, 90 * x), "ry"),
                (f"{s}hand", f"{s}wrist", (x, 0, 0), 0.7, (0, 0, 90 * x), "rx rz"),
                (f"{s}fingers", f"{s}hand", (x, 0, 0), 0.6, (0, 0, 90 * x), "rx"),
                (f"{s}thumb", f"{s}hand", (0.7 * x, 0, 0.7), 0.7, (0, 0, 90 * x), "rx rz")]
    return out


def _write_cmu(tmp_path, T=8, seed=0):
    bones = _cmu_bones()
    blocks = []
    for i, (n, _, d, ln, ax, dof) in enumerate(bones, 1):
        blocks.append(f"  begin\n    id {i}\n    name {n}\n    direction {d[0]} {d[1]} {d[2]}\n    length {ln}\n"
                      f"    axis {ax[0]} {ax[1]} {ax[2]} XYZ\n" + (f"    dof {dof}\n" if dof else "") + "  end")
    kids = {}
    for n, p, *_ in bones:
        kids.setdefault(p, []).append(n)
    hier = "\n".join(f"    {p} {' '.join(c)}" for p, c in kids.items())
    asf = (":version 1.10\n:name VICON\n:units\n  mass 1.0\n  length 0.45\n  angle deg\n:root\n"
           "  order TX TY TZ RX RY RZ\n  axis XYZ\n  position 0 0 0\n  orientation 0 0 0\n:bonedata\n"
           + "\n".join(blocks) + f"\n:hierarchy\n  begin\n{hier}\n  end\n")
    rng = np.random.default_rng(seed)
    lines = [":FULLY-SPECIFIED", ":DEGREES"]
    for f in range(T):
        lines += [str(f + 1), f"root {0.5 * f:.4f} 17 {0.3 * f:.4f} {rng.normal(0, 5):.4f} {rng.normal(0, 20):.4f} 0"]
        for n, _, _, _, _, dof in bones:
            if dof:
                lines.append(f"{n} " + " ".join(f"{v:.4f}" for v in rng.normal(0, 15, len(dof.split()))))
    (tmp_path / "07.asf").write_text(asf)
    (tmp_path / "07_01.amc").write_text("\n".join(lines) + "\n")
    return tmp_path / "07.asf", tmp_path / "07_01.amc"


def test_cmu_asf_detected_and_retargeted(tmp_path):
    from totalcap.sim.core.topology import default_skeleton
    from totalcap.sim.studio.joint_maps import match_scheme
    from totalcap.sim.studio.retarget import retarget

    asf, amc = _write_cmu(tmp_path)
    src = read_motion_file(amc)
    assert src.meta["up_axis"] == "y" and src.meta["unit_m"] == pytest.approx(0.0254 / 0.45)
    m = match_scheme(src.skeleton)
    assert m.scheme == "cmu_asf" and m.usable and m.score == pytest.approx(1.0)
    tgt = default_skeleton(1.75)
    out, rep = retarget(src, tgt)
    assert rep.scheme == "cmu_asf" and rep.mapped["LeftUpLeg"] == "lfemur" and rep.mapped["LeftLeg"] == "ltibia"
    assert rep.composed["upperneck"] == "Neck" and rep.composed["lhipjoint"] == "LeftUpLeg"
    assert set(rep.dropped) == {"lthumb", "rthumb"}
    # the retargeted bones point where the source's do (the retargeter's contract)
    ps, _ = src.fk()
    pt, _ = out.fk()
    sn, tn = src.skeleton.names, tgt.names
    for a, b, sa, sb in (("LeftUpLeg", "LeftLeg", "lfemur", "ltibia"), ("LeftLeg", "LeftFoot", "ltibia", "lfoot"),
                         ("RightArm", "RightForeArm", "rhumerus", "rradius"), ("Neck", "Head", "lowerneck", "head")):
        u = pt[:, tn.index(b)] - pt[:, tn.index(a)]
        v = ps[:, sn.index(sb)] - ps[:, sn.index(sa)]
        cos = np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        assert cos.min() > 1 - 1e-9, (a, b)


def test_inspect_and_generate_read_amc(tmp_path, capsys):
    from totalcap.cli import main
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards

    asf, amc = _write_cmu(tmp_path)
    assert main(["inspect", str(amc), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["format"] == "asf_amc" and r["retargetable"] and r["scheme"] == "cmu_asf" and r["frames"] == 8
    assert r["fps"] == 120 and "lthumb" in r["unmapped"] and r["missing"] == ["Spine2"]
    assert main(["inspect", str(asf), "--amc", str(amc), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mapped"] == r["mapped"]
    assert main(["inspect", str(asf)]) == 2
    assert "--amc" in capsys.readouterr().err
    two = tmp_path / "two.bvh"
    two.write_text("HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation "
                   "Xrotation Yrotation\n JOINT b\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
                   "  End Site\n  {\n   OFFSET 0 5 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333333\n"
                   "0 0 0 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0\n")
    assert main(["inspect", str(two), "--json"]) == 0          # reported, though it cannot be retargeted
    r2 = json.loads(capsys.readouterr().out)
    assert r2["retargetable"] is False and "naming scheme" in r2["reason"] and r2["unmapped"] == ["a", "b"]
    assert r2["frames"] == 2 and r2["joints"] == ["a", "b", "b_End"] and "playback_max_error_mm" not in r2
    assert main(["inspect", str(two)]) == 0
    assert "cannot be retargeted" in capsys.readouterr().out
    shards, skipped = plan_shards(GenerateConfig(motions=(str(tmp_path),), out=str(tmp_path / "out")))
    assert {s.source for s in shards} == {str(amc)}
    assert len(skipped) == 1 and skipped[0]["source"] == str(two) and "cannot be retargeted" in skipped[0]["error"]


@pytest.mark.parametrize("which", ["asf", "amc"])
def test_mutated_files_give_a_result_or_a_format_error(tmp_path, which):
    """Mutated ASF or AMC text (tests/formats/test_fuzz_readers.py's mutations): a Motion or a
    UserError (FormatError included), never another exception or a numeric warning."""
    from hypothesis import given

    from tests.formats.test_fuzz_readers import FUZZ, MUTATIONS, check, mutate

    asf, amc = tmp_path / "t.asf", tmp_path / "t.amc"
    asf.write_text(ASF)
    amc.write_text(AMC)
    target = asf if which == "asf" else amc
    data = target.read_bytes()

    @FUZZ
    @given(MUTATIONS)
    def run(ops):
        check(lambda p: read_asf_amc(asf, amc), target, mutate(data, ops))

    run()
