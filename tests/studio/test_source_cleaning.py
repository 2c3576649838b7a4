"""Source cleaning: each defect of a mocap export, put into a clean synthetic motion, is found
exactly and repaired (:mod:`totalcap.sim.studio.source_cleaning`)."""
from dataclasses import replace

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import default_skeleton
from totalcap.sim.studio.motions import GENERATORS
from totalcap.sim.studio.retarget import prepare_motion
from totalcap.sim.studio.source_cleaning import clean_source


@pytest.fixture(scope="module")
def walk():
    """A clean 6 s walk at 60 Hz (the procedural generator, a source like any other)."""
    return GENERATORS["walking"](default_skeleton(), np.random.default_rng(3), seconds=6.0, stops=False)


def _frames(m, idx):
    return replace(m, root_pos=m.root_pos[idx], local_quat=m.local_quat[idx])


def test_a_clean_motion_is_returned_as_it_is(walk):
    out, rep = clean_source(walk)
    assert out is walk and rep.clean and rep.kept == [0, walk.num_frames - 1]
    assert rep.lines() == [f"clean: frames 0-{walk.num_frames - 1} kept"]
    a, _ = prepare_motion(walk, default_skeleton(1.6))
    b, _ = prepare_motion(walk, default_skeleton(1.6), clean=False)
    np.testing.assert_array_equal(a.local_quat, b.local_quat)
    np.testing.assert_array_equal(a.root_pos, b.root_pos)
    assert a.meta["source_cleaning"]["clean"] and "source_cleaning" not in b.meta


def test_a_leading_reference_frame_is_trimmed(walk):
    """Xsens MVN: frame 0 is the reference pose at the origin (identity rotations), the motion
    starts 0.14 m and 90 deg of heading away."""
    turn = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    m = replace(walk, root_pos=walk.root_pos + [0.14, 0.0, 0.0],
                local_quat=walk.local_quat.copy())
    m.local_quat[:, 0] = cv.quat_mul(turn, m.local_quat[:, 0])
    ref_root = np.array([[0.0, 0.0, walk.root_pos[0, 2]]])
    ref_q = np.tile([1.0, 0.0, 0.0, 0.0], (1, walk.skeleton.num_joints, 1))
    src = replace(m, root_pos=np.vstack([ref_root, m.root_pos]), local_quat=np.concatenate([ref_q, m.local_quat]))
    out, rep = clean_source(src)
    assert rep.leading_trimmed == 1 and rep.teleports == [] and rep.outlier_frames == []
    assert rep.kept == [1, src.num_frames - 1] and out.meta["source_frames"] == rep.kept
    np.testing.assert_allclose(out.root_pos, m.root_pos, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(out.local_quat * m.local_quat, -1)), 1.0, atol=1e-12)


def test_a_teleport_splits_and_keeps_the_longest_part(walk):
    src = replace(walk, root_pos=walk.root_pos.copy())
    src.root_pos[250:] += [1.0, 0.0, 0.0]             # jumps after frame 249 and stays there
    out, rep = clean_source(src)
    assert rep.teleports == [249] and rep.parts == 2 and rep.kept == [0, 249]
    np.testing.assert_array_equal(out.root_pos, walk.root_pos[:250])
    assert any("split into 2 parts" in ln for ln in rep.lines())


def test_outlier_frames_are_bridged(walk):
    src = replace(walk, root_pos=walk.root_pos.copy())
    src.root_pos[200:203] += [0.0, 0.5, 0.0]           # out and back: frames 200-202
    out, rep = clean_source(src)
    assert rep.outlier_frames == [200, 201, 202] and rep.bridged == [[200, 202]] and rep.teleports == []
    assert out.num_frames == walk.num_frames
    # linear across 4 steps of a walking root (measured 0.43 mm from the true path)
    np.testing.assert_allclose(out.root_pos, walk.root_pos, atol=1e-3)


def test_nan_frames_are_bridged(walk):
    src = replace(walk, root_pos=walk.root_pos.copy(), local_quat=walk.local_quat.copy())
    src.local_quat[150:154, 5] = np.nan
    src.root_pos[152] = np.nan
    out, rep = clean_source(src)
    assert rep.nan_frames == [150, 151, 152, 153] and rep.bridged == [[150, 153]]
    assert np.all(np.isfinite(out.local_quat)) and np.all(np.isfinite(out.root_pos))
    ang = 2 * np.arccos(np.clip(np.abs(np.sum(out.local_quat * walk.local_quat, -1)), 0, 1))
    assert ang.max() < 0.08                             # rad (slerp over 5 steps of a walk; measured 0.042)


def test_held_frames_in_the_middle_are_bridged(walk):
    idx = np.arange(walk.num_frames)
    idx[200:205] = 199                                  # a dropout: frame 199 repeated 5 times
    out, rep = clean_source(_frames(walk, idx))
    assert rep.held_frames == [200, 201, 202, 203, 204] and rep.bridged == [[200, 204]]
    np.testing.assert_allclose(out.root_pos, walk.root_pos, atol=1.6e-3)     # m (measured 0.79 mm)


