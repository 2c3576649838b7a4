"""Mattes from real studio video by background subtraction (OpenCV + numpy).

Pipeline, per camera video (frames BGR ``(H, W, 3) uint8``, ``v`` the row, ``u`` the column):

1. **Background model** :class:`BackgroundModel`: a per-pixel mean colour ``E`` and noise
   ``σ`` (grey levels, per channel), from frames without the subject (a clean plate image,
   a clean-plate video, a frame range) or from a **temporal median** over frames sampled
   across the whole video (valid where the subject covers each pixel in under half of the
   samples: a subject moving around the volume; not a subject standing still). ``σ`` is
   1.4826 × the per-pixel median absolute deviation of the samples (floored at
   :attr:`BgSubParams.min_sigma`), plus ``jitter_px · |∇E|`` for sub-pixel camera shake
   and compression at texture edges. A single clean-plate image has no temporal spread:
   its ``σ`` is the floor and the per-frame scale of step 3 supplies the noise level.
2. **Global gain**: the frame's brightness relative to the model (median over pixels of
   ``ΣI / ΣE``) absorbs flicker and exposure drift (the subject is a minority of pixels).
3. **Colour model of Horprasert, Harwood & Davis** ("A statistical approach for real-time
   robust background subtraction and shadow detection", ICCV FRAME-RATE Workshop, 1999):
   each pixel's colour ``I`` is split into a *brightness distortion* ``α`` (the scale of the
   background colour closest to ``I``, noise-weighted) and a *chromaticity distortion*
   ``CD = |(I − α E) / σ|``. Both are normalised per frame by their robust spread over the
   image (the **noise-adaptive threshold**: ``CD`` by its 40th percentile against the
   chi(2) distribution it follows under Gaussian noise, ``α`` by its median absolute
   deviation against its analytic standard error ``1/|E/σ|``). The scales only ever raise
   the model's ``σ``: a frame that was part of the model's own samples looks quieter than
   it is, and compression noise is heavier-tailed than its core suggests.
   A pixel is foreground when ``CD`` exceeds ``cd_threshold`` noise units, or it is darker
   than any cast shadow makes the background (``α < shadow_min``), or brighter than any
   highlight (``α > highlight_max``); otherwise it is background, a **shadow** (darker, same
   chromaticity) or a highlight. The foreground evidence ``s`` (≥ 1 means foreground, the
   largest of the three ratios to their thresholds) gives a probability
   ``p = s^γ / (1 + s^γ)`` (``γ`` = :attr:`BgSubParams.softness`; p = ½ at the threshold).
4. **Clean-up** of the hard mask ``s ≥ 1``: opening (speckle), closing (cracks), the largest
   connected components (those of at least ``keep_fraction`` of the largest), holes smaller
   than ``hole_fraction`` of the image filled.
5. **Soft edges**: 1 inside the cleaned mask, the (slightly blurred) per-pixel probability
   in a band of ``edge_px`` around its border, 0 elsewhere.

The result is the generator's matte format (:mod:`totalcap.sim.formats.mattes`): ``(H, W) uint8``,
value = foreground probability × 255, matte frame ``i`` = video frame ``i``. Everything
streams (one frame in memory; the median model holds ``samples`` frames), so memory is flat
in the video's length.
"""
from __future__ import annotations

import contextlib
import functools
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from totalcap.sim.core.errors import FormatError, UserError

_CHI2_Q40 = float(np.sqrt(-2.0 * np.log(0.6)))   # 40th percentile of the chi distribution, 2 dof
_MAD_TO_SIGMA = 1.4826
_ROWS = 64          # rows per block when reducing a stack of frames


