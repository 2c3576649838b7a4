"""Streams of unequal length aligned to one frame index, by an explicit rule.

The streams of one TotalCapture sequence (ground truth, IMU, matte videos) differ slightly
in length in the real data. :func:`align_streams` states the rule and returns the common
index; :mod:`totalcap.sim.formats.totalcapture` applies it when loading, and
:mod:`totalcap.sim.preprocess.streams` measures the lag for the rule ``'auto'``.
Lags are in frames, positive = late (stream frame ``j + lag`` is reference frame ``j``).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

RULES = ("start", "end", "auto")


@dataclass
class Alignment:
    """A common frame index over several streams.

    Attributes:
        rule: the rule used.
        num_frames: ``T``, frames every stream has.
        offsets: stream -> index in that stream of common frame 0.
        lengths: stream -> its length.
    """

    rule: str
    num_frames: int
    offsets: dict
    lengths: dict

    @property
    def slices(self) -> dict:
        """stream -> ``slice`` of its frames that make the common index."""
        return {s: slice(o, o + self.num_frames) for s, o in self.offsets.items()}

    @property
    def dropped(self) -> dict:
        """stream -> (frames cut at the start, frames cut at the end)."""
        return {s: (o, self.lengths[s] - o - self.num_frames) for s, o in self.offsets.items()}

    def to_dict(self) -> dict:
        return {"rule": self.rule, "num_frames": int(self.num_frames),
                "offsets": {k: int(v) for k, v in self.offsets.items()},
                "dropped": {k: [int(a), int(b)] for k, (a, b) in self.dropped.items()}}


def align_streams(lengths: Mapping[str, int], rule: str = "start", lag: int | Mapping[str, int] | None = None,
                  ref: str | None = None, report=None) -> Alignment:
    """Align streams of unequal length to one frame index, by an explicit rule.

    Stream ``s`` frame ``j + d_s`` is reference frame ``j``, with

    * ``'start'``: ``d_s = lag_s`` (the first frames are the same instant);
    * ``'end'``:   ``d_s = (L_s - L_ref) + lag_s`` (the last frames are);
    * ``'auto'``:  ``d_s = lag_s`` where ``lag_s`` is *measured* (:func:`~totalcap.sim.preprocess.streams.estimate_lag` with
      ``search='both'`` returns the start-referenced offset); ``lag`` is required.

    The result keeps the frames every stream has (``T = min(L_s - d_s) - max(-d_s)``).

    Args:
        lengths: stream name -> number of frames (e.g. ``{'gt': 4901, 'imu': 4903, 'video': 4900}``).
        rule: ``'start'``, ``'end'`` or ``'auto'``.
        lag: frames each stream lags the reference: an int applies to ``'imu'``, a mapping to the
            streams it names; others 0. Positive = late.
        ref: the reference stream (default ``'gt'`` when present, else the first).
        report: a ``StreamReport`` (:mod:`totalcap.sim.preprocess.streams`) to record the lengths and the alignment in.

    Returns:
        :class:`Alignment` (``.slices``, ``.offsets``, ``.num_frames``, ``.dropped``).
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    lengths = {k: int(v) for k, v in lengths.items()}
    if not lengths:
        return Alignment(rule, 0, {}, {})
    ref = ref or ("gt" if "gt" in lengths else next(iter(lengths)))
    if ref not in lengths:
        raise ValueError(f"reference stream {ref!r} not among {list(lengths)}")
    if lag is None:
        if rule == "auto":
            raise ValueError("rule='auto' needs the measured lag: lag=estimate_lag(..., search='both').frames")
        lags = {}
    elif isinstance(lag, Mapping):
        lags = {k: int(v) for k, v in lag.items()}
        unknown = set(lags) - set(lengths)
        if unknown:
            raise ValueError(f"lag for unknown stream(s) {sorted(unknown)}")
    else:
        if "imu" not in lengths:
            raise ValueError("an int lag applies to the 'imu' stream, which is not among the lengths")
        lags = {"imu": int(lag)}
    L0 = lengths[ref]
    d = {s: (L - L0 if rule == "end" else 0) + lags.get(s, 0) for s, L in lengths.items()}
    lo = max(-v for v in d.values())
    hi = min(L - d[s] for s, L in lengths.items())
    T = max(0, hi - lo)
    al = Alignment(rule, T, {s: lo + d[s] for s in lengths}, lengths)
    if report is not None:
        report.lengths.update(lengths)
        report.alignment = al.to_dict()
    return al
