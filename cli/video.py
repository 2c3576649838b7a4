"""Skeleton videos: estimated (and ground-truth) joints drawn over one camera's images.

Each frame has two panels: on the left, the camera's image (a matte, or the real camera
video) cropped around the subject with the skeletons projected by :meth:`Camera.project`;
on the right, a side view of the same skeletons from a virtual camera on the subject's left
(the world's +Y side), aimed at the pelvis. The ground truth is green, the estimate red.

Joints are ``(T, 21, 3)`` in metres, internal Z-up world, in ``TC_JOINTS`` order; frame ``i``
of the joints is frame ``start + i`` of the background video. Non-finite joints are not drawn.
Images are BGR ``uint8`` (OpenCV's order); a matte is grey and drawn as grey.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from totalcap.sim.core.errors import FormatError, UserError, atomic_path
from totalcap.sim.core.topology import TC_JOINTS, TC_PARENTS

BONES = [(TC_JOINTS.index(c), TC_JOINTS.index(p)) for c, p in TC_PARENTS.items() if p is not None]
"""``(child, parent)`` joint indices of the 20 bones."""
GT_COLOR = (80, 200, 80)      # BGR green
PRED_COLOR = (60, 60, 235)    # BGR red
LOSSLESS_SUFFIXES = (".mkv", ".avi")
"""Output suffixes written as lossless FFV1; any other (``.mp4``) is MPEG-4 part 2 (``mp4v``)."""


def draw_skeleton(img: np.ndarray, uv: np.ndarray, color, thickness: int = 2) -> None:
    """Draw the bones and joints of ``uv (21, 2)`` pixels (u column, v row) on ``img`` in place;
    a bone with a non-finite end, or a non-finite joint, is left out."""
    import cv2

    for a, b in BONES:
        pa, pb = uv[a], uv[b]
        if np.all(np.isfinite(pa)) and np.all(np.isfinite(pb)):
            cv2.line(img, tuple(int(round(x)) for x in pa), tuple(int(round(x)) for x in pb), color, thickness,
                     cv2.LINE_AA)
    for p in uv:
        if np.all(np.isfinite(p)):
            cv2.circle(img, tuple(int(round(x)) for x in p), thickness + 1, color, -1, cv2.LINE_AA)


def _finite_rows(*poses) -> np.ndarray | None:
    """The finite joints of the first pose that has any, ``(n, 3)``, or None."""
    for p in poses:
        if p is not None:
            ok = np.isfinite(p).all(axis=1)
            if ok.any():
                return np.asarray(p)[ok]
    return None


def _crop(cam, H: int, W: int, ref: np.ndarray | None, crop: bool) -> tuple[float, float, float]:
    """``(x0, y0, zoom)``: panel pixel = ``(uv - (x0, y0)) * zoom * scale``. The crop is a box of the
    image's aspect ratio, 1.6 times the projected height of ``ref``'s joints, centred on them."""
    if not crop or ref is None:
        return 0.0, 0.0, 1.0
    uv = cam.project(ref)[0]
    ok = np.isfinite(uv).all(axis=1)
    if ok.any():
        lo, hi = uv[ok].min(0), uv[ok].max(0)
        half = max(0.5 * (hi[1] - lo[1]) * 1.6, 16.0)
        cx, cy = 0.5 * (lo + hi)
    else:
        half, cx, cy = H / 2, W / 2, H / 2
    half = min(half, H / 2)
    return cx - half * W / H, cy - half, H / (2 * half)


def render_frame(background: np.ndarray, cam, gt: np.ndarray | None, pred: np.ndarray | None,
                 scale: float = 2, label: str = "", row: str = "Fused-DL", crop: bool = True,
                 side_view: bool = True) -> np.ndarray:
    """One picture (BGR uint8).

    Left: ``background`` (``(H, W)`` grey or ``(H, W, 3)`` BGR, the image of ``cam``) scaled by
    ``scale``, cropped around the subject when ``crop`` (see :func:`_crop`; else the whole
    image), with ``gt`` and ``pred`` projected. Right (``side_view``): both skeletons seen
    from 4 m on the subject's left (+Y), aimed at the pelvis. ``gt``, ``pred``: ``(21, 3)``
    metres or None; the legend names ``row`` for ``pred``, and the ground truth when it has a
    finite joint.
    """
    import cv2

    from totalcap.sim.core.camera import look_at

    H, W = background.shape[:2]
    Wp, Hp = int(round(W * scale)), int(round(H * scale))
    x0, y0, zoom = _crop(cam, H, W, _finite_rows(gt, pred), crop)
    A = np.array([[zoom * scale, 0, -x0 * zoom * scale], [0, zoom * scale, -y0 * zoom * scale]])
    img = background if background.ndim == 3 else cv2.cvtColor(background, cv2.COLOR_GRAY2BGR)
    left = cv2.warpAffine(img, A, (Wp, Hp), flags=cv2.INTER_NEAREST)
    to_panel = lambda p: cam.project(p)[0] * zoom * scale - np.array([x0, y0]) * zoom * scale
    skeletons = [(p, c) for p, c in ((gt, GT_COLOR), (pred, PRED_COLOR)) if p is not None]
    for p, c in skeletons:
        draw_skeleton(left, to_panel(p), c)
    has_gt = gt is not None and bool(np.isfinite(gt).any())
    legend = [(t, c) for t, c, ok in (("ground truth", GT_COLOR, has_gt), (row, PRED_COLOR, pred is not None)) if ok]
    if side_view:
        right = np.full_like(left, 245)
        centre = _finite_rows(gt, pred)
        if centre is not None:
            c = (gt if gt is not None and np.isfinite(gt[0]).all() else centre)[0]
            side = look_at("side", c + np.array([0.0, 4.0, 0.0]), c, Wp, Hp, f=Hp * 1.9)
            for p, col in skeletons:
                draw_skeleton(right, side.project(p)[0], col)
        out, lx, ly = np.concatenate([left, right], axis=1), Wp + 8, 20
    else:
        out, lx, ly = left, 8, 40
    cv2.putText(out, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    for i, (text, col) in enumerate(legend):
        cv2.putText(out, text, (lx, ly + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 1, cv2.LINE_AA)
    return out


def video_frames(path: str | os.PathLike, cam, start: int = 0):
    """Frames of a video file from frame ``start``: a matte (named as :mod:`~totalcap.sim.formats.layout`
    says) is read grey ``(H, W)`` and cropped to ``cam``'s size, any other video in colour ``(H, W, 3)`` BGR."""
    import cv2

    from totalcap.sim.formats import layout
    from totalcap.sim.formats.mattes import MatteReader

    path = Path(path)
    c = layout.classify(path.name.lower())
    if c is not None and c[0] == "matte":
        r = MatteReader(path, (cam.width, cam.height))
        r.seek(start)
        try:
            yield from r
        finally:
            r.close()
        return
    if not path.is_file():
        raise FormatError(path, None, "camera video: file not found")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FormatError(path, None, "camera video: OpenCV/FFmpeg cannot open it")
    try:
        if start:
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(start))
        while True:
            ok, f = cap.read()
            if not ok:
                return
            yield f
    finally:
        cap.release()


