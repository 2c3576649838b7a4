"""Output paths checked before the work starts, and a result kept when writing it fails at the end.

:func:`check_output_dir` and :func:`check_output_file` run before a command does anything
long: a folder that would sit under a regular file, a path that is a folder where a file
is wanted (or the reverse), a place this process cannot write in, each gives one
:class:`~totalcap.sim.core.errors.UserError` naming the option and the path. Nothing is
created: the nearest existing ancestor is probed with a temporary file that is removed
at once. :func:`write_text_or_fallback` writes a finished result and, when the named
path still fails (the disk filled, the folder vanished), writes it beside it, in the
working folder or in the temporary folder instead and says where.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from totalcap.sim.core.errors import UserError, atomic_write_text


def _existing_ancestor(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe(folder: Path) -> str | None:
    """None when a file can be created in ``folder``, else the reason."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return "permission denied"
    try:
        fd, tmp = tempfile.mkstemp(prefix=".totalcap-probe-", dir=folder)
    except OSError as e:
        return e.strerror or str(e)
    os.close(fd)
    os.unlink(tmp)
    return None


def _check_place(path: Path, option: str) -> None:
    """The folder ``path`` would be written in exists or can be made, and is writable."""
    anc = _existing_ancestor(path.parent if path.parent != path else path)
    if not anc.is_dir():
        raise UserError(f"{option} {path}: {anc} is a file, not a folder")
    why = _probe(anc)
    if why is not None:
        raise UserError(f"{option} {path}: cannot write in {anc} ({why})")


def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """Check that ``path`` is, or can become, a folder this process can write in (creates nothing)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise UserError(f"{option} {path}: exists and is not a folder")
        why = _probe(path)
        if why is not None:
            raise UserError(f"{option} {path}: cannot write in it ({why})")
        return path
    _check_place(path, option)
    return path


def check_output_file(path: str | os.PathLike, option: str = "--out") -> Path:
    """Check that ``path`` can be written as a file (it is not a folder; its folder is writable)."""
    path = Path(path)
    if str(path) == "" or path.is_dir() or str(path).endswith(os.sep):
        raise UserError(f"{option} {path}: is a folder, not a file name")
    if path.exists() and not path.is_file():
        raise UserError(f"{option} {path}: exists and is not a regular file")
    _check_place(path, option)
    return path


def write_text_or_fallback(path: str | os.PathLike, text: str) -> tuple[Path, str | None]:
    """Write ``text`` to ``path`` atomically; if that fails, to a new file beside it, in the working
    folder or in the temporary folder. Returns (the path written, None) or (the fallback written,
    why ``path`` failed). Raises :class:`UserError` only when every place fails."""
    path = Path(path)
    try:
        atomic_write_text(path, text)
        return path, None
    except OSError as e:
        why = e.strerror or str(e)
    name = Path(path.name or "results.json")
    fname = f"{name.stem}.unsaved-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}{name.suffix or '.txt'}"
    for folder in (path.parent, Path.cwd(), Path(tempfile.gettempdir())):
        target = folder / fname
        try:
            with open(target, "x", newline="\n") as f:
                f.write(text)
            return target, why
        except OSError:
            continue
    raise UserError(f"{path}: cannot write ({why}), nor a copy beside it, in {Path.cwd()} or "
                    f"{tempfile.gettempdir()}")
