"""The runtime's durable files: the JSON-lines log and the atomic checkpoint.

The log holds one JSON object a line, written, flushed and fsync'd before the tick goes on. When a
run resumes from its checkpoint, a torn last line (a crash mid-write) is cut off and every record
of a tick at or after the checkpoint's next tick is dropped (that tick runs again), so the log has
no torn and no duplicated record. The checkpoint is written to a temporary file, fsync'd and renamed
over the old one: a crash leaves either the old or the new checkpoint. (The folder is not fsync'd: if
a power loss undoes the rename, the run resumes from the older checkpoint and the log's later records
are dropped as above, so the pair stays consistent.)
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from ..exceptions import CheckpointError
from ..io import atomic_write

__all__ = ["TickLog", "write_durable_json", "read_checkpoint", "read_log", "clean_json"]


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


class TickLog:
    """The JSON-lines log, appended and fsync'd one record at a time.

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
        """Keep the complete records of ticks before ``next_tick``; cut the rest."""
        keep_bytes = 0
        with open(self.path, "rb") as fh:
            for line in fh:
                if not line.endswith(b"\n"):
                    self.dropped += 1
                    break
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    self.dropped += 1
                    break
                if int(rec.get("tick", -1)) >= next_tick:
                    self.dropped += 1
                    break
                keep_bytes += len(line)
        with open(self.path, "r+b") as fh:
            fh.truncate(keep_bytes)
            fh.flush()
            os.fsync(fh.fileno())

    def append(self, record: dict[str, Any]) -> None:
        """Write one record (strict JSON: NaN as null), flush and fsync."""
        self._fh.write((json.dumps(clean_json(record), allow_nan=False, separators=(",", ":")) + "\n").encode())
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records += 1

    def close(self) -> None:
        """Close the file."""
        self._fh.close()