def test_a_held_frame_pattern_is_the_motions_own_rate(walk):
    """A 30 Hz motion written at 120 Hz, each frame four times: played at 30 Hz."""
    m30 = replace(_frames(walk, np.arange(0, walk.num_frames, 2)), fps=30.0)
    src = replace(_frames(m30, np.repeat(np.arange(m30.num_frames), 4)), fps=120.0)
    out, rep = clean_source(src)
    assert rep.held_period == 4 and rep.fps_used == 30.0 and rep.held_frames == []
    assert out.fps == 30.0
    np.testing.assert_array_equal(out.root_pos, m30.root_pos)
    assert "the motion is 30 Hz, not the file's 120 Hz" in rep.lines()[0]


def test_an_implausibly_fast_frame_rate_is_reported(walk):
    out, rep = clean_source(replace(walk, fps=960.0))   # 16 times its rate: root 20 m/s
    assert len(rep.warnings) == 1 and "implausibly fast at 960 Hz" in rep.warnings[0]
    assert not rep.clean and out.num_frames == walk.num_frames


def _mvn_like(walk):
    """``walk`` as an Xsens MVN export: frame 0 the reference pose at the origin (identity
    rotations), the motion (turned 90 deg about the vertical, root and heading together) starting
    0.14 m away from it."""
    turn = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    lq = walk.local_quat.copy()
    lq[:, 0] = cv.quat_mul(turn, lq[:, 0])
    p0 = walk.root_pos[0] * [1.0, 1.0, 0.0]
    root = cv.quat_rotate(turn, walk.root_pos - p0) + [0.14, 0.0, 0.0]
    ref_q = np.tile([1.0, 0.0, 0.0, 0.0], (1, walk.skeleton.num_joints, 1))
    return replace(walk, root_pos=np.vstack([[0.0, 0.0, walk.root_pos[0, 2]], root]),
                   local_quat=np.concatenate([ref_q, lq]))


def test_an_mvn_like_file_is_trimmed_end_to_end(walk, tmp_path):
    """A BVH whose frame 0 is a reference pose at the origin, the motion 0.14 m and 90 deg away:
    ``inspect`` reports it, and the prepared root's acceleration has no spike from it (measured
    4.4 m/s² at most, against 504 uncleaned: the 0.14 m step; the issue's MVN file read 1,370 m/s²
    at its pelvis IMU)."""
    from totalcap.cli.commands.inspect import inspect_bvh
    from totalcap.sim.formats.bvh import read_bvh, write_bvh

    path = tmp_path / "mvn_like.bvh"
    write_bvh(path, _mvn_like(walk))
    r = inspect_bvh(path)
    assert r["source"]["leading_trimmed"] == 1 and r["source"]["kept"] == [1, walk.num_frames]
    assert "1 leading reference frame(s) trimmed" in r["source"]["lines"][0]
    motion = read_bvh(path)
    for clean, lo, hi in ((True, 0.0, 10.0), (False, 250.0, np.inf)):
        m, _ = prepare_motion(motion, default_skeleton(), clean=clean)
        acc = np.linalg.norm(np.diff(m.root_pos, 2, axis=0), axis=-1) * m.fps ** 2
        assert lo < acc.max() < hi, (clean, acc.max())


def test_an_mvn_like_file_plays_physically(walk, tmp_path):
    """The MVN-like BVH as a user plays it (cleaned, planted): the pelvis IMU's peak specific force
    stays that of a walk (measured 13.3 m/s², gravity included; 3,247 at the reference frame
    uncleaned), and ``inspect --physics`` tracks it without falling (measured 0.24 mm mean error,
    1.0 mm at worst; the issue's MVN file fell at 264 mm)."""
    from totalcap.cli.commands.inspect import inspect_bvh
    from totalcap.sim.formats.bvh import write_bvh
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.imu import read_clean, sensor_order
    from totalcap.sim.studio.playback import iter_playback
    from totalcap.sim.studio.sources import load_motion

    path = tmp_path / "mvn_like.bvh"
    write_bvh(path, _mvn_like(walk))
    hum = compile_humanoid(floor=True)
    m, _ = load_motion(path, hum.skeleton, ground_contact=hum)
    k = sensor_order(hum).index("Pelvis")
    peak = max(float(np.linalg.norm(read_clean(hum, d).acc[k])) for _, d in iter_playback(hum, m))
    assert 9.0 < peak < 27.0                        # m/s²: 2 x the measured 13.3
    r = inspect_bvh(path, physics=True)
    assert r["fell"] is False and "error" not in r["physics"]
    assert r["tracking_error_mm"] < 1.0             # mm (measured 0.24)