@dataclass
class BgSubParams:
    """Parameters of :func:`matte_frame`; every default is a documented choice.

    Attributes:
        cd_threshold: chromaticity distortion threshold, in units of the frame's estimated
            background noise (4 ≈ a 1-in-3000 false alarm per pixel under Gaussian noise).
        brightness_threshold: the brightness-distortion noise threshold, in units of its
            estimated standard error (keeps the shadow/highlight limits out of the noise on
            dark background pixels).
        shadow_min: darkest brightness ratio ``α`` a cast shadow gives the background; a
            pixel darker than this is foreground (soft studio shadows: α ≈ 0.5–0.9).
        highlight_max: brightest ratio a highlight gives the background.
        softness: ``γ`` of ``p = s^γ / (1 + s^γ)``.
        min_sigma: floor of the per-pixel noise, grey levels (8-bit quantisation and more).
        jitter_px: camera jitter / resampling allowance, px: adds ``jitter_px·|∇E|`` to σ.
        open_px, close_px: radii (px) of the opening and closing.
        keep_fraction: keep connected components of at least this fraction of the largest.
        min_area_fraction: and of at least this fraction of the image.
        hole_fraction: fill enclosed holes smaller than this fraction of the image.
        edge_px: width of the soft band around the cleaned mask, px.
        edge_sigma: Gaussian blur of the probability in that band, px.
        edge_cd_factor: in that band the chromaticity evidence counts this many times less
            (chroma bleeding of 4:2:0 video; 1 = no correction).
        samples: frames sampled for a median / clean-plate-video background.
        scale: work at this fraction of the video resolution (mattes are written at full size).
    """

    cd_threshold: float = 4.0
    brightness_threshold: float = 4.0
    shadow_min: float = 0.45
    highlight_max: float = 1.4
    softness: float = 3.0
    min_sigma: float = 1.0
    jitter_px: float = 0.2
    open_px: int = 1
    close_px: int = 2
    keep_fraction: float = 0.03
    min_area_fraction: float = 2e-4
    hole_fraction: float = 2e-3
    edge_px: int = 2
    edge_sigma: float = 0.8
    edge_cd_factor: float = 2.0
    samples: int = 25
    scale: float = 1.0

    def __post_init__(self):
        if not 0 < self.shadow_min < 1 < self.highlight_max:
            raise ValueError("need 0 < shadow_min < 1 < highlight_max")
        if self.cd_threshold <= 0 or self.brightness_threshold <= 0 or self.softness <= 0:
            raise ValueError("thresholds and softness must be positive")
        if not 0 < self.scale <= 1:
            raise ValueError("scale must be in (0, 1]")
        if self.samples < 1:
            raise ValueError("samples must be >= 1")


@dataclass
class BackgroundModel:
    """Per-pixel background colour and noise.

    Attributes:
        mean: ``(H, W, 3) float32`` BGR, grey levels (0–255), at the working resolution.
        sigma: ``(H, W, 3) float32`` noise standard deviation per channel, grey levels.
        source: what it was built from (for reports).
        frames_used: number of frames it was built from.
    """

    mean: np.ndarray
    sigma: np.ndarray
    source: str
    frames_used: int

    @classmethod
    def from_frames(cls, frames, params: BgSubParams | None = None, source: str = "frames") -> "BackgroundModel":
        """Median model from ``frames``: a sequence of BGR ``(H, W, 3) uint8`` images at the
        working resolution. One frame: ``σ`` is the floor (scaled per frame later). The
        frames are gain-normalised to their median first (flicker between samples)."""
        p = params or BgSubParams()
        stack = np.stack([np.asarray(f) for f in frames])       # (N, H, W, 3), kept in its own dtype
        if stack.ndim != 4 or stack.shape[-1] != 3:
            raise ValueError(f"background frames must be (N, H, W, 3), got {stack.shape}")
        n = stack.shape[0]
        mean = _chunked_median(stack)
        sigma = np.zeros_like(mean)
        if n >= 3:
            lum0 = mean.sum(-1)
            gains = np.array([_gain(f.astype(np.float32).sum(-1), lum0) for f in stack], np.float32)
            mad = np.empty_like(mean)
            for r in range(0, stack.shape[1], _ROWS):            # bounded float temporaries
                blk = stack[:, r:r + _ROWS].astype(np.float32) / gains[:, None, None, None]
                mean[r:r + _ROWS] = np.median(blk, axis=0)
                mad[r:r + _ROWS] = np.median(np.abs(blk - mean[None, r:r + _ROWS]), axis=0)
            # a MAD of a few dozen samples is itself noisy (~20 %): pool the variance over
            # neighbouring pixels so that chance-low estimates do not lower the threshold
            sigma = _MAD_TO_SIGMA * np.sqrt(cv2.GaussianBlur(mad * mad, (0, 0), 1.5))
        sigma = np.maximum(sigma, p.min_sigma)
        if p.jitter_px > 0:
            gx = cv2.Sobel(mean, cv2.CV_32F, 1, 0, ksize=3) / 8.0
            gy = cv2.Sobel(mean, cv2.CV_32F, 0, 1, ksize=3) / 8.0
            sigma = np.sqrt(sigma**2 + (p.jitter_px**2) * (gx**2 + gy**2))
        return cls(mean.astype(np.float32), sigma.astype(np.float32), source, n)

    @property
    def shape(self) -> tuple[int, int]:
        return self.mean.shape[:2]

    @functools.cached_property
    def _lum(self) -> np.ndarray:
        return self.mean.sum(-1)

    @functools.cached_property
    def _whitened(self):
        sw = (1.0 / self.sigma).astype(np.float32)
        u = self.mean * sw
        return u, sw, np.einsum("hwc,hwc->hw", u, u) + 1e-12


