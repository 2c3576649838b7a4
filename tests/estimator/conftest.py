"""A tiny synthetic dataset shared by the estimator's end-to-end tests (generated once per session)."""
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.formats.bvh import write_bvh
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.topology import default_skeleton


def _sway_motion(seed: int, seconds: float, name: str) -> Motion:
    """A smooth made-up motion: arms and legs swinging, the root drifting (no mocap needed)."""
    rng = np.random.default_rng(seed)
    sk = default_skeleton(1.75)
    T = int(seconds * 60)
    t = np.arange(T) / 60.0
    lq = np.tile([1.0, 0, 0, 0], (T, sk.num_joints, 1))
    for j, amp in (("LeftArm", 0.9), ("RightArm", 0.9), ("LeftForeArm", 0.6), ("RightForeArm", 0.6),
                   ("LeftUpLeg", 0.4), ("RightUpLeg", 0.4), ("LeftLeg", 0.5), ("RightLeg", 0.5), ("Spine1", 0.15)):
        f = rng.uniform(0.3, 0.8)
        axis = rng.normal(size=3)
        ang = amp * (0.5 + 0.5 * np.sin(2 * np.pi * f * t + rng.uniform(0, 6)))
        if j.endswith("Leg") and not j.endswith("UpLeg"):
            axis = np.array([0, 1.0, 0])            # knees bend about their lateral axis
        lq[:, sk.index(j)] = cv.axis_angle_to_quat(np.broadcast_to(axis, (T, 3)), ang)
    root = np.tile(sk.offsets[0], (T, 1))
    root[:, 0] += 0.4 * np.sin(2 * np.pi * 0.1 * t + seed)
    root[:, 1] += 0.3 * np.cos(2 * np.pi * 0.13 * t)
    yaw = cv.axis_angle_to_quat(np.broadcast_to([0, 0, 1.0], (T, 3)), 0.8 * np.sin(0.5 * t + seed))
    lq[:, 0] = yaw
    return Motion(sk, root, lq, 60.0, name)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """1 subject × (walking1 = train, walking2 = test), 80 frames each, 160×90 mattes, xsens + default noise."""
    from totalcap.sim.studio.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("tiny")
    mot = root / "motions"
    mot.mkdir()
    for k in (1, 2):
        write_bvh(mot / f"walk_{k}.bvh", _sway_motion(k, 80 / 60, f"walk_{k}"))
    out = root / "data"
    cfg = GenerateConfig(motions=(str(mot),), out=str(out), subjects=1, resolution=(160, 90), imu_noise="xsens",
                         matte_noise="default", seed=1, max_frames=80)
    generate(cfg, progress=False)
    return out
