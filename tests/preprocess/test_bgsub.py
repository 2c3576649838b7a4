"""Background subtraction (totalcap.sim.preprocess.bgsub, totalcap mattes) against a rendered scene with known silhouettes.

The scene: a body-like figure (torso, head, swinging arms and legs as ellipses and capsules,
textured clothes) walking across a textured studio background, under global brightness
flicker, per-pixel sensor noise and a soft cast shadow around the feet, written as an MPEG-4
Part 2 ``.mp4`` (fourcc ``mp4v``: what this OpenCV build's FFmpeg can encode; ``avc1`` is
unavailable here) so the frames carry real compression error. The oracle is the silhouette
the scene was drawn with.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from totalcap.sim.preprocess.bgsub import (
    BackgroundModel,
    BgSubParams,
    background_from_image,
    clean_mask,
    foreground_evidence,
    subtract_video,
)
from totalcap.sim.core.errors import FormatError
from totalcap.sim.formats.mattes import read_matte_video

W, H, T = 480, 360, 30


def _smooth_texture(rng, h, w, scale, channels=3):
    small = rng.uniform(0, 1, (max(2, h // scale), max(2, w // scale), channels)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def _background(rng):
    """A studio-like plate: mottled wall, a few posters/stripes, a floor with tiles (BGR float)."""
    wall = np.array([150, 140, 130], np.float32) + 50 * (_smooth_texture(rng, H, W, 12) - 0.5)
    wall += 25 * (_smooth_texture(rng, H, W, 3) - 0.5)
    bg = wall
    for _ in range(4):   # posters
        x0, y0 = rng.integers(0, W - 40), rng.integers(0, H // 2)
        bg[y0:y0 + rng.integers(15, 40), x0:x0 + rng.integers(15, 40)] = rng.uniform(30, 230, 3)
    floor_y = int(0.78 * H)
    yy, xx = np.mgrid[floor_y:H, 0:W]
    tiles = (((xx // 16) + (yy // 8)) % 2).astype(np.float32)
    bg[floor_y:] = np.array([110, 120, 125], np.float32) + 30 * tiles[..., None]
    return np.clip(bg, 0, 255)


def _capsule(mask, p0, p1, r):
    cv2.line(mask, tuple(int(round(v)) for v in p0), tuple(int(round(v)) for v in p1), 1, thickness=int(2 * r))
    for p in (p0, p1):
        cv2.circle(mask, tuple(int(round(v)) for v in p), int(r), 1, -1)


def _figure(t, still=False):
    """Silhouette parts of the walker at frame ``t``: (shirt mask, trousers mask, skin mask, feet);
    ``still``: standing in the middle, swaying (a range-of-motion take)."""
    x = W / 2 + 4 * np.sin(t / 3) if still else 30 + (W - 60) * t / (T - 1)
    swing = 0.5 * np.sin(2 * np.pi * t / 14)
    hip = np.array([x, 0.52 * H])
    sh = np.array([x, 0.28 * H])
    leg, arm = 0.26 * H, 0.21 * H
    shirt, trousers, skin = (np.zeros((H, W), np.uint8) for _ in range(3))
    cv2.ellipse(shirt, (int(x), int(0.40 * H)), (int(0.06 * H), int(0.14 * H)), 0, 0, 360, 1, -1)
    cv2.circle(skin, (int(x), int(0.19 * H)), int(0.05 * H), 1, -1)
    _capsule(skin, (x, 0.22 * H), (x, 0.27 * H), 0.018 * H)   # neck
    feet = []
    for s in (1, -1):
        knee = hip + 0.5 * leg * np.array([np.sin(s * swing), 1.0])
        foot = knee + 0.5 * leg * np.array([np.sin(s * swing * 1.3), 1.0])
        _capsule(trousers, hip, knee, 0.028 * H)
        _capsule(trousers, knee, foot, 0.024 * H)
        feet.append(foot)
        elbow = sh + 0.5 * arm * np.array([np.sin(-s * swing) + 0.5 * s, 0.9])
        hand = elbow + 0.5 * arm * np.array([np.sin(-s * swing) + 0.8 * s, 0.5])
        _capsule(shirt, sh, elbow, 0.02 * H)
        _capsule(skin, elbow, hand, 0.016 * H)
    return shirt.astype(bool), trousers.astype(bool), skin.astype(bool), feet


def render_scene(rng, shadow_strength=0.45, flicker=0.05, noise=3.0, still=False, background=None):
    """Frames (T, H, W, 3) uint8 BGR, silhouettes (T, H, W) bool, the clean plate (H, W, 3) uint8,
    the shadow masks (T, H, W) bool (where the cast shadow darkens the background by > 10 %).
    ``background``: the studio (H, W, 3) float, default a new one from ``rng``."""
    bg = _background(rng) if background is None else background
    shirt_tex = np.array([170, 80, 40], np.float32) + 40 * (_smooth_texture(rng, H, W, 4) - 0.5)
    trouser_tex = np.array([60, 50, 45], np.float32) + 20 * (_smooth_texture(rng, H, W, 4) - 0.5)
    skin_col = np.array([120, 150, 200], np.float32)
    frames, sils, shadows = [], [], []
    for t in range(T):
        shirt, trousers, skin, feet = _figure(t, still)
        img = bg.copy()
        sh = np.zeros((H, W), np.float32)    # soft shadow on the floor around the feet
        for f in feet:
            cv2.ellipse(sh, (int(f[0] + 6), int(f[1] + 2)), (int(0.09 * H), int(0.025 * H)), 0, 0, 360, 1.0, -1)
        sh = cv2.GaussianBlur(sh, (0, 0), 3.0)
        img *= (1.0 - shadow_strength * sh)[..., None]
        img[shirt] = shirt_tex[shirt]
        img[trousers] = trouser_tex[trousers]
        img[skin] = skin_col
        img *= 1.0 + flicker * np.sin(2 * np.pi * t / 9.0) + 0.01 * rng.standard_normal()
        img += noise * rng.standard_normal(img.shape).astype(np.float32)
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        sil = shirt | trousers | skin
        sils.append(sil)
        shadows.append((shadow_strength * sh > 0.1) & ~sil)
    plate = np.clip(np.rint(bg + noise * rng.standard_normal(bg.shape)), 0, 255).astype(np.uint8)
    return np.stack(frames), np.stack(sils), plate, np.stack(shadows)


def write_mp4(path: Path, frames: np.ndarray, fps=60.0) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frames.shape[2], frames.shape[1]))
    assert w.isOpened(), "this OpenCV cannot write mp4v"
    for f in frames:
        w.write(f)
    w.release()


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax = tuple(range(1, a.ndim))
    return (a & b).sum(ax) / np.maximum((a | b).sum(ax), 1)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    rng = np.random.default_rng(7)
    frames, sils, plate, shadows = render_scene(rng)
    d = tmp_path_factory.mktemp("video")
    vid = d / "TC_S1_Walking2_cam3.mp4"   # capitalised like some archives
    write_mp4(vid, frames)
    cv2.imwrite(str(d / "plate_cam3.png"), plate)
    return {"dir": d, "video": vid, "sils": sils, "shadows": shadows, "plate": d / "plate_cam3.png",
            "frames": frames}


@pytest.mark.parametrize("background", ["plate", "median"])
def test_iou_against_known_silhouettes(scene, tmp_path, background):
    bgm = background_from_image(scene["plate"]) if background == "plate" else None
    out = tmp_path / "m.mkv"
    info = subtract_video(scene["video"], out, bgm)
    mattes = read_matte_video(out)
    assert mattes.shape == (T, H, W) and info["frames"] == T
    j = iou(mattes >= 128, scene["sils"])
    print(background, "IoU min %.3f mean %.3f" % (j.min(), j.mean()))
    assert j.min() >= 0.9, j
    # the cast shadow is not foreground
    sh = scene["shadows"]
    assert (mattes >= 128)[sh].mean() < 6e-4                      # measured 2.9e-4


def test_frame_range_background_and_empty_frames(tmp_path):
    """A stretch without the subject at the start gives the background ('A:B'); those frames
    come out empty (no false blobs) and the rest match the silhouettes."""
    rng = np.random.default_rng(3)
    frames, sils, plate, _ = render_scene(rng)
    empty = np.stack([np.clip(plate.astype(np.float32) * (1 + 0.03 * np.sin(i))
                              + 3 * rng.standard_normal(plate.shape), 0, 255).astype(np.uint8) for i in range(8)])
    vid = tmp_path / "TC_S2_acting3_cam1.mp4"
    write_mp4(vid, np.concatenate([empty, frames]))
    from totalcap.sim.preprocess.bgsub import background_from_video
    model = background_from_video(vid, start=0, stop=8)
    assert model.frames_used == 8 and "[0:8]" in model.source
    subtract_video(vid, tmp_path / "m.mkv", model)
    m = read_matte_video(tmp_path / "m.mkv")
    assert m.shape == (T + 8, H, W)
    assert (m[:8] >= 128).sum() == 0 and m[:8].max() < 128
    j = iou(m[8:] >= 128, sils)
    assert j.min() >= 0.9, j


def test_shadow_is_suppressed_not_foreground():
    """Horprasert's classes on one frame: the darkened floor (same chromaticity) is 'shadow',
    the figure is foreground, the evidence ratio is >= 1 exactly on the foreground."""
    rng = np.random.default_rng(11)
    frames, sils, plate, shadows = render_scene(rng, noise=2.0, flicker=0.0, shadow_strength=0.4)
    model = BackgroundModel.from_frames([plate])
    ev = foreground_evidence(frames[10], model)
    assert ev["shadow"][shadows[10]].mean() > 0.8
    assert (ev["evidence"][shadows[10]] >= 1).mean() < 0.006      # measured 0.0028
    assert (ev["evidence"][sils[10]] >= 1).mean() > 0.9
    assert abs(ev["gain"] - 1.0) < 0.02


def test_clean_mask_components_and_holes():
    m = np.zeros((100, 100), bool)
    m[20:80, 30:60] = True          # body
    m[40:45, 40:45] = False         # small hole inside: filled
    m[5:7, 90:92] = True            # speckle: removed by the opening
    m[85:95, 5:15] = True           # a blob of 100 px: 5.6 % of the body, kept (>= keep_fraction)
    out = clean_mask(m, BgSubParams(keep_fraction=0.03))
    assert out[42, 42] and not out[6, 91] and out[90, 10]
    out = clean_mask(m, BgSubParams(keep_fraction=0.1))
    assert not out[90, 10] and out[50, 45]


def test_cli_mattes_layout_resume_and_errors(scene, tmp_path, capsys):
    from totalcap.cli import main
    from totalcap.sim.formats.totalcapture import discover

    src = tmp_path / "data"
    (src / "S1" / "video").mkdir(parents=True)
    vid = src / "S1" / "video" / scene["video"].name
    vid.write_bytes(scene["video"].read_bytes())
    plates = tmp_path / "plates"
    plates.mkdir()
    (plates / "bg_cam3.png").write_bytes(scene["plate"].read_bytes())
    out = tmp_path / "out"
    rc = main(["mattes", "--video", str(src), "--out", str(out), "--background", str(plates), "--no-progress"])
    assert rc == 0
    matte = out / "S1" / "video" / "TC_S1_walking2_cam3_matte.mkv"
    m = read_matte_video(matte)
    assert iou(m >= 128, scene["sils"]).min() >= 0.9
    rep = json.loads((out / "mattes.json").read_text())
    assert rep["videos"]["S1/walking2/cam3"]["frames"] == T and "bg_cam3.png" in rep["videos"]["S1/walking2/cam3"]["background"]
    refs = discover(out)
    assert [(r.subject, r.seq, list(r.mattes)) for r in refs] == [("S1", "walking2", ["cam3"])]
    assert not [p for p in out.rglob(".*")]           # no temporary files left
    # rerun: kept, not recomputed
    mtime = matte.stat().st_mtime_ns
    assert main(["mattes", "--video", str(src), "--out", str(out), "--no-progress"]) == 0
    assert matte.stat().st_mtime_ns == mtime and "already there" in capsys.readouterr().out
    # an unreadable video: an error naming the file, the good one still processed
    bad = src / "S1" / "video" / "TC_S1_walking2_cam4.mp4"
    bad.write_bytes(b"not a video at all" * 100)
    rc = main(["mattes", "--video", str(src), "--out", str(tmp_path / "out2"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "TC_S1_walking2_cam4.mp4" in err
    assert (tmp_path / "out2" / "S1" / "video" / "TC_S1_walking2_cam3_matte.mkv").is_file()
    assert not (tmp_path / "out2" / "S1" / "video" / "TC_S1_walking2_cam4_matte.mkv").exists()
    # one plate for two videos is ambiguous
    rc = main(["mattes", "--video", str(src), "--out", str(tmp_path / "out3"), "--background",
               str(scene["plate"]), "--no-progress"])
    assert rc == 2 and "one clean plate for 2 videos" in capsys.readouterr().err
    # selection by camera / subject
    rc = main(["mattes", "--video", str(src), "--out", str(tmp_path / "out4"), "--subject", "2", "--no-progress"])
    assert rc == 2 and "match the selection" in capsys.readouterr().err


def test_unreadable_video_names_the_file(tmp_path):
    bad = tmp_path / "TC_S1_rom1_cam1.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(FormatError, match="TC_S1_rom1_cam1.mp4"):
        subtract_video(bad, tmp_path / "m.mkv")
    assert not list(tmp_path.glob("*.mkv")) and not list(tmp_path.glob(".*"))


def test_session_background_for_a_subject_who_stays_put(tmp_path, capsys):
    """A range-of-motion-like take (the subject sways in the middle) defeats its own temporal
    median; the median over the camera's takes ('session': three walks and this one) does not."""
    from totalcap.cli import main

    rng = np.random.default_rng(21)
    studio = _background(rng)
    walk, _, _, _ = render_scene(rng, background=studio)
    still, sils, _, _ = render_scene(rng, background=studio, still=True)
    src = tmp_path / "data"
    src.mkdir()
    write_mp4(src / "TC_S1_walking1_cam2.mp4", walk)
    write_mp4(src / "TC_S1_walking2_cam2.mp4", walk[::-1])
    write_mp4(src / "TC_S2_walking1_cam2.mp4", walk[::2])
    write_mp4(src / "TC_S1_rom1_cam2.mp4", still)
    out = tmp_path / "out"
    assert main(["mattes", "--video", str(src), "--out", str(out), "--seq", "rom1", "--no-progress"]) == 0
    own = read_matte_video(out / "TC_S1_rom1_cam2_matte.mkv")
    assert iou(own >= 128, sils).mean() < 0.6              # the subject is burnt into its own median
    assert main(["mattes", "--video", str(src), "--out", str(out), "--seq", "rom1", "--background", "session",
                 "--overwrite", "--no-progress"]) == 0
    m = read_matte_video(out / "TC_S1_rom1_cam2_matte.mkv")
    assert iou(m >= 128, sils).min() >= 0.9
    assert "of 4 videos" in json.loads((out / "mattes.json").read_text())["videos"]["S1/rom1/cam2"]["background"]