def _background_frames(background, cam, start: int):
    """Frames ``start..`` of ``background``: a video path or an array / iterable of frames."""
    if isinstance(background, (str, os.PathLike)):
        return video_frames(background, cam, start)
    if isinstance(background, np.ndarray):
        return iter(background[start:])
    it = iter(background)
    for _ in range(start):
        next(it, None)
    return it


class _VideoWriter:
    """An OpenCV video writer opened on the first frame; odd sizes padded to even with black
    (OpenCV's FFmpeg writer would crop them)."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps, self._vw, self.frames = path, float(fps), None, 0

    def write(self, img: np.ndarray) -> None:
        import cv2

        h, w = img.shape[:2]
        if h % 2 or w % 2:
            img = np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)))
        if self._vw is None:
            lossless = self.path.suffix.lower() in LOSSLESS_SUFFIXES
            fourcc = cv2.VideoWriter_fourcc(*("FFV1" if lossless else "mp4v"))
            self._vw = cv2.VideoWriter(str(self.path), fourcc, self.fps, (img.shape[1], img.shape[0]))
            if not self._vw.isOpened():
                raise RuntimeError(f"OpenCV cannot open a video writer for {self.path} (no FFmpeg backend?)")
        self._vw.write(img)
        self.frames += 1

    def release(self) -> None:
        if self._vw is not None:
            self._vw.release()


def write_skeleton_video(path, joints: np.ndarray, camera, background, fps: float = 60.0,
                         gt: np.ndarray | None = None, side_view: bool = True, *, start: int = 0,
                         stop: int | None = None, crop: bool = True, panel_height: int = 360, title: str = "",
                         row: str = "estimate", still: tuple[int, str | os.PathLike] | None = None) -> int:
    """Write the skeleton video of ``joints`` over ``camera``'s images to ``path`` (atomic).

    Args:
        path: ``.mp4`` (MPEG-4 ``mp4v``, small, lossy) or ``.mkv`` / ``.avi`` (FFV1, lossless).
        joints: ``(T, 21, 3)`` metres, internal Z-up; non-finite joints are not drawn.
        camera: the :class:`~totalcap.sim.core.camera.Camera` of the background; frames of
            another size than its calibration (a real video) use it scaled to their size.
        background: a matte or camera video file (path), or frames ``(N, H, W)`` grey /
            ``(N, H, W, 3)`` BGR uint8 (an array or an iterable).
        fps: frame rate of the output, Hz.
        gt: ``(T, 21, 3)`` ground truth in metres, drawn green; None: no ground truth.
        side_view: add the side-view panel on the right.
        start: the background frame that goes with ``joints[0]`` (a video's offset).
        stop: write frames ``0..stop-1`` only (default: all).
        crop: zoom on the subject (else the whole image); panel_height: each panel's height, pixels.
        title: the text on each frame, followed by `` frame i``; row: the estimate's legend.
        still: ``(i, png_path)`` also writes frame ``i`` as a PNG (it need not be below ``stop``;
            none is written when the joints or the background end before it).

    Returns:
        The number of frames written: ``min(T, stop, frames the background has from start)``.
    """
    import cv2

    joints = _check_joints(joints, "joints")
    gt = None if gt is None else _check_joints(gt, "gt")
    T = len(joints) if gt is None else min(len(joints), len(gt))
    n_vid = T if stop is None else min(T, int(stop))
    last = max(n_vid, still[0] + 1 if still is not None and still[0] < T else 0)
    path = Path(path)
    cams = {}
    with atomic_path(path, suffix=path.suffix) as tmp:
        writer = _VideoWriter(tmp, fps)
        try:
            for i, bg in enumerate(_background_frames(background, camera, int(start))):
                if i >= last:
                    break
                size = (bg.shape[1], bg.shape[0])
                if size not in cams:
                    same = size == (camera.width, camera.height)
                    cams[size] = camera if same else camera.scaled(*size)
                img = render_frame(bg, cams[size], None if gt is None else gt[i], joints[i],
                                   scale=panel_height / bg.shape[0], label=f"{title} frame {i}".strip(),
                                   row=row, crop=crop, side_view=side_view)
                if i < n_vid:
                    writer.write(img)
                if still is not None and i == still[0]:
                    with atomic_path(still[1], suffix=".png") as tp:
                        cv2.imwrite(str(tp), img)
        finally:
            writer.release()
        if writer.frames == 0:
            raise UserError(f"{path}: no frame to write (the background has no frame from {start} on, "
                            f"or the joints are empty)")
    return writer.frames


def _check_joints(a, what: str) -> np.ndarray:
    a = np.asarray(a, float)
    if a.ndim != 3 or a.shape[1:] != (len(TC_JOINTS), 3):
        raise ValueError(f"{what}: expected (T, {len(TC_JOINTS)}, 3) metres, got shape {a.shape}")
    return a


def video_for_sequence(data_dir, subject: str, seq: str, joints: np.ndarray, cam_name: str, out_path,
                       gt: np.ndarray | None = None, *, row: str = "estimate", align: str = "auto", **kwargs) -> int:
    """The skeleton video of ``joints`` on one sequence of a dataset, seen by camera ``cam_name``.

    The camera comes from the dataset's ``calibration.cal``; the background is that camera's
    real video when the dataset has one, else its matte. ``joints[i]`` goes with sequence frame
    ``i`` as :func:`~totalcap.sim.preprocess.streams.load_clean_sequence` aligns the streams with
    ``align`` (as ``totalcap capture`` does; the video's offset is applied). ``gt``: None draws
    the sequence's own ground truth when it has one; pass an array to draw another (all NaN:
    none). ``kwargs`` go to :func:`write_skeleton_video`.
    Returns the number of frames written; a missing camera or video is a :class:`UserError`.
    """
    from totalcap.sim.preprocess.streams import load_clean_sequence

    s = load_clean_sequence(data_dir, subject, seq, align=align)
    cams = {c.name: c for c in s.cameras or []}
    if cam_name not in cams:
        have = ", ".join(cams) or "none: no calibration.cal"
        raise UserError(f"{data_dir}: no camera {cam_name!r} in the calibration (cameras: {have})")
    background = s.video_paths.get(cam_name) or s.matte_paths.get(cam_name)
    if background is None:
        raise UserError(f"{data_dir}: {s.subject}/{s.seq} has no video or matte of {cam_name}")
    if gt is None:
        gt = s.gt_pos
    return write_skeleton_video(out_path, joints, cams[cam_name], background, fps=s.fps, gt=gt,
                                start=s.offsets.get("video", 0), title=f"{s.subject}/{s.seq} {cam_name}", row=row,
                                **kwargs)
