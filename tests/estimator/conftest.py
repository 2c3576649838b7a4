"""Fixtures of the estimator tests: a tiny synthetic dataset for the end-to-end tests (generated
once per session), and the analytic silhouettes (sphere, box, the 8-camera rig) that the PVH and
volumetric tests take as their oracle."""
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import Camera
from totalcap.sim.formats.bvh import write_bvh
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.topology import default_skeleton
from totalcap.sim.studio.rig import default_rig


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


# ---------------------------------------------------------------------------
# Analytic silhouettes (the oracle of the PVH and volumetric tests): exact ray casts, no renderer
# ---------------------------------------------------------------------------
def _pixel_rays(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World origin (3,) and unit directions (H, W, 3) of every pixel centre, distortion undone."""
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    xd, yd = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy
    x, y = xd.copy(), yd.copy()
    for _ in range(50):  # fixed point of x (1 + k1 r^2) = xd
        d = 1 + cam.k1 * (x * x + y * y)
        x, y = xd / d, yd / d
    dirs = np.stack([x, y, np.ones_like(x)], -1) @ np.asarray(cam.R)  # camera -> world: R^T d
    return cam.center, dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)


def _render_sphere(cams, centre, radius) -> np.ndarray:
    """(C, H, W) uint8 mattes (0/255) of the sphere ``|x - centre| <= radius`` seen by ``cams``."""
    out = []
    for c in cams:
        o, d = _pixel_rays(c)
        oc = o - np.asarray(centre)
        b = d @ oc
        disc = b * b - (oc @ oc - radius ** 2)
        out.append(((disc >= 0) & (-b + np.sqrt(np.maximum(disc, 0)) > 0)).astype(np.uint8) * 255)
    return np.stack(out)


def _render_box(cams, lo, hi, R=np.eye(3), centre=np.zeros(3)) -> np.ndarray:
    """Silhouettes of the box ``[lo, hi]`` (box frame) placed as ``x_world = R x_box + centre``."""
    out = []
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    for c in cams:
        o, d = _pixel_rays(c)
        o_b = R.T @ (o - centre)
        d_b = d @ R
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - o_b) / d_b, (hi - o_b) / d_b
        tmin = np.nanmax(np.minimum(t1, t2), -1)
        tmax = np.nanmin(np.maximum(t1, t2), -1)
        out.append(((tmax >= tmin) & (tmax > 0)).astype(np.uint8) * 255)
    return np.stack(out)


@pytest.fixture(scope="session")
def rig():
    """``rig(width=480, height=270)``: the TotalCapture-like 8-camera rig (``default_rig``)."""
    return default_rig


@pytest.fixture(scope="session")
def render_sphere():
    """``render_sphere(cams, centre, radius)``: (C, H, W) uint8 analytic mattes of a sphere."""
    return _render_sphere


@pytest.fixture(scope="session")
def render_box():
    """``render_box(cams, lo, hi, R, centre)``: (C, H, W) uint8 analytic mattes of a placed box."""
    return _render_box