def _chunked_median(x: np.ndarray) -> np.ndarray:
    """Median over axis 0 of ``(N, H, ...)`` as float32, a block of rows at a time."""
    out = np.empty(x.shape[1:], np.float32)
    for r in range(0, x.shape[1], _ROWS):
        out[r:r + _ROWS] = np.median(x[:, r:r + _ROWS].astype(np.float32), axis=0)
    return out


def _gain(lum: np.ndarray, lum_bg: np.ndarray) -> float:
    """Robust brightness ratio of an image to the background (median of per-pixel ratios)."""
    sel = lum_bg > 30.0  # well-exposed background pixels (sum of 3 channels)
    if sel.sum() < 100:
        return 1.0
    r = lum[sel][::7] / lum_bg[sel][::7]
    g = float(np.median(r))
    return g if np.isfinite(g) and g > 0 else 1.0


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def foreground_evidence(frame: np.ndarray, model: BackgroundModel, params: BgSubParams | None = None) -> dict:
    """Per-pixel Horprasert colour analysis of one frame (working resolution).

    Args:
        frame: BGR ``(H, W, 3) uint8`` (or float grey levels).
        model: the background at the same resolution.

    Returns:
        dict with ``evidence (H, W) float32`` (``s``: ≥ 1 = foreground), ``alpha`` (brightness
        distortion, 1 = background brightness), ``cd`` (normalised chromaticity distortion),
        ``shadow (H, W) bool`` (darker than the background, same chromaticity, not foreground),
        and the frame's ``gain``, ``noise_cd`` (CD noise scale, 1 = the model's σ) and
        ``noise_alpha`` (brightness noise scale).
    """
    p = params or BgSubParams()
    I = np.asarray(frame, np.float32)
    if I.shape != model.mean.shape:
        raise ValueError(f"frame {I.shape} does not match the background model {model.mean.shape}")
    g = _gain(I.sum(-1), model._lum)
    u, sw, ee0 = model._whitened                            # E/σ, 1/σ, |E/σ|²
    J = I * sw                                              # the frame in noise units
    ag = np.einsum("hwc,hwc->hw", J, u) / ee0               # alpha x gain: scale of E closest to I
    resid = J - ag[..., None] * u
    cd = np.sqrt(np.einsum("hwc,hwc->hw", resid, resid))
    alpha = ag / g
    se_alpha = 1.0 / (g * np.sqrt(ee0))                     # standard error of alpha for unit noise
    sub = (slice(None, None, 3), slice(None, None, 3))      # robust scales from a pixel subsample
    noise_cd = max(float(np.quantile(cd[sub], 0.4)) / _CHI2_Q40, 1.0)
    noise_a = max(float(np.median(np.abs(alpha[sub] - 1.0) / se_alpha[sub])) * _MAD_TO_SIGMA, 1.0)
    cd_n = cd / noise_cd
    a_noise = p.brightness_threshold * noise_a * se_alpha
    dark_thr = np.minimum(p.shadow_min, 1.0 - a_noise)
    bright_thr = np.maximum(p.highlight_max, 1.0 + a_noise)
    s_cd = cd_n / p.cd_threshold
    s_dark = (1.0 - alpha) / np.maximum(1.0 - dark_thr, 1e-3)
    s_bright = (alpha - 1.0) / (bright_thr - 1.0)
    s_lum = np.maximum(np.maximum(s_dark, s_bright), 0.0)
    s = np.maximum(s_cd, s_lum).astype(np.float32)
    # at the subject's border, chroma subsampled video (4:2:0: chroma at half resolution) bleeds
    # the subject's colour 1-2 px into the background with the luma intact: there the
    # chromaticity evidence must be `edge_cd_factor` times stronger
    s_edge = np.maximum(s_cd / p.edge_cd_factor, s_lum).astype(np.float32)
    shadow = (s < 1.0) & (alpha < 1.0 - a_noise)
    return {"evidence": s, "edge_evidence": s_edge, "alpha": alpha, "cd": cd_n, "shadow": shadow, "gain": g,
            "noise_cd": noise_cd, "noise_alpha": noise_a}


