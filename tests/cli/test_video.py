"""Skeleton videos (:mod:`totalcap.cli.video`): joints land where ``Camera.project`` puts them.

Also holds :func:`make_tiny_dataset`, a hand-written TotalCapture-layout dataset (8 cameras,
ground truth, IMUs, mattes; no generator) that ``test_view.py`` uses too.
"""
from pathlib import Path

import cv2
import numpy as np
import pytest

from totalcap.cli.video import BONES, GT_COLOR, PRED_COLOR, video_for_sequence, write_skeleton_video
from totalcap.sim.core.camera import look_at
from totalcap.sim.core.errors import UserError
from totalcap.sim.core.topology import TC_SENSORS, tc_skeleton
from totalcap.sim.formats import layout
from totalcap.sim.formats.calibration import write_calibration
from totalcap.sim.formats.mattes import write_matte_video
from totalcap.sim.formats.totalcapture import ImuData, write_ground_truth, write_sensors

W, H = 160, 120


def _walk(T: int) -> np.ndarray:
    """``(T, 21, 3)`` m: the rest pose of a 1.7 m subject moving 1 cm per frame along +X."""
    rest = tc_skeleton(1.7).rest_positions()
    return rest[None] + np.arange(T)[:, None, None] * np.array([0.01, 0.0, 0.0])


def _cameras(n: int = 8, w: int = W, h: int = H):
    """``n`` cameras on a 4 m circle, 1.5 m high, aimed at (0, 0, 1) m."""
    a = 2 * np.pi * np.arange(n) / n
    return [look_at(f"cam{k + 1}", (4 * np.cos(t), 4 * np.sin(t), 1.5), (0, 0, 1.0), w, h, f=0.8 * w)
            for k, t in enumerate(a)]


def make_tiny_dataset(root: Path, T: int = 12, subject: str = "S1", seq: str = "walking1") -> Path:
    """A dataset in the TotalCapture layout: calibration, ground truth, a ``.sensors`` stream
    (13 sensors) and 8 mattes (the joints' bounding box and 8 px around it filled), ``T`` frames at 60 Hz."""
    cams = _cameras()
    write_calibration(root / layout.CALIBRATION, cams)
    folder = root / subject / seq
    folder.mkdir(parents=True)
    pos = _walk(T)
    quat = np.tile([1.0, 0, 0, 0], (T, 21, 1))
    write_ground_truth(folder, pos, quat)
    t = np.arange(T) / 60.0
    S = len(TC_SENSORS)
    acc = np.zeros((T, S, 3))
    acc[..., 2] = 9.81 + np.sin(2 * np.pi * t)[:, None]
    gyro = np.zeros((T, S, 3))
    gyro[..., 0] = np.cos(2 * np.pi * t)[:, None]
    angle = 0.3 + np.sin(2 * np.pi * t) / (2 * np.pi)            # about x, at the gyro's rate
    quat = np.zeros((T, S, 4))
    quat[..., 0], quat[..., 1] = np.cos(angle / 2)[:, None], np.sin(angle / 2)[:, None]
    imu = ImuData(TC_SENSORS, quat, acc, gyro, np.tile([1.0, 0, 0], (T, S, 1)), np.ones((T, S), bool))
    write_sensors(folder / layout.sensors_aux_name(seq), imu)
    for cam in cams:
        frames = np.zeros((T, H, W), np.uint8)
        for i in range(T):
            uv = cam.project(pos[i])[0]
            (u0, v0), (u1, v1) = np.floor(uv.min(0)).astype(int) - 8, np.ceil(uv.max(0)).astype(int) + 8
            frames[i, max(v0, 0):v1 + 1, max(u0, 0):u1 + 1] = 255
        write_matte_video(folder / layout.matte_name(subject, seq, cam.name), frames)
    return root


