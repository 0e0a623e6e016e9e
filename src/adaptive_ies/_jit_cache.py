"""Keep numba's on-disk cache consistent with the package's source.

numba keys a cached function on its own file only. The loop's compiled functions read constants
and call functions of other modules (the work-vector layout of ``simulation/equations.py``, the
projection, the actuators), so after an edit of one file another file's cache can hold code built
against the old layout, and it would run silently. At first import (by
:func:`adaptive_ies._lazy.load_numba`, before it makes any of the package's compiled functions, so
before anything loads from the cache) this module hashes the package's source and, when the hash
differs from the one stored beside the cache, deletes the package's cached functions (they
recompile on first use).

Only the layers that compiled code can reach are hashed: the base modules and the ``models``,
``control``, ``laws``, ``simulation`` and ``online`` packages. The layers above them (``studies``, ``cli``,
the plant runtime, the environments, the FMU export) hold no compiled function, and the
architecture's rule (a layer imports only the layers listed before it) keeps compiled code from
calling into them, so editing them leaves the cache valid.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

_ROOT = Path(__file__).resolve().parent
_STAMP = _ROOT / "__pycache__" / "jit-source.sha1"


# the sub-packages compiled code can call into; top-level modules are always hashed
_COMPILED_LAYERS = ("models", "control", "laws", "simulation", "online")


def _hashed(path: Path) -> bool:
    parts = path.relative_to(_ROOT).parts
    return len(parts) == 1 or parts[0] in _COMPILED_LAYERS


def source_hash() -> str:
    """SHA-1 of the ``.py`` files that compiled code can reach, in path order."""
    h = hashlib.sha1()
    for path in sorted(p for p in _ROOT.rglob("*.py") if _hashed(p)):
        h.update(str(path.relative_to(_ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def cache_locations(cache_dir: str | None = None) -> tuple[Path, list[Path]]:
    """The stamp file and the folders where numba caches this package's compiled functions.

    Without ``NUMBA_CACHE_DIR`` numba writes beside the sources (``__pycache__``). With it, numba
    writes each source folder's functions to ``<cache_dir>/<folder name>_<sha1 of its absolute
    path>`` (``numba.core.caching``'s user-provided locator), and the stamp is kept in that cache
    folder: a cache folder written for another version of the source is then cleaned too.
    """
    cache_dir = os.environ.get("NUMBA_CACHE_DIR", "") if cache_dir is None else cache_dir
    if not cache_dir:
        return _STAMP, [_ROOT]
    root = os.path.abspath(os.path.dirname(__file__))
    folders = sorted({os.path.dirname(os.path.abspath(p)) for p in Path(root).rglob("*.py")})
    tag = hashlib.sha1(root.encode()).hexdigest()[:12]
    return (Path(cache_dir) / f"adaptive_ies-{tag}-jit-source.sha1",
            [Path(cache_dir) / f"{os.path.basename(d)}_{hashlib.sha1(d.encode()).hexdigest()}" for d in folders])


def _cache_files(folders: list[Path]) -> Iterator[Path]:
    for folder in folders:
        if folder.is_dir():
            for pattern in ("*.nbi", "*.nbc"):
                yield from folder.rglob(pattern)


def ensure_consistent(cache_dir: str | None = None) -> bool:
    """Delete the package's numba cache files when the source changed since they were written.

    Parameters
    ----------
    cache_dir : str, optional
        numba's cache folder (default: ``$NUMBA_CACHE_DIR``, or none: beside the sources).

    Returns
    -------
    bool
        True when stale cache files were removed. A read-only installation is left as it is
        (numba then caches elsewhere, keyed on the installed files).
    """
    try:
        digest = source_hash()
        stamp, folders = cache_locations(cache_dir)
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return False
        removed = False
        for path in _cache_files(folders):
            path.unlink(missing_ok=True)
            removed = True
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
        return removed
    except OSError:
        return False


ensure_consistent()
