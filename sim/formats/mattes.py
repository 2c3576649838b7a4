"""Matte videos: lossless FFV1 in Matroska, 8-bit grey, one video per camera.

File: ``TC_S{n}_{seq}_cam{k}_matte.mkv`` (the project's naming; FORMATS.md marks the
real archives' matte naming unconfirmed). Pixel value = foreground probability × 255,
frame ``i`` of the video is line ``i`` of the ground truth (60 Hz). Frames are
``(H, W) uint8`` with ``v`` the row and ``u`` the column.

Facts checked here (OpenCV 4.x / 5.x wheels with their bundled FFmpeg; see
``tests/sim/test_totalcapture_format.py``):

* ``cv2.VideoWriter(path, fourcc('FFV1'), fps, (W, H), isColor=False)`` writes grey
  FFV1 and ``cv2.VideoCapture`` reads it back **pixel-exact** (random data round trip).
* OpenCV's FFmpeg writer silently crops odd widths / heights to even. The writer here
  pads odd sizes with zero columns / rows on the right / bottom; readers crop back when
  given the true ``size`` (the generator's readers take it from ``calibration.cal``).
* FFmpeg's Matroska muxer writes a random SegmentUID and TrackUID (OpenCV offers no way
  to pass the muxer's ``bitexact`` flag), so two identical runs differ in 44 bytes.
  :func:`canonicalize_mkv` rewrites those ids in place with deterministic values
  (SegmentUID from the file name, TrackUID 1) and fixes the CRC-32 elements, so the same
  frames give the same bytes. It does not depend on an ``ffmpeg`` executable.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from totalcap.sim.core.errors import FormatError, atomic_path

FOURCC = "FFV1"


class StreamWriter:
    """Context-manager plumbing of the streaming writers: ``close()`` on success, ``abort()`` on error
    (so no half-written output is left under the final name)."""

    def __enter__(self):
        return self

    def __exit__(self, et, e, tb):
        if et is None:
            self.close()
        else:
            self.abort()


class MatteWriter(StreamWriter):
    """Streaming writer of one grey FFV1 matte video (memory flat in its length).

    Writes to a temporary file beside ``path``; :meth:`close` canonicalises it and
    renames it onto ``path``. Leaving a ``with`` block by an exception removes the
    temporary file, so no half-written video ever carries the final name.

    Args:
        path: the ``.mkv`` to write.
        width, height: frame size in pixels (odd sizes are padded, see module doc).
        fps: frame rate, Hz.
    """

    def __init__(self, path: str | os.PathLike, width: int, height: int, fps: float = 60.0):
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self._pw, self._ph = self.width + self.width % 2, self.height + self.height % 2
        self._ctx = atomic_path(self.path, suffix=".mkv")
        self._tmp = self._ctx.__enter__()
        self._vw = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*FOURCC), float(fps),
                                   (self._pw, self._ph), isColor=False)
        if not self._vw.isOpened():
            self.abort()
            raise RuntimeError(f"OpenCV cannot open an FFV1 writer for {self.path} (no FFmpeg backend?)")
        self.frames = 0

    def write(self, frame: np.ndarray) -> None:
        """Append one frame ``(H, W) uint8``."""
        f = np.asarray(frame)
        if f.shape != (self.height, self.width) or f.dtype != np.uint8:
            raise ValueError(f"{self.path.name}: frame must be ({self.height}, {self.width}) uint8, "
                             f"got {f.shape} {f.dtype}")
        if (self._pw, self._ph) != (self.width, self.height):
            f = np.pad(f, ((0, self._ph - self.height), (0, self._pw - self.width)))
        self._vw.write(np.ascontiguousarray(f))
        self.frames += 1

    def close(self) -> None:
        """Finish the video and rename it onto its final name."""
        if self._vw is None:
            return
        self._vw.release()
        self._vw = None
        try:
            canonicalize_mkv(self._tmp, uid_seed=self.path.name)
        except BaseException as e:
            self._ctx.__exit__(type(e), e, e.__traceback__)
            raise
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the video: nothing is left under the final or the temporary name."""
        if self._vw is not None:
            self._vw.release()
            self._vw = None
        err = RuntimeError("aborted")
        with contextlib.suppress(RuntimeError):
            self._ctx.__exit__(RuntimeError, err, None)



@contextlib.contextmanager
def _quiet_opencv():
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    lvl = log.getLogLevel() if log is not None else None
    if lvl is not None:  # errors only: silences the 'BGR conversion turned OFF' warning
        log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        if lvl is not None:
            log.setLogLevel(lvl)


