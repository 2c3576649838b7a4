"""``totalcap inspect``: facts of a BVH file and its playback quality on the humanoid."""
import json

import numpy as np
import pytest

from totalcap.cli import main
from totalcap.sim.core import conventions as cv
from totalcap.sim.formats.bvh import write_bvh
from totalcap.cli.commands.inspect import inspect_bvh
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.topology import TC_JOINTS, default_skeleton

KEYS = {"joints", "frames", "fps", "unit_m", "up_axis", "mapped", "missing", "playback_max_error_mm",
        "ground_penetration_max_mm", "foot_skate_mm"}


def _walk_like(seconds=1.5, fps=30.0, height=1.68) -> Motion:
    """A TotalCapture-named motion on a 1.68 m subject: legs swinging, root moving forward."""
    sk = default_skeleton(height)
    t = np.arange(int(seconds * fps)) / fps
    rv = np.zeros((len(t), sk.num_joints, 3))
    ph = 2 * np.pi * 1.0 * t
    for side, s in (("Left", 1.0), ("Right", -1.0)):
        rv[:, sk.index(f"{side}UpLeg"), 1] = -0.35 * s * np.sin(ph)
        rv[:, sk.index(f"{side}Leg"), 1] = 0.3 * (1 + np.sin(ph + s * np.pi / 2))
        rv[:, sk.index(f"{side}Arm"), 0] = s * 1.2
    root = np.stack([1.2 * t, 0 * t, sk.offsets[0, 2] + 0.0 * t], 1)
    return Motion(sk, root, cv.rotvec_to_quat(rv), fps, "walk_like")


@pytest.fixture(scope="module")
def bvh_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("bvh") / "walk_like.bvh"
    write_bvh(p, _walk_like(), up="y", unit_m=0.01)
    return p


def test_inspect_json_on_written_bvh(bvh_file, capsys):
    assert main(["inspect", str(bvh_file), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert KEYS <= set(r)
    assert r["frames"] == 45 and r["fps"] == pytest.approx(30.0, rel=1e-5)
    assert r["unit_m"] == pytest.approx(0.01) and r["up_axis"] == "y"
    assert r["mapped"] == {j: j for j in TC_JOINTS} and r["missing"] == []
    assert set(TC_JOINTS) <= set(r["joints"])
    assert r["playback_max_error_mm"] < 1e-9           # measured 4.8e-13
    assert 0.0 <= r["ground_penetration_max_mm"] < 20.0
    assert r["playback_frames"] == 89          # 1.5 s resampled to 60 fps: 44 / 30 * 60 + 1


def test_inspect_overrides_and_text(bvh_file, capsys, tmp_path):
    # a wrong unit override is used as given (and reported as given)
    r = inspect_bvh(bvh_file, unit_m=0.02)
    assert r["unit_m"] == 0.02 and r["unit_given"] and not r["up_given"]
    # a user joint map that leaves the hands out: they are reported missing
    jmap = {j: j for j in TC_JOINTS if not j.endswith("Hand")}
    mp = tmp_path / "map.json"
    mp.write_text(json.dumps(jmap))
    assert main(["inspect", str(bvh_file), "--json", "--map", str(mp)]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["scheme"] == "user" and set(r["missing"]) == {"LeftHand", "RightHand"}
    assert main(["inspect", str(bvh_file)]) == 0
    out = capsys.readouterr().out
    assert "missing: none" in out and "MuJoCo vs FK max error" in out and "0.01 m per file unit" in out


def test_inspect_user_errors(bvh_file, tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "nope.bvh")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["inspect", str(bvh_file), "--up", "w"]) == 2
    assert main(["inspect", str(bvh_file), "--unit", "-1"]) == 2
    assert main(["inspect", str(bvh_file), "--shape", "giant"]) == 2
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    assert main(["inspect", str(bad)]) == 2
    assert "bad.bvh" in capsys.readouterr().err


def test_real_bvh_files_play_back(shared_bvh):
    """Every real BVH plays back with MuJoCo = FK (to float precision) and < 20 mm ground penetration."""
    r = inspect_bvh(shared_bvh)
    assert KEYS <= set(r)
    assert r["frames"] > 50 and r["fps"] in (pytest.approx(30.0, rel=1e-3), pytest.approx(120.0, rel=1e-3))
    assert len(r["mapped"]) >= 19
    assert r["playback_max_error_mm"] < 1e-9           # measured 3.2e-12
    assert r["ground_penetration_max_mm"] < 20.0
    assert 0.0 < r["foot_skate_mm"] < 100.0
    json.dumps(r)                                          # JSON-ready
