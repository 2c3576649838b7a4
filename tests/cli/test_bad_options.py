"""Bad options and unusable output paths: exit status 2 with one line, checked before any work;
a finished result is never lost; ``--debug`` shows the traceback.

Run through :func:`totalcap.cli.main` with pytest's ``capsys``. The tests run as root, where a
read-only mode does not stop writes: unwritable places are a path under a regular file,
``/proc`` (no regular file can be created there) and ``os.access`` patched to say no.
"""
import json
import os

import pytest

from totalcap.cli import main
from totalcap.sim.core import outputs
from totalcap.sim.core.errors import UserError


def _run(argv, capsys):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert ": error: " in lines[0], err
    return lines[0]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 6-frame synthetic dataset (1 subject, walking2, 32x18 mattes) written by the CLI."""
    root = tmp_path_factory.mktemp("tiny") / "data"
    assert main(["generate", "--motions", "procedural", "--sequences", "walking2", "--subjects", "1",
                 "--max-frames", "6", "--resolution", "32x18", "--out", str(root), "--no-progress"]) == 0
    return root


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "-1", "0", "1e400", "abc", ""])
@pytest.mark.parametrize("command", ["generate", "motions", "demo"])
def test_seconds_must_be_a_positive_finite_number(tmp_path, capsys, command, value):
    argv = {"generate": ["generate", "--motions", "procedural", "--out", str(tmp_path / "o")],
            "motions": ["motions", "--out", str(tmp_path / "o")],
            "demo": ["demo", "--out", str(tmp_path / "o")]}[command]
    rc, out, err = _run(argv + [f"--seconds={value}"], capsys)
    assert rc == 2
    assert "--seconds" in _one_error_line(err)
    assert not (tmp_path / "o").exists()                 # refused before anything was written


@pytest.mark.parametrize("argv", [
    ["generate", "--motions", "procedural", "--subjects", "nan"],
    ["generate", "--motions", "procedural", "--subjects", "0"],
    ["generate", "--motions", "procedural", "--subjects", str(10**20)],
    ["generate", "--motions", "procedural", "--max-frames", "-5"],
    ["generate", "--motions", "procedural", "--workers", "0"],
    ["generate", "--motions", "procedural", "--workers", "inf"],
    ["generate", "--motions", "procedural", "--resolution", "0x0"],
    ["generate", "--motions", "procedural", "--resolution", "99999999x99999999"],
    ["generate", "--motions", "procedural", "--seed", "-1"],
    ["generate", "--motions", "procedural", "--seed", str(2**64)],
    ["generate", "--motions", "procedural", "--first-subject", "0"],
    ["motions", "--height", "nan"],
    ["demo", "--workers", "-1"],
    ["demo", "--subjects", "1.5"],
])
def test_numeric_options_are_checked_by_argparse(tmp_path, capsys, argv):
    rc, out, err = _run(argv + ["--out", str(tmp_path / "o")], capsys)
    assert rc == 2
    line = _one_error_line(err)
    assert f"argument {argv[-2]}" in line and "--help" in line
    assert not (tmp_path / "o").exists()


# -- outputs checked before the work --------------------------------------------------------
def _out_commands(tmp_path, tiny, out):
    """Every command with a folder output, with ``out`` as that folder."""
    bvh = tiny / "S1" / "walking2" / "walking2_ZXY_Yup.bvh"
    xmap = tmp_path / "map.txt"
    xmap.write_text("Pelvis a.txt\n")
    return [
        ["generate", "--motions", "procedural", "--out", out],
        ["motions", "--out", out],
        ["demo", "--out", out],
        ["train", "--data", str(tiny), "--out", out],
        ["study", "--data", str(tiny), "--what", "cameras", "--out", out],
        ["mattes", "--video", str(tiny), "--out", out],
        ["import-xsens", "--map", str(xmap), "--out", out, str(bvh)],
        ["pvh", "--data", str(tiny), "--subject", "S1", "--seq", "walking2", "--frame", "0", "--out",
         out + "/vol.npz"],
    ]


@pytest.mark.parametrize("where", ["under_a_file", "is_a_file", "proc", "no_access"])
def test_every_output_option_is_checked_before_the_work(tmp_path, tiny, capsys, monkeypatch, where):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    out = {"under_a_file": str(blocker / "sub"), "is_a_file": str(blocker), "proc": "/proc/totalcap_out",
           "no_access": str(tmp_path / "ro" / "out")}[where]
    if where == "no_access":
        (tmp_path / "ro").mkdir()
        real = os.access
        monkeypatch.setattr(outputs.os, "access",
                            lambda p, mode, **k: False if str(p) == str(tmp_path / "ro") else real(p, mode, **k))
    for argv in _out_commands(tmp_path, tiny, out):
        if where == "is_a_file" and argv[0] == "pvh":
            continue                                      # pvh --out names a file: covered below
        rc, _, err = _run(argv, capsys)
        assert rc == 2, (argv, err)
        line = _one_error_line(err)
        assert "--out" in line, line
        assert {"under_a_file": "is a file, not a folder", "is_a_file": "is not a folder",
                "proc": "cannot write in /proc", "no_access": "permission denied"}[where] in line, line
    assert blocker.read_text() == "x"
    assert not (tmp_path / "ro" / "out").exists()


def test_pvh_out_naming_a_folder(tmp_path, tiny, capsys):
    (tmp_path / "vol.npz").mkdir()
    rc, _, err = _run(["pvh", "--data", str(tiny), "--subject", "S1", "--seq", "walking2", "--frame", "0",
                       "--out", str(tmp_path / "vol")], capsys)
    assert rc == 2 and "is a folder, not a file name" in _one_error_line(err)


@pytest.mark.parametrize("where", ["folder", "under_a_file", "proc", "empty"])
def test_evaluate_json_checked_before_the_run(tmp_path, tiny, capsys, monkeypatch, where):
    """--json naming a folder or an unwritable path fails at once: evaluate() never runs."""
    import totalcap.estimator.evaluate as ev

    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: pytest.fail("the run started"))
    (tmp_path / "f").write_text("x")
    js = {"folder": str(tmp_path), "under_a_file": str(tmp_path / "f" / "r.json"), "proc": "/proc/r.json",
          "empty": ""}[where]
    rc, out, err = _run(["evaluate", "--data", str(tiny), "--json", js, "--quiet"], capsys)
    assert rc == 2 and "--json" in _one_error_line(err)


def test_a_result_is_never_lost(tmp_path, tiny, capsys, monkeypatch):
    """Writing the JSON fails at the end (the disk filled up): the table is printed, the JSON goes
    to a file beside the one asked for, the message says where, exit status 2."""
    want = tmp_path / "results.json"

    def full_disk(path, text):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(outputs, "atomic_write_text", full_disk)
    rc, out, err = _run(["evaluate", "--data", str(tiny), "--json", str(want), "--quiet"], capsys)
    assert rc == 2
    assert "Fused-DL" in out and "MPJPE" in out                       # the table was printed
    line = _one_error_line(err)
    assert "No space left on device" in line
    saved = [p for p in tmp_path.iterdir() if p.name.startswith("results.unsaved-")]
    assert len(saved) == 1 and str(saved[0]) in line and not want.exists()
    doc = json.loads(saved[0].read_text())
    assert doc["frames"] == 6 and doc["mpjpe_mm"]["imu"]["mean"] > 0


def test_fallback_goes_elsewhere_when_the_folder_itself_fails(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    where, why = outputs.write_text_or_fallback(tmp_path / "gone" / "x" / "r.json", "{}\n")
    assert why is None and where == tmp_path / "gone" / "x" / "r.json"           # a missing folder is made
    (tmp_path / "blk").write_text("")
    where, why = outputs.write_text_or_fallback(tmp_path / "blk" / "r.json", "{}\n")
    assert why and where.parent == tmp_path and where.read_text() == "{}\n"     # the working folder


def test_check_helpers_create_nothing(tmp_path):
    target = tmp_path / "a" / "b" / "c"
    assert outputs.check_output_dir(target) == target
    assert outputs.check_output_file(target / "r.json", "--json") == target / "r.json"
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(UserError, match="--json .*: is a folder"):
        outputs.check_output_file(tmp_path, "--json")


# -- messages ---------------------------------------------------------------------------------
def test_unknown_subject_lists_the_subjects(tiny, capsys):
    rc, _, err = _run(["evaluate", "--data", str(tiny), "--subjects", "S9", "--split", "all", "--quiet"], capsys)
    line = _one_error_line(err)
    assert rc == 2 and "no subject S9" in line and "subjects there: S1" in line and "--split all" not in line


def test_no_test_sequence_advises_split_all(tmp_path, capsys):
    root = tmp_path / "d"
    assert main(["generate", "--motions", "procedural", "--sequences", "walking1", "--subjects", "1",
                 "--max-frames", "2", "--resolution", "16x9", "--out", str(root), "--no-progress"]) == 0
    capsys.readouterr()
    rc, _, err = _run(["evaluate", "--data", str(root), "--quiet"], capsys)
    line = _one_error_line(err)
    assert rc == 2 and "'test' split" in line and "walking1" in line and "try --split all" in line


def test_debug_shows_the_traceback_of_a_user_error(tmp_path, capsys):
    argv = ["evaluate", "--data", str(tmp_path / "missing")]
    rc, _, err = _run(argv, capsys)
    assert rc == 2 and "not a directory" in _one_error_line(err)
    with pytest.raises(UserError, match="not a directory"):
        main(["--debug"] + argv)


def test_an_unexpected_exception_keeps_its_traceback(tmp_path, monkeypatch):
    """A bug is not dressed up as a user error: it propagates (Python prints the traceback)."""
    import totalcap.cli.commands.motions as mot

    monkeypatch.setattr(mot, "run", lambda args: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        main(["motions", "--out", str(tmp_path / "o")])


def test_help_and_version_return_zero(capsys):
    assert main(["--version"]) == 0
    assert main(["generate", "--help"]) == 0
    assert "--seconds" in capsys.readouterr().out
