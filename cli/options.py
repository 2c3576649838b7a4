"""Argument types of the command line: numbers checked for finiteness and range at parse time.

Each factory returns a callable for ``argparse``'s ``type=``; a bad value (``nan``, ``inf``,
out of range, not a number) becomes argparse's one-line error, exit status 2, before the
command starts. The bounds are generous: they keep out what cannot be meant (a negative
count, a 10^20-frame motion), not unusual but valid runs.
"""
from __future__ import annotations

import argparse
import math

SEED_MAX = 2**32 - 1
"""Largest seed (numpy's and torch's generators both take 0 .. 2^32 - 1 from every code path)."""


def integer(lo: int | None = None, hi: int | None = None, what: str = "an integer"):
    """An ``int`` in ``[lo, hi]`` (either bound may be None)."""

    def parse(text: str) -> int:
        try:
            v = int(text.strip())
        except (ValueError, AttributeError):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected {what} in {_range(lo, hi)}, got {text!r}")
        return v

    parse.__name__ = "integer"          # argparse names the type in "invalid <name> value"
    return parse


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, what: str = "a number"):
    """A finite ``float`` in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``); nan and inf are refused."""

    def parse(text: str) -> float:
        try:
            v = float(text.strip())
        except (ValueError, AttributeError):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected {what} in {_range(lo, hi, lo_open)}, got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


def _range(lo, hi, lo_open: bool = False) -> str:
    left = "(" if lo_open else "["
    return f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]"


seed = integer(0, SEED_MAX, "a seed")
count = integer(1, None, "a positive integer")
workers = integer(1, 1024, "a number of worker processes")
subjects = integer(1, 999, "a number of subjects")
frames = integer(1, None, "a positive number of frames")
seconds = number(0.0, 24 * 3600.0, lo_open=True, what="a duration in seconds")
positive = number(0.0, None, lo_open=True, what="a positive number")


def text(value: str) -> str:
    """A non-empty string (a path, a name, a list): '' is refused rather than read as "the default"."""
    if not value.strip():
        raise argparse.ArgumentTypeError("expected a value, got an empty string")
    return value


def path(value: str):
    """A non-empty path, as a :class:`pathlib.Path`."""
    from pathlib import Path

    return Path(text(value))


def device(value: str) -> str:
    """A torch device this machine has: 'cpu', 'auto', 'cuda', 'cuda:K' (K < the GPU count), ..."""
    check_device(text(value), argparse.ArgumentTypeError)
    return value


def check_device(name: str, error=ValueError) -> None:
    """Raise ``error`` unless ``name`` is 'auto' or a torch device present here."""
    if name == "auto":
        return
    import torch

    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise error(f"expected a torch device such as cpu, cuda or cuda:0, got {name!r}") from None
    if dev.type == "cuda" and (not torch.cuda.is_available() or (dev.index or 0) >= torch.cuda.device_count()):
        raise error(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    if dev.type not in ("cpu", "cuda", "mps"):
        raise error(f"device {name!r}: only cpu, cuda and mps are supported")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise error(f"device {name!r}: MPS is not available on this machine")
