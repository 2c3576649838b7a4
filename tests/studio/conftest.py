"""Fixtures of the studio tests: a small BVH motion to generate from, the hashes of a folder's
files (to compare datasets byte for byte), and one procedural walk played in both modes (shared by
test_physics.py and test_heel_strike_diagnostics.py, which import ``heel_strike`` from benchmarks/)."""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.topology import default_skeleton
from totalcap.sim.formats.bvh import write_bvh
from totalcap.sim.studio.humanoid import compile_humanoid

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))   # heel_strike
from heel_strike import accelerometer_traces_at  # noqa: E402

SENSORS = ("L_Foot", "L_LowLeg", "R_Foot", "R_LowLeg")


def _wave_bvh(path: Path, frames: int = 40, walk: float = 0.0) -> Path:
    """A BVH of the default skeleton: a T-pose hold, then arms waving, knees bending, and the
    root moving ``walk`` m along +X."""
    sk = default_skeleton(1.75)
    t = np.arange(frames) / 60.0
    q = np.tile([1.0, 0, 0, 0], (frames, sk.num_joints, 1))
    ramp = np.clip((t - 0.1) / 0.3, 0, 1)
    for name, axis, amp, f in (("LeftArm", (1, 0, 0), 0.8, 1.3), ("RightArm", (1, 0, 0), -0.6, 0.9),
                               ("LeftForeArm", (0, 0, 1), 0.7, 1.7), ("RightUpLeg", (0, 1, 0), -0.5, 1.1),
                               ("RightLeg", (0, 1, 0), 0.6, 1.1), ("Spine1", (0, 0, 1), 0.3, 0.7),
                               ("Neck", (0, 1, 0), 0.2, 2.0)):
        q[:, sk.index(name)] = cv.axis_angle_to_quat(np.tile(axis, (frames, 1)), ramp * amp * np.sin(2 * np.pi * f * t))
    root = np.tile(sk.offsets[0], (frames, 1))
    root[:, 0] += walk * t / max(t[-1], 1e-9)
    write_bvh(path, Motion(sk, root, q, 60.0, path.stem))
    return path


def _file_hashes(root: Path) -> dict[str, str]:
    """SHA-256 of every file under ``root``, keyed by its path relative to ``root``."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="session")
def wave_bvh():
    """``wave_bvh(path, frames=40, walk=0.0) -> path``: writes the waving motion as a BVH file."""
    return _wave_bvh


@pytest.fixture(scope="session")
def file_hashes():
    """``file_hashes(root) -> {relative path: sha256}`` of every file under ``root``."""
    return _file_hashes


def _both_modes(motion, shape=None, rates=()):
    """``(kin, phys)`` |acc| of :data:`SENSORS` ``(T, 4)`` m/s² on the humanoid of ``shape`` (default
    the default shape), the physics summary and the playback (with ``rates``, its
    :func:`accelerometer_traces_at` traces are ``pb.traces``)."""
    traces, kin, phys, pb = accelerometer_traces_at(motion, SENSORS, rates, shape)
    pb.traces = traces
    return kin, phys, pb.log.summary(motion.fps, pb.cfg.fall_height_m), pb


@pytest.fixture(scope="session")
def both_modes():
    """:func:`_both_modes`: ``both_modes(motion, shape=None, rates=())`` → ``(kin, phys, summary, playback)``."""
    return _both_modes


@pytest.fixture(scope="session")
def walk_run():
    """4 s of steady procedural walking (one bout, from 2.5 s) in both modes."""
    from totalcap.sim.studio.motions.walking import walking

    h = compile_humanoid()
    mo = walking(h.skeleton, np.random.default_rng(0), seconds=7.0, stops=False).slice(150, 390)
    return _both_modes(mo, rates=(60, 120, 960))
