"""The runtime's durable files: the JSON-lines log (the write-ahead journal) and the checkpoint.

The log holds one JSON object a line. Each tick's record carries, under ``"resume"``, everything a
resumed run needs (the controllers' dynamic states, the mode, the watchdog; see
:meth:`~adaptive_ies.runtime.loop.Runtime.resume_state`); it is written and flushed to the kernel
before the tick's command leaves (a killed process loses none of it) and ``fdatasync``'d before the
next command leaves, or before its own with ``[files] sync = "before_command"``: one flush to the
disk per tick (:meth:`TickLog.sync`, which the loop runs in a thread). Events (mode
changes, watchdog actions, ...) are written and flushed when they happen and reach the disk with the
next tick's record (or when the log is closed); an event of a tick that never completed is cut with it.

The checkpoint file holds the same state in full (with the controllers' designs, which a resume
checks), written atomically (a temporary file, fsync, rename): at the first tick of a fresh run,
every :data:`CHECKPOINT_REFRESH_S` seconds in a thread after a tick's command, and when the run
stops. A resumed run
takes the newer of the checkpoint and the log's last complete record (normally the log's: at most
one period old). On resume a torn last line and every record of the resumed tick or later are cut,
found from the end of the file (:meth:`TickLog._repair`), so the log has no torn and no duplicated
record. (The folder is not fsync'd: if a power loss undoes the checkpoint's rename, the older
checkpoint and the log's records still give the newest state.)
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any, Iterator

from ..exceptions import CheckpointError
from ..io import atomic_write

try:
    import fcntl
except ImportError:  # Windows has no fcntl: no lock there, as in adaptive_ies.io
    fcntl = None  # type: ignore[assignment]

__all__ = ["RunLock", "TickLog", "since_process_start", "write_durable_json", "read_checkpoint", "read_log", "last_record", "clean_json",
           "CHECKPOINT_REFRESH_S"]

#: Wall seconds between rewrites of the checkpoint file (the log's records carry the state in between).
CHECKPOINT_REFRESH_S = 10.0
#: How much of a log's end is read at a time when looking for its last records [bytes].
_TAIL_CHUNK = 1 << 16


def clean_json(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None (strict JSON), numpy scalars and arrays as Python values."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if hasattr(obj, "tolist"):
        return clean_json(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_durable_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as JSON to ``path``: a temporary file beside it, fsync, rename
    (:func:`~adaptive_ies.io.atomic_write`, which also removes a killed run's stale temporaries)."""
    data = (json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n").encode()

    def writer(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())

    return atomic_write(path, writer)


def read_checkpoint(path: Path) -> dict[str, Any] | None:
    """The runtime checkpoint at ``path``, or None when there is none; a corrupt one raises."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise CheckpointError(f"cannot read the checkpoint {path} ({exc})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: not a readable checkpoint ({exc}); move it away to start afresh") from None
    if not isinstance(doc, dict) or doc.get("format") != "adaptive-ies/runtime-checkpoint":
        raise CheckpointError(f"{path}: not a runtime checkpoint; move it away to start afresh")
    return doc


def read_log(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every complete record of a log (a torn last line is skipped)."""
    out = []
    with open(path, "rb") as fh:
        for line in fh:
            if not line.endswith(b"\n"):
                break
            out.append(json.loads(line))
    return out


def _tail_lines(fh: Any, size: int) -> Iterator[tuple[int, bytes]]:
    """The lines of an open binary file of ``size`` bytes, from its end backwards.

    Yields ``(offset, line)``: the last line first (without a newline when the file is torn).
    """
    start = size
    data = b""  # the file's bytes from ``start`` up to the lines already yielded
    while data or start > 0:
        cut = data.rfind(b"\n", 0, len(data) - 1) if data else -1
        if cut < 0 and start > 0:
            begin = max(0, start - _TAIL_CHUNK)
            fh.seek(begin)
            data = fh.read(start - begin) + data
            start = begin
            continue
        yield start + cut + 1, data[cut + 1:]
        data = data[:cut + 1]


def last_record(path: str | os.PathLike[str], key: str) -> dict[str, Any] | None:
    """The last complete record of the log at ``path`` that has ``key`` (None: no log or none has it).

    Read from the end of the file, so it costs the same for a log of a minute or of a month.
    """
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        return None
    with fh:
        size = os.fstat(fh.fileno()).st_size
        for _, line in _tail_lines(fh, size):
            if not line.endswith(b"\n") or key.encode() not in line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict) and key in rec:
                return rec
    return None


