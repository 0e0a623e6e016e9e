"""Atomic file output: a failed run leaves no half-written file behind.

Temporaries sit beside the output (``.<name>.XXXXXXXX``) and hold an advisory lock (``flock``) for
as long as the process writing them lives. A run killed mid-write (``kill -9``) leaves its temporary
behind with the lock released; the next run writing the same output removes such stale temporaries
of its own output name, and never one whose lock is held (a run still going).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .exceptions import ValidationError

__all__ = ["atomic_write", "atomic_folder", "write_json", "write_text", "read_json", "remove_stale_temporaries"]

try:
    import fcntl
except ImportError:  # not POSIX: no locks, and no clean-up of stale temporaries
    fcntl = None  # type: ignore[assignment]


def _lock(path: str) -> int | None:
    """Open ``path`` and hold an exclusive lock on it; the descriptor (None without ``fcntl``)."""
    if fcntl is None:
        return None
    fd = os.open(path, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def _unlock(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)


def remove_stale_temporaries(path: str | os.PathLike[str], *, folder: bool = False) -> list[Path]:
    """Remove the temporaries of ``path`` (``.<name>.XXXXXXXX[suffix]`` beside it; no suffix for a
    ``folder``) that no live process holds.

    Returns
    -------
    list of Path
        What was removed.
    """
    if fcntl is None:
        return []
    path = Path(path)
    pattern = re.compile(re.escape(f".{path.name}.") + r"[A-Za-z0-9_]{8}" + re.escape("" if folder else path.suffix) + "$")
    removed = []
    try:
        siblings = list(path.parent.iterdir())
    except OSError:
        return []
    for cand in siblings:
        if not pattern.match(cand.name) or cand.is_symlink():
            continue
        try:
            fd = os.open(cand, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held: a run still writing it
            os.close(fd)
            continue
        try:
            if cand.is_dir():
                shutil.rmtree(cand, ignore_errors=True)
            else:
                cand.unlink(missing_ok=True)
            removed.append(cand)
        finally:
            os.close(fd)
    return removed


def atomic_write(path: str | os.PathLike[str], writer: Callable[[str], None]) -> Path:
    """Call ``writer(tmp_path)`` and move the result onto ``path`` only if it succeeds.

    Parameters
    ----------
    path : path-like
        Final file name; its folder is created if needed.
    writer : callable
        Writes the whole file to the temporary path it is given.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    if fcntl is not None:  # locked from its creation: no other run takes it for a stale one
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        lock: int | None = fd
    else:
        os.close(fd)
        lock = None
    try:
        writer(tmp)
        # mkstemp makes the file private (0600); give it the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        _unlock(lock)
    return path


def atomic_folder(out_dir: str | os.PathLike[str], fill: Callable[[Path], Any]) -> list[Path]:
    """Call ``fill(tmp_dir)`` on a temporary sibling of ``out_dir``, then move its files into ``out_dir``.

    A failure in ``fill`` leaves ``out_dir`` untouched (not even created).

    Returns
    -------
    list of Path
        The files moved into ``out_dir``, sorted by name.
    """
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out, folder=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    lock = _lock(str(tmp))
    try:
        fill(tmp)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for f in sorted(tmp.iterdir()):
            os.replace(f, out / f.name)
            written.append(out / f.name)
        return written
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        _unlock(lock)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda p: Path(p).write_text(text, encoding="utf-8"))


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (NaN is refused, not written)."""
    return write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike[str], what: str, error: type[ValidationError] = ValidationError) -> Any:
    """Read a JSON file, turning a missing file or invalid JSON into ``error`` naming ``what``.

    Parameters
    ----------
    path : path-like
        The file.
    what : str
        What the file is, for messages (e.g. ``"model file"``).
    error : type
        The exception class to raise (a :class:`~adaptive_ies.exceptions.ValidationError`).
    """
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a directory, not a file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{what} {path} is not valid JSON: {exc}") from None
