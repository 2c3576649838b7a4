"""Errors a user can act on, and atomic file writes.

:class:`UserError` (and its :class:`FormatError`) are the mistakes of the user's
input: the command line prints their message to stderr and exits non-zero, with
no traceback. Everything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


class UserError(Exception):
    """A problem with the user's input or arguments; the CLI prints the message only."""


class ModalityUnavailable(ValueError):
    """One modality cannot be estimated on this input, though the input is well formed (e.g. a
    rig whose cameras do not see a common floor region): a caller may go on without it."""


class FormatError(UserError, ValueError):
    """A malformed input file. The message names the file, the line (1-based) and the field."""

    def __init__(self, path, line: int | None, message: str):
        self.path = str(path)
        self.line = line
        self.detail = message
        where = f"{self.path}:{line}" if line else self.path
        super().__init__(f"{where}: {message}")

    def __reduce__(self):  # picklable across worker processes (its args differ from __init__'s)
        return (type(self), (self.path, self.line, self.detail))


def _read_umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


_UMASK = _read_umask()


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    On an exception the temporary file is removed, so no half-written output is
    ever left under the final name.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)     # mkstemp makes 0600; a finished output gets the usual mode
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file + rename), ``\\n`` line endings."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="\n") as f:
            f.write(text)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB chunks)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
