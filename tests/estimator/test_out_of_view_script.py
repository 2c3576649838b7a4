"""``scripts/out_of_view.py``: its walks leave the built-in rig's views, its means are frame-weighted,
and it fails with one line on a missing model or folder (``pytest -q tests/estimator/test_out_of_view_script.py``,
~20 s)."""
import numpy as np
import pytest

from tests.conftest import load_script


@pytest.fixture(scope="module")
def oov():
    return load_script("out_of_view")


def test_walks_leave_the_views(oov, tmp_path):
    """The oracle of the script on the motions' own joints (the default 1.75 m skeleton, before
    retargeting): the built-in rig at 320x180, 6 of 8 views, paths centred as ``generate`` does.
    Every walk has frames with the body mostly out of view (measured 176, 237, 225), and each walk
    stays in view most of the time."""
    from totalcap.estimator.imu_root import visual_trust
    from totalcap.sim.formats.bvh import read_bvh
    from totalcap.sim.studio.rig import default_rig

    cams = default_rig(320, 180)
    for p in oov.make_motions(tmp_path):
        m = read_bvh(p)
        xy = m.root_pos[:, :2]
        m.root_pos[:] -= np.r_[0.5 * (xy.min(0) + xy.max(0)), 0.0]
        trusted, _ = visual_trust(m.fk()[0], cams, 6)
        assert 80 < (~trusted).sum() < 0.5 * len(trusted), p.name
    before = {p: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    oov.make_motions(tmp_path)                                  # resumable: existing files are kept
    assert before == {p: p.stat().st_mtime_ns for p in tmp_path.iterdir()}


def test_overall_is_frame_weighted(oov):
    def s(a, n):
        return {"count": n, "rows": {r: {"abs_mm": a, "rel_mm": a / 10, "frames": n} for r in oov.ROWS}}

    seqs = {k: {"imu_only": s(a, n), "true_out": s(a, n), "no_vision": {m: s(a, n) for m in oov.IMU_ROOTS}}
            for k, a, n in (("S4/w1", 10.0, 100), ("S4/w2", 40.0, 300))}
    doc = oov.overall(seqs)
    assert doc["no_vision"]["hold"]["rows"]["fused_dl"] == {"abs_mm": 32.5, "rel_mm": 3.2, "frames": 400}
    assert doc["imu_only"]["count"] == 400
    assert "| all | 400 |" in oov.table({"sequences": seqs, "overall": doc})


def test_errors_are_one_line(oov, tmp_path, capsys):
    assert oov.main(["--data", str(tmp_path), "--model", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "no model" in err and err.count("\n") == 1
    assert oov.main(["--data", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert oov.main(["--data", str(tmp_path)]) == 2
    assert "no TotalCapture sequence" in capsys.readouterr().err
