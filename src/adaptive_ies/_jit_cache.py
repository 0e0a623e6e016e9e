"""Keep numba's on-disk cache consistent with the package's source.

numba keys a cached function on its own file only. The loop's compiled functions read constants
and call functions of other modules (the work-vector layout of ``simulation/equations.py``, the
projection, the actuators), so after an edit of one file another file's cache can hold code built
against the old layout, and it would run silently. At first import this module hashes the
package's source and, when the hash differs from the one stored beside the cache, deletes the
package's cached functions (they recompile on first use). It costs about a millisecond.

Only the layers that compiled code can reach are hashed: the base modules and the ``models``,
``control``, ``laws``, ``simulation`` and ``online`` packages. The layers above them (``studies``, ``cli``,
the plant runtime, the environments, the FMU export) hold no compiled function, and the
architecture's rule (a layer imports only the layers listed before it) keeps compiled code from
calling into them, so editing them leaves the cache valid.
"""

from __future__ import annotations

import hashlib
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


def ensure_consistent() -> bool:
    """Delete the package's numba cache files when the source changed since they were written.

    Returns
    -------
    bool
        True when stale cache files were removed. A read-only installation is left as it is
        (numba then caches elsewhere, keyed on the installed files).
    """
    try:
        digest = source_hash()
        if _STAMP.is_file() and _STAMP.read_text().strip() == digest:
            return False
        removed = False
        for pattern in ("*.nbi", "*.nbc"):
            for path in _ROOT.rglob(pattern):
                path.unlink(missing_ok=True)
                removed = True
        _STAMP.parent.mkdir(exist_ok=True)
        _STAMP.write_text(digest)
        return removed
    except OSError:
        return False


ensure_consistent()