def clean_mask(mask: np.ndarray, params: BgSubParams | None = None) -> np.ndarray:
    """Morphological clean-up of a hard foreground mask ``(H, W) bool``: opening, closing,
    largest connected components, small enclosed holes filled. Returns ``(H, W) bool``."""
    p = params or BgSubParams()
    m = mask.astype(np.uint8)
    H, W = m.shape
    if p.open_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(p.open_px))
    if p.close_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(p.close_px))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros((H, W), bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep_min = max(p.keep_fraction * areas.max(), p.min_area_fraction * H * W)
    keep = np.zeros(n, bool)
    keep[1:] = areas >= keep_min
    out = keep[lab]
    if p.hole_fraction > 0:
        n, lab, stats, _ = cv2.connectedComponentsWithStats((~out).astype(np.uint8), connectivity=4)
        x, y, w, h, a = (stats[:, k] for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                               cv2.CC_STAT_HEIGHT, cv2.CC_STAT_AREA))
        inner = (x > 0) & (y > 0) & (x + w < W) & (y + h < H) & (a < p.hole_fraction * H * W)
        inner[0] = False
        out |= inner[lab]
    return out


def matte_frame(frame: np.ndarray, model: BackgroundModel, params: BgSubParams | None = None,
                info: dict | None = None) -> np.ndarray:
    """One video frame -> its matte.

    Args:
        frame: BGR ``(H, W, 3) uint8`` at full video resolution.
        model: background at the working resolution (``params.scale`` × the frame's); the
            frame is resized to it when they differ.
        info: optional dict updated with the frame's ``gain``, ``noise_cd``, ``noise_alpha``,
            ``foreground`` (fraction of pixels) and ``shadow`` (fraction of shadow pixels).

    Returns:
        ``(H, W) uint8``: foreground probability × 255.
    """
    p = params or BgSubParams()
    H, W = frame.shape[:2]
    work = frame if (H, W) == model.shape else cv2.resize(frame, model.shape[::-1], interpolation=cv2.INTER_AREA)
    ev = foreground_evidence(work, model, p)
    s = ev["evidence"]
    mask = clean_mask(s >= 1.0, p)
    sg = np.power(np.clip(ev["edge_evidence"], 0.0, 1e3), p.softness)
    prob = sg / (1.0 + sg)
    if p.edge_sigma > 0:
        prob = cv2.GaussianBlur(prob, (0, 0), p.edge_sigma)
    m8 = mask.astype(np.uint8)
    inner = cv2.erode(m8, _disk(p.edge_px)).astype(bool) if p.edge_px > 0 else mask
    band = cv2.dilate(m8, _disk(p.edge_px)).astype(bool) & ~inner if p.edge_px > 0 else np.zeros_like(mask)
    out = np.where(inner, 1.0, np.where(band, prob, 0.0)).astype(np.float32)
    if out.shape != (H, W):
        out = cv2.resize(out, (W, H), interpolation=cv2.INTER_LINEAR)
    if info is not None:
        info.update(gain=ev["gain"], noise_cd=ev["noise_cd"], noise_alpha=ev["noise_alpha"],
                    foreground=float(mask.mean()), shadow=float((ev["shadow"] & ~mask).mean()))
    return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------
