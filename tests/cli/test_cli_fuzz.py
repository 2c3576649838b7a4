"""A fast fuzz over every ``totalcap`` subcommand's options: each bad value exits 2 with one line.

For every command a cheap base command line (a 6-frame, 32x18 dataset, 2-frame caps) has one
option replaced by a bad value: nan, inf, negative, zero, huge numbers, empty strings, paths
that do not exist, a regular file where a folder is expected, a folder where a file is. The
oracle: status 2, one line on stderr with ``error:``, no traceback, and nothing written under
the command's output (not even an empty folder). The numeric options are also fuzzed property-based (hypothesis,
derandomized): any value outside the option's documented range, or not finite, is refused.
"""
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from totalcap.cli import COMMANDS, main

HUGE = "1" + "0" * 30
NUMBERS_BAD = ["nan", "inf", "-inf", "-1", HUGE, "-" + HUGE, "", "abc", "1e400"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzz")
    data = base / "data"
    assert main(["generate", "--motions", "procedural", "--sequences", "walking2", "--subjects", "1",
                 "--max-frames", "6", "--resolution", "32x18", "--out", str(data), "--no-progress"]) == 0
    (base / "file.txt").write_text("not what you think\n")
    (base / "folder").mkdir()
    (base / "map.txt").write_text("Pelvis a.txt\n")
    return base


def _paths(env, out):
    return {"DATA": str(env / "data"), "FILE": str(env / "file.txt"), "FOLDER": str(env / "folder"),
            "MISSING": str(env / "does" / "not" / "exist"), "OUT": str(out),
            "BVH": str(env / "data" / "S1" / "walking2" / "walking2_ZXY_Yup.bvh"), "MAP": str(env / "map.txt")}


# command -> base argv (placeholders in capitals), then option -> bad values
BASE = {
    "demo": ["demo", "--out", "OUT"],
    "motions": ["motions", "--out", "OUT", "--seconds", "3.5", "--only", "walking1"],
    "inspect": ["inspect", "BVH"],
    "generate": ["generate", "--motions", "procedural", "--sequences", "walking1", "--subjects", "1",
                 "--max-frames", "2", "--resolution", "16x9", "--out", "OUT", "--no-progress"],
    "import-xsens": ["import-xsens", "--map", "MAP", "--out", "OUT", "FILE"],
    "pvh": ["pvh", "--data", "DATA", "--subject", "S1", "--seq", "walking2", "--frame", "0", "--out", "OUT/v.npz",
            "--voxel", "0.2"],
    "mattes": ["mattes", "--video", "DATA", "--out", "OUT", "--no-progress"],
    "train": ["train", "--data", "DATA", "--out", "OUT", "--quiet"],
    "evaluate": ["evaluate", "--data", "DATA", "--quiet"],
    "study": ["study", "--data", "DATA", "--what", "cameras", "--out", "OUT", "--quiet"],
    "view": ["view", "DATA", "--sequence", "S1/walking2", "--images", "none", "--out", "OUT/v.rrd"],
    "capture": ["capture", "--data", "DATA", "--out", "OUT", "--rows", "imu", "--format", "npz", "--quiet"],
    "replay": ["replay", "--data", "DATA", "--out", "OUT", "--resolution", "16x9"],
    "fidelity": ["fidelity", "--data", "DATA", "--sim", "DATA", "--png", "OUT/f.png"],
}
OUT_OPTS = ["MISSING/../FILE/sub", "FILE", "/proc/totalcap"]   # under a regular file, a file, unwritable
BAD = {
    "demo": {"--seed": NUMBERS_BAD, "--subjects": NUMBERS_BAD + ["0"], "--seconds": NUMBERS_BAD + ["0"],
             "--workers": NUMBERS_BAD + ["0"], "--out": ["FILE", "FILE/x", "/proc/x"],
             "--model": ["", "MISSING", "FILE", "FOLDER"]},
    "motions": {"--seed": NUMBERS_BAD, "--seconds": NUMBERS_BAD + ["0", "1"], "--height": NUMBERS_BAD + ["0", "7"],
                "--only": ["", "walking9"], "--out": ["FILE", "FILE/x", "/proc/x"]},
    "inspect": {"FILE.bvh": ["", "MISSING", "FOLDER", "FILE"], "--unit": NUMBERS_BAD + ["0"],
                "--up": ["", "w", "nan"], "--map": ["", "MISSING", "FOLDER", "FILE"], "--shape": ["", "giant"]},
    "generate": {"--subjects": NUMBERS_BAD + ["0"], "--seed": NUMBERS_BAD,
                 "--max-frames": [v for v in NUMBERS_BAD if v != HUGE] + ["0"],
                 "--seconds": NUMBERS_BAD + ["0"], "--workers": NUMBERS_BAD + ["0"],
                 "--first-subject": NUMBERS_BAD + ["0"], "--resolution": ["", "0x0", "nanxnan", "-5x5", HUGE + "x9"],
                 "--rig": ["", "MISSING", "FOLDER", "FILE"], "--motions": ["", "MISSING", "FILE", "FOLDER"],
                 "--sequences": ["", ",", "walking9"], "--out": ["FILE", "FILE/x", "/proc/x"],
                 "--imu-noise": ["", "bogus", "FILE", "FOLDER"]},
    "import-xsens": {"--fps": NUMBERS_BAD + ["0"], "--max-gap": NUMBERS_BAD + ["0"],
                     "--input-fps": NUMBERS_BAD + ["0"], "--map": ["", "MISSING", "FOLDER"],
                     "--subject": ["", "X"], "--seq": ["", "Bad_Name"], "--out": ["FILE", "FILE/x", "/proc/x"],
                     "FILES": ["", "MISSING", "FOLDER"]},
    "pvh": {"--frame": NUMBERS_BAD + ["999999"], "--voxel": NUMBERS_BAD + ["0", "0.00001"],
            "--size": NUMBERS_BAD + ["0"], "--min-views": NUMBERS_BAD + ["0"], "--drop-worst": NUMBERS_BAD,
            "--data": ["", "MISSING", "FILE"], "--subject": ["", "S9"], "--seq": ["", "walking9"],
            "--cameras": ["", "cam99"], "--device": ["", "bogus", "cuda:99"],
            "--out": ["FOLDER", "FILE/x.npz", "/proc/x.npz", ""]},
    "mattes": {"--samples": NUMBERS_BAD + ["0"], "--scale": NUMBERS_BAD + ["0", "2"],
               "--threshold": NUMBERS_BAD + ["0"], "--shadow-min": NUMBERS_BAD + ["0", "1"],
               "--workers": NUMBERS_BAD + ["0"], "--video": ["", "MISSING", "FILE", "FOLDER"],
               "--cameras": ["", "x", "nan"], "--subject": ["", "S9"], "--background": ["", "MISSING", "5:2x"],
               "--out": ["FILE", "FILE/x", "/proc/x"]},
    "train": {"--seed": NUMBERS_BAD, "--data": ["", "MISSING", "FILE"], "--config": ["", "MISSING", "FOLDER", "FILE"],
              "--device": ["", "bogus", "cuda:99"], "--cnn-from": ["", "MISSING", "FILE", "FOLDER"],
              "--cnn-init": ["MISSING", "FILE"], "--out": ["FILE", "FILE/x", "/proc/x"]},
    "evaluate": {"--data": ["", "MISSING", "FILE"], "--model": ["", "MISSING", "FILE", "FOLDER"],
                 "--cameras": ["", "99", "cam0", ","], "--subjects": ["", "S9", ","], "--split": ["", "train"],
                 "--align": ["", "middle"], "--floor-contact": ["", "maybe"], "--views": NUMBERS_BAD + ["0", "3"],
                 "--json": ["FOLDER", "FILE/x.json", "/proc/x.json", ""]},
    "study": {"--data": ["", "MISSING", "FILE"], "--model": ["", "MISSING", "FILE"], "--what": ["", "nothing"],
              "--levels": ["", "nan", "inf", "-1", "a,b", "0", HUGE], "--epochs-scale": NUMBERS_BAD + ["0"],
              "--max-frames": [v for v in NUMBERS_BAD if v != HUGE] + ["0"], "--train-data": ["", "MISSING", "FILE"],
              "--device": ["", "bogus"], "--split": ["", "x"], "--out": ["FILE", "FILE/x", "/proc/x"]},
    "view": {"DIR": ["", "MISSING", "FILE"], "--sequence": ["", "S9/walking2", "walking2", "S1/walking9", "/"],
             "--capture": ["", "MISSING", "FILE", "FOLDER"], "--images": ["", "all"], "--align": ["", "middle"],
             "--image-step": NUMBERS_BAD + ["0"], "--out": ["FOLDER", "FILE/x.rrd", "/proc/x.rrd", ""]},
    "capture": {"--data": ["", "MISSING", "FILE"], "--model": ["", "MISSING", "FILE", "FOLDER"],
                "--subjects": ["", "S9", ","], "--sequences": ["", "walking9", ","], "--rows": ["", ",", "nope"],
                "--format": ["", ",", "fbx"], "--cameras": ["", "99", "cam0"], "--align": ["", "middle"],
                "--device": ["", "bogus", "cuda:99"], "--video": [""], "--out": ["FILE", "FILE/x", "/proc/x"]},
    "replay": {"--data": ["", "MISSING", "FILE"], "--out": ["FILE", "FILE/x", "/proc/x"], "--seed": NUMBERS_BAD,
               "--resolution": ["", "0x0", "nanxnan"], "--imu-noise": ["", "bogus", "FILE", "FOLDER"],
               "--matte-noise": ["", "loud"], "--subjects": ["", "S9", ","], "--sequences": ["", "walking9", ","]},
    "fidelity": {"--data": ["", "MISSING", "FILE"], "--sim": ["", "MISSING", "FILE"],
                 "--json": ["FOLDER", "FILE/x.json", "/proc/x.json", ""], "--fit": ["FOLDER", "FILE/x.json", ""],
                 "--png": ["FOLDER", "FILE/x.png", "/proc/x.png", ""], "--subjects": ["", "S9", ","],
                 "--sequences": ["", "walking9", ","]},
}


def _argv(env, out, command, option, value):
    p = _paths(env, out)
    sub = lambda a: next((a.replace(k, v, 1) for k, v in p.items() if a.startswith(k)), a)
    argv = [sub(a) for a in BASE[command]]
    value = sub(value)
    if not option.startswith("-"):                                   # the positional argument
        pos = {"inspect": 1, "import-xsens": len(argv) - 1, "view": 1}[command]
        argv[pos] = value
    elif option in argv:
        argv[argv.index(option) + 1] = value
    else:
        argv += [option, value]
    return argv


CASES = [(c, o, v) for c, opts in BAD.items() for o, vals in opts.items() for v in vals]


def test_every_command_is_fuzzed():
    assert set(BAD) == set(COMMANDS) == set(BASE)


def _check(argv, capsys, out):
    rc = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2, (argv, rc, err)
    assert len(lines) == 1 and "Traceback" not in err and ": error: " in lines[0], (argv, err)
    left = sorted(str(f) for f in out.rglob("*")) if out.exists() else []
    assert not out.exists(), (argv, left)                            # refused before making anything


@pytest.mark.parametrize("command,option,value", CASES, ids=[f"{c} {o}={v[:12]}" for c, o, v in CASES])
def test_bad_value_exits_2_with_one_line(env, tmp_path, capsys, command, option, value):
    out = tmp_path / "out"
    _check(_argv(env, out, command, option, value), capsys, out)


# -- property-based: any value outside an option's range --------------------------------------
# (command, option, lowest valid, highest valid, integer?)
RANGES = [
    ("generate", "--subjects", 1, 999, True), ("generate", "--seed", 0, 2**32 - 1, True),
    ("generate", "--max-frames", 1, None, True), ("generate", "--workers", 1, 1024, True),
    ("generate", "--seconds", 0.0, 86400.0, False), ("generate", "--first-subject", 1, 999, True),
    ("motions", "--seconds", 3.0, 86400.0, False), ("demo", "--seconds", 0.0, 86400.0, False),
    ("pvh", "--frame", 0, None, True), ("pvh", "--voxel", 0.0, None, False),
    ("mattes", "--scale", 0.0, 1.0, False), ("mattes", "--samples", 1, 100000, True),
    ("evaluate", "--views", 1, 8, True), ("study", "--epochs-scale", 0.0, 1000.0, False),
]


def _outside(lo, hi, integer):
    below = st.integers(max_value=int(lo) - 1) if integer else \
        st.floats(max_value=lo, allow_nan=False, allow_infinity=True)
    parts = [below, st.sampled_from(["nan", "inf", "-inf", "", " ", "1.5x"])]
    if hi is not None:
        parts.append(st.integers(min_value=int(hi) + 1) if integer else
                     st.floats(min_value=hi, allow_nan=False).filter(lambda x: x > hi))
    return st.one_of(*parts).map(lambda v: v if isinstance(v, str) else repr(v))


@pytest.mark.parametrize("command,option,lo,hi,integer", RANGES, ids=[f"{c} {o}" for c, o, *_ in RANGES])
def test_out_of_range_numbers_are_refused(env, tmp_path, capsys, command, option, lo, hi, integer):
    out = tmp_path / "out"

    @settings(max_examples=8, derandomize=True, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(value=_outside(lo, hi, integer))
    def one(value):
        if not integer and value not in ("nan", "inf", "-inf", "", " ", "1.5x"):
            v = float(value)
            if math.isfinite(v) and lo < v and (hi is None or v <= hi):
                return                                               # inside the range after all
        _check(_argv(env, out, command, option, f"{value}"), capsys, out)

    one()