def _read_frames(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    cap.release()
    return out


def _near(img: np.ndarray, color, tol: int) -> np.ndarray:
    return (np.abs(img.astype(int) - np.array(color)) <= tol).all(axis=-1)


@pytest.fixture(scope="module")
def case():
    """A camera, 5 frames of joints, the same joints 0.3 m to the side as the ground truth."""
    cam = _cameras(1)[0]
    pred = _walk(5)
    gt = pred + np.array([0.0, 0.3, 0.0])
    return cam, pred, gt


@pytest.mark.parametrize("with_gt", [False, True])
def test_joints_land_where_the_camera_projects_them(tmp_path, case, with_gt):
    """Lossless video, whole image at scale 1: every joint's pixel is drawn in its colour (oracle:
    ``Camera.project``, rounded); green appears only when a ground truth is given."""
    cam, pred, gt = case
    out = tmp_path / "v.mkv"
    n = write_skeleton_video(out, pred, cam, np.zeros((9, H, W), np.uint8), gt=gt if with_gt else None,
                             side_view=False, crop=False, panel_height=H)
    frames = _read_frames(out)
    assert n == len(frames) == len(pred)
    for i, img in enumerate(frames):
        assert img.shape == (H, W, 3)
        uv = np.rint(cam.project(pred[i])[0]).astype(int)
        # a joint's filled circle (radius 3) is drawn after the bones, the estimate after the
        # ground truth, so its centre pixel is exactly the colour
        hits = [np.array_equal(img[v, u], PRED_COLOR) for u, v in uv]
        assert all(hits), f"frame {i}: estimate joints not at their projections: {hits}"
        assert _near(img, GT_COLOR, 10).any() == with_gt


def test_ground_truth_alone_lands_where_projected(tmp_path, case):
    """No estimate (NaN joints): the ground truth's joints are green at their projections, no red."""
    cam, pred, gt = case
    out = tmp_path / "v.mkv"
    write_skeleton_video(out, np.full_like(pred, np.nan), cam, np.zeros((5, H, W), np.uint8), gt=gt,
                         side_view=False, crop=False, panel_height=H)
    for i, img in enumerate(_read_frames(out)):
        uv = np.rint(cam.project(gt[i])[0]).astype(int)
        assert all(np.array_equal(img[v, u], GT_COLOR) for u, v in uv)
        red = _near(img, PRED_COLOR, 10)
        red[:70, :120] = False                      # the legend (title, "ground truth", "estimate")
        assert not red.any()


def test_mp4_frames_side_view_still_and_legend(tmp_path, case):
    """The default look (crop, side panel) as mp4: frame count, size, a PNG still, both colours."""
    cam, pred, gt = case
    out, png = tmp_path / "v.mp4", tmp_path / "still.png"
    n = write_skeleton_video(out, pred, cam, np.zeros((20, H, W, 3), np.uint8), gt=gt, stop=4, still=(4, png),
                             title="S1/walking1 cam1")
    frames = _read_frames(out)
    assert n == len(frames) == 4
    assert frames[0].shape == (360, 2 * 480, 3)            # two panels of 360 rows, the image's aspect
    still = cv2.imread(str(png))
    assert still.shape == frames[0].shape
    side = still[:, 480:]
    # measured: 1109 red and 273 green pixels (green: the skeleton 0.3 m nearer, partly behind red, and its legend)
    assert _near(side, PRED_COLOR, 30).sum() > 550 and _near(side, GT_COLOR, 30).sum() > 135
    assert len(BONES) == 20


def test_background_shorter_than_joints_and_offset(tmp_path, case):
    """Frames written = those the background has from ``start`` on; none is a UserError."""
    cam, pred, _ = case
    bg = np.zeros((4, H, W), np.uint8)
    assert write_skeleton_video(tmp_path / "a.mp4", pred, cam, bg, start=1, side_view=False) == 3
    with pytest.raises(UserError, match="no frame"):
        write_skeleton_video(tmp_path / "b.mp4", pred, cam, bg, start=4)
    assert not (tmp_path / "b.mp4").exists()
    with pytest.raises(ValueError, match=r"\(T, 21, 3\)"):
        write_skeleton_video(tmp_path / "c.mp4", pred[:, :5], cam, bg)


def test_video_for_sequence_on_a_dataset(tmp_path):
    """The matte and camera come from the dataset; its ground truth is drawn; the joints land
    where the camera projects them, over the matte."""
    root = make_tiny_dataset(tmp_path / "data", T=6)
    joints = _walk(6)
    out = tmp_path / "cam3.mkv"
    assert video_for_sequence(root, "S1", "walking1", joints, "cam3", out, crop=False, side_view=False,
                              panel_height=H) == 6
    frames = _read_frames(out)
    cam = _cameras()[2]
    for i, img in enumerate(frames):
        uv = np.rint(cam.project(joints[i])[0]).astype(int)
        assert all(np.array_equal(img[v, u], PRED_COLOR) for u, v in uv)
        assert _near(img, (255, 255, 255), 0).sum() > 400           # the matte's foreground (measured ~800 px)
        assert _near(img, GT_COLOR, 10).any()                       # and the dataset's ground truth
    with pytest.raises(UserError, match="no camera 'cam9'"):
        video_for_sequence(root, "S1", "walking1", joints, "cam9", tmp_path / "x.mp4")


def test_real_camera_video_is_preferred_and_scaled(tmp_path):
    """A colour camera video at twice the calibrated size is used instead of the matte; the camera
    is scaled to it (oracle: ``Camera.scaled(2W, 2H).project``)."""
    root = make_tiny_dataset(tmp_path / "data", T=4)
    video = root / "S1" / "walking1" / "TC_S1_walking1_cam2.mp4"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 60.0, (2 * W, 2 * H))
    for _ in range(4):
        vw.write(np.full((2 * H, 2 * W, 3), (200, 120, 40), np.uint8))       # a blue-ish room
    vw.release()
    joints = _walk(4)
    out = tmp_path / "cam2.mkv"
    assert video_for_sequence(root, "S1", "walking1", joints, "cam2", out, gt=np.full_like(joints, np.nan),
                              crop=False, side_view=False, panel_height=2 * H) == 4
    cam = _cameras()[1].scaled(2 * W, 2 * H)
    for i, img in enumerate(_read_frames(out)):
        assert img.shape == (2 * H, 2 * W, 3)
        uv = np.rint(cam.project(joints[i])[0]).astype(int)
        assert all(np.array_equal(img[v, u], PRED_COLOR) for u, v in uv)
        assert _near(img[-10:, -10:], (200, 120, 40), 12).all()              # the video, not the matte