# Video I/O
# ---------------------------------------------------------------------------
@contextlib.contextmanager
def open_video(path: str | os.PathLike):
    """``cv2.VideoCapture`` of a video file; :class:`FormatError` naming the file when OpenCV
    cannot open or decode it. Yields ``(capture, frame_count, fps, (W, H))``."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "video: file not found")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            raise FormatError(path, None, "video: OpenCV/FFmpeg cannot open it (corrupt, or an unsupported codec)")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 60.0
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if size[0] <= 0 or size[1] <= 0:
            raise FormatError(path, None, "video: no decodable video stream")
        yield cap, n, fps, size
    finally:
        cap.release()


def _working_size(size: tuple[int, int], scale: float) -> tuple[int, int]:
    return (max(8, int(round(size[0] * scale))), max(8, int(round(size[1] * scale))))


def _prep(frame: np.ndarray, wsize: tuple[int, int]) -> np.ndarray:
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if (frame.shape[1], frame.shape[0]) != wsize:
        frame = cv2.resize(frame, wsize, interpolation=cv2.INTER_AREA)
    return frame


def _sample_frames(path: Path, start: int, stop: int | None, samples: int, scale: float,
                   phase: float | None = None):
    """Up to ``samples`` frames evenly spaced in ``[start, stop)`` of a video, at the working size
    (``phase`` in [0, 1): at ``(k + phase) / samples`` of the range instead, ends excluded)."""
    with open_video(path) as (cap, n, _, size):
        stop = n if stop is None or (n > 0 and stop > n) else stop
        if n <= 0 or stop <= start:
            raise FormatError(path, None, f"video: no frames in the range {start}:{stop} (the video has {n})")
        k = min(samples, stop - start)
        if phase is None:
            idx = np.unique(np.linspace(start, stop - 1, k).round().astype(int))
        else:
            idx = np.unique(start + np.floor((np.arange(k) + phase) / k * (stop - start)).astype(int))
        wsize = _working_size(size, scale)
        frames = []
        if (idx[-1] - idx[0]) <= 30 * len(idx):
            # dense samples: read forward (grab() skips decoding-to-BGR), exact for any codec
            if start:
                cap.set(cv2.CAP_PROP_POS_FRAMES, int(start))
            want, i = set(idx.tolist()), int(start)
            while i <= idx[-1] and cap.grab():
                if i in want:
                    ok, f = cap.retrieve()
                    if ok:
                        frames.append(_prep(f, wsize))
                i += 1
        else:
            for i in idx:   # sparse samples: seek (the nearest key frame, then decode forward)
                cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
                ok, f = cap.read()
                if ok:
                    frames.append(_prep(f, wsize))
        if not frames:
            raise FormatError(path, None, "video: cannot decode any frame")
        return frames


def background_from_video(path: str | os.PathLike, params: BgSubParams | None = None, start: int = 0,
                          stop: int | None = None) -> BackgroundModel:
    """Median background of frames ``[start, stop)`` of a video (``params.samples`` of them,
    evenly spaced): the whole video (temporal median) or a range without the subject."""
    p = params or BgSubParams()
    path = Path(path)
    frames = _sample_frames(path, start, stop, p.samples, p.scale)
    return BackgroundModel.from_frames(frames, p, source=f"median of {len(frames)} frames of {path.name}"
                                                         f"[{start}:{'' if stop is None else stop}]")


def background_from_videos(paths, params: BgSubParams | None = None) -> BackgroundModel:
    """Median background over frames sampled from several videos of **one static camera**
    (e.g. every sequence it recorded): the subject stands in different places in different
    sequences, so this works where one sequence's median fails (a subject who stays put,
    as in range-of-motion takes). About ``params.samples`` frames in all, spread over the
    videos (one each from evenly spaced videos when there are more videos than samples);
    brightness differences between takes are normalised like flicker. Unreadable videos are
    skipped (their own matting reports them); :class:`FormatError` when none is readable."""
    p = params or BgSubParams()
    paths = [Path(x) for x in paths]
    if not paths:
        raise ValueError("background_from_videos needs at least one video")
    if len(paths) > p.samples:
        paths = [paths[i] for i in np.unique(np.linspace(0, len(paths) - 1, p.samples).round().astype(int))]
    per = -(-p.samples // len(paths))
    frames, size, used, errors = [], None, 0, []
    for i, path in enumerate(paths):
        try:   # staggered positions: takes often start alike (the calibration T-pose)
            fr = _sample_frames(path, 0, None, per, p.scale, phase=(i + 0.5) / len(paths))
        except FormatError as e:
            errors.append(e)
            continue
        if size is not None and fr[0].shape != size:
            raise FormatError(path, None, f"video: {fr[0].shape[1]}x{fr[0].shape[0]} at the working scale, "
                                          f"the camera's other videos {size[1]}x{size[0]}")
        size = fr[0].shape
        frames += fr
        used += 1
    if not frames:
        raise errors[0]
    return BackgroundModel.from_frames(frames, p, source=f"median of {len(frames)} frames of {used} videos")


def background_from_image(path: str | os.PathLike, params: BgSubParams | None = None,
                          size: tuple[int, int] | None = None) -> BackgroundModel:
    """Background from a clean-plate image (any format ``cv2.imread`` reads) or video.
    ``size``: the (W, H) of the videos it is for (the plate must have it)."""
    p = params or BgSubParams()
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "background: file not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:       # not an image: a clean-plate video
        with open_video(path) as (_, _, _, vsize):
            pass
        if size is not None and vsize != tuple(size):
            raise FormatError(path, None, f"background: clean plate is {vsize[0]}x{vsize[1]}, the video {size[0]}x{size[1]}")
        return background_from_video(path, p)
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        raise FormatError(path, None, f"background: clean plate is {img.shape[1]}x{img.shape[0]}, "
                                      f"the video {size[0]}x{size[1]}")
    wsize = _working_size((img.shape[1], img.shape[0]), p.scale)
    return BackgroundModel.from_frames([_prep(img, wsize)], p, source=f"clean plate {path.name}")


def subtract_video(video: str | os.PathLike, out: str | os.PathLike, background: BackgroundModel | None = None,
                   params: BgSubParams | None = None, progress: bool = False) -> dict:
    """Write the matte video of ``video`` to ``out`` (FFV1, atomic, streaming).

    Args:
        video: a camera video (any format OpenCV/FFmpeg decodes).
        out: the ``..._matte.mkv`` to write (:class:`totalcap.sim.formats.mattes.MatteWriter`).
        background: the model (working resolution); None = the temporal median of ``video``.
        progress: a tqdm bar over the frames.

    Returns:
        a summary: ``frames``, ``frames_in_header``, ``fps``, ``size``, ``background`` and the
        per-frame means of ``gain``, ``noise_cd``, ``foreground``, ``shadow``.
    """
    from totalcap.sim.formats.mattes import MatteWriter

    p = params or BgSubParams()
    video = Path(video)
    if background is None:
        background = background_from_video(video, p)
    stats = {"gain": 0.0, "noise_cd": 0.0, "noise_alpha": 0.0, "foreground": 0.0, "shadow": 0.0}
    with open_video(video) as (cap, n, fps, size):
        wsize = _working_size(size, p.scale)
        if background.shape != (wsize[1], wsize[0]):
            raise UserError(f"{video}: background model is {background.shape[1]}x{background.shape[0]}, "
                            f"the video works at {wsize[0]}x{wsize[1]}")
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=n if n > 0 else None, desc=video.name, unit="frame", leave=False)
        count = 0
        try:
            with MatteWriter(out, size[0], size[1], fps) as w:
                while True:
                    ok, f = cap.read()
                    if not ok:
                        break
                    if f.ndim == 2:
                        f = cv2.cvtColor(f, cv2.COLOR_GRAY2BGR)
                    info: dict = {}
                    m = matte_frame(f, background, p, info)
                    w.write(m)
                    for k in stats:
                        stats[k] += info[k]
                    count += 1
                    if bar is not None:
                        bar.update(1)
                if count == 0:
                    raise FormatError(video, None, "video: cannot decode any frame")
        finally:
            if bar is not None:
                bar.close()
    return {"video": str(video), "matte": str(out), "frames": count, "frames_in_header": n, "fps": fps,
            "size": list(size), "background": background.source,
            **{f"mean_{k}": round(v / count, 4) for k, v in stats.items()}}