class MatteReader:
    """Read a matte video frame by frame: iterate for ``(H, W) uint8`` frames.

    Args:
        path: the ``.mkv``.
        size: ``(width, height)`` of the true image (crops the writer's padding of odd
            sizes); ``None`` keeps the decoded size.
    """

    def __init__(self, path: str | os.PathLike, size: tuple[int, int] | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise FormatError(self.path, None, "matte video: file not found")
        with _quiet_opencv():
            self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
        if not self._cap.isOpened():
            raise FormatError(self.path, None, "matte video: OpenCV/FFmpeg cannot open it")
        self.size = size
        self.index = 0

    @property
    def num_frames(self) -> int:
        """Frame count from the container (may be approximate for damaged files)."""
        return int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))

    def seek(self, frame: int) -> None:
        """Position the reader at ``frame`` (0-based); FFV1 is intra-only, so seeking is exact."""
        if frame != self.index:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, int(frame))
            self.index = int(frame)

    def read(self) -> np.ndarray | None:
        """The next frame ``(H, W) uint8``, or ``None`` at the end."""
        ok, f = self._cap.read()
        if not ok:
            return None
        if f.ndim == 3:
            f = f[..., 0]
        if self.size is not None:
            w, h = self.size
            if f.shape[0] < h or f.shape[1] < w:
                raise FormatError(self.path, None, f"frame {self.index}: decoded size {f.shape[1]}x{f.shape[0]} "
                                                   f"is smaller than the calibrated {w}x{h}")
            f = f[:h, :w]
        self.index += 1
        return np.ascontiguousarray(f)

    def __iter__(self):
        while (f := self.read()) is not None:
            yield f

    def close(self) -> None:
        self._cap.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_matte_video(path: str | os.PathLike, frames: np.ndarray, fps: float = 60.0) -> None:
    """Write ``frames (T, H, W) uint8`` as one FFV1 matte video (atomic)."""
    frames = np.asarray(frames)
    with MatteWriter(path, frames.shape[2], frames.shape[1], fps) as w:
        for f in frames:
            w.write(f)


def read_matte_video(path: str | os.PathLike, size: tuple[int, int] | None = None) -> np.ndarray:
    """All frames of a matte video ``(T, H, W) uint8`` (use :class:`MatteReader` to stream)."""
    with MatteReader(path, size) as r:
        fr = list(r)
    return np.stack(fr) if fr else np.zeros((0, 0, 0), np.uint8)


# ---------------------------------------------------------------------------
# Deterministic Matroska ids
# ---------------------------------------------------------------------------
_SEGMENT = 0x18538067
_MASTERS = {0x1549A966, 0x1654AE6B, 0xAE, 0x1254C367, 0x7373, 0x63C0}  # Info Tracks TrackEntry Tags Tag Targets
_REWRITE = {0x1549A966, 0x1654AE6B, 0x1254C367}                        # level-1 elements holding ids
_SEGMENT_UID, _TRACK_UID, _TAG_TRACK_UID, _CRC32 = 0x73A4, 0x73C5, 0x63C5, 0xBF


def _vint(buf: bytes, pos: int, keep_marker: bool) -> tuple[int, int]:
    b = buf[pos]
    n = 1
    while n <= 8 and not b & (0x80 >> (n - 1)):
        n += 1
    if n > 8:
        raise ValueError(f"bad EBML vint at byte {pos}")
    v = b if keep_marker else b & (0xFF >> n)
    for i in range(1, n):
        v = (v << 8) | buf[pos + i]
    return v, n


def _patch_master(body: bytearray, uid_seed: str) -> None:
    """Rewrite the ids inside ``body`` (a master element's payload) and refresh its CRC-32."""
    pos, crc_at = 0, None
    while pos < len(body):
        eid, n1 = _vint(body, pos, True)
        size, n2 = _vint(body, pos + n1, False)
        start = pos + n1 + n2
        end = start + size
        if eid == _CRC32 and pos == 0:
            crc_at = start
        elif eid == _SEGMENT_UID:
            body[start:end] = hashlib.sha256(uid_seed.encode()).digest()[:size]
        elif eid in (_TRACK_UID, _TAG_TRACK_UID):
            body[start:end] = (1).to_bytes(size, "big")
        elif eid in _MASTERS:
            sub = bytearray(body[start:end])
            _patch_master(sub, uid_seed)
            body[start:end] = sub
        pos = end
    if crc_at is not None:
        body[crc_at:crc_at + 4] = struct.pack("<I", zlib.crc32(bytes(body[crc_at + 4:])) & 0xFFFFFFFF)


def canonicalize_mkv(path: str | os.PathLike, uid_seed: str) -> None:
    """Replace the random SegmentUID / TrackUID of a Matroska file in place (same length).

    Only the small Info, Tracks and Tags elements are read; clusters are skipped, so
    memory stays flat. ``uid_seed`` (e.g. the file name) determines the SegmentUID.
    """
    path = Path(path)
    with open(path, "r+b") as f:
        head = f.read(64)
        eid, n1 = _vint(head, 0, True)
        size, n2 = _vint(head, n1, False)
        pos = n1 + n2 + size                      # skip the EBML header
        f.seek(pos)
        head = f.read(16)
        eid, n1 = _vint(head, 0, True)
        if eid != _SEGMENT:
            raise FormatError(path, None, "matroska: no Segment after the EBML header")
        seg_size, n2 = _vint(head, n1, False)
        pos += n1 + n2
        seg_end = os.path.getsize(path) if seg_size == (1 << (7 * n2)) - 1 else pos + seg_size
        while pos < seg_end:
            f.seek(pos)
            head = f.read(16)
            if len(head) < 2:
                break
            eid, n1 = _vint(head, 0, True)
            size, n2 = _vint(head, n1, False)
            start = pos + n1 + n2
            if eid in _REWRITE:
                f.seek(start)
                body = bytearray(f.read(size))
                _patch_master(body, uid_seed)
                f.seek(start)
                f.write(body)
            pos = start + size