class TickLog:
    """The JSON-lines log: records appended and flushed; :meth:`sync` makes them durable.

    Parameters
    ----------
    path : Path
        The log file.
    next_tick : int or None
        Resuming from a checkpoint: the tick that runs next (records of it and later are dropped,
        with a torn last line). None: a fresh run (an existing log is moved to ``<name>.prev``).
    """

    def __init__(self, path: Path, next_tick: int | None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.dropped = 0
        if next_tick is None:
            if self.path.exists():
                os.replace(self.path, self.path.with_name(self.path.name + ".prev"))
        elif self.path.exists():
            self._repair(next_tick)
        self._fh = open(self.path, "ab")
        self.records = 0

    def _repair(self, next_tick: int) -> None:
        """Keep the complete records of ticks before ``next_tick``; cut the rest (found from the end)."""
        with open(self.path, "r+b") as fh:
            size = os.fstat(fh.fileno()).st_size
            keep_bytes = 0
            for offset, line in _tail_lines(fh, size):
                rec = None
                if line.endswith(b"\n"):
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError:
                        rec = None
                if isinstance(rec, dict) and int(rec.get("tick", -1)) < next_tick:
                    keep_bytes = offset + len(line)
                    break
                self.dropped += 1
            if keep_bytes < size:
                fh.truncate(keep_bytes)
                fh.flush()
                os.fsync(fh.fileno())

    def append(self, record: dict[str, Any], *, sync: bool = True) -> None:
        """Write one record (strict JSON: NaN as null) and flush it; with ``sync``, also :meth:`sync`."""
        self._fh.write((json.dumps(clean_json(record), allow_nan=False, separators=(",", ":")) + "\n").encode())
        self._fh.flush()
        self.records += 1
        if sync:
            self.sync()

    def sync(self) -> None:
        """Make every record written so far durable (``fdatasync``: the data and the file's size)."""
        (getattr(os, "fdatasync", None) or os.fsync)(self._fh.fileno())

    def close(self) -> None:
        """Make the records durable and close the file."""
        if not self._fh.closed:
            self._fh.flush()
            self.sync()
            self._fh.close()


class RunLock:
    """The exclusive lock of one run's files (``<checkpoint>.lock``): one runtime ticks on them at a time.

    Held (``flock``) while the runtime runs, and released by the kernel when its process ends, however
    it ends (a ``kill -9`` included): a standby runtime waiting for it takes over at once.
    """

    def __init__(self, checkpoint: Path):
        self.path = Path(checkpoint).with_name(Path(checkpoint).name + ".lock")
        self._fd: int | None = None

    def try_acquire(self) -> bool:
        """Take the lock if it is free (True), or leave it to its holder (False)."""
        if self._fd is not None:
            return True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                return False
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return True

    def holder(self) -> str:
        """The process id written by the lock's holder (``"?"`` when unreadable)."""
        try:
            return self.path.read_text(encoding="utf-8").strip() or "?"
        except OSError:
            return "?"

    def release(self) -> None:
        """Let go of the lock."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def since_process_start(at: float | None = None) -> float | None:
    """Seconds since this process started (Linux: ``/proc/self/stat``, to the kernel's clock tick), or None.

    ``at``: a reading of ``time.clock_gettime(time.CLOCK_BOOTTIME)`` (by any process) instead of now.
    """
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        now = time.clock_gettime(time.CLOCK_BOOTTIME) if at is None else at
        return now - int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return None
