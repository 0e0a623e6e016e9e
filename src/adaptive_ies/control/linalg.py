"""The dense solvers the designs call (scipy.linalg's), imported on the first call, with an optional memo.

Importing scipy.linalg is the largest part of the package's import that a running controller never
needs: the gains are designed once. A restarted runtime (``adaptive-ies run`` after a ``kill -9``)
designs the same controllers from the same run file, so it runs the designs under :func:`memo`
with the results its first start recorded (``runtime.config.load_run_config``): each solver call
whose inputs are bit for bit the recorded ones returns the recorded result (exact floats), and
scipy is not imported at all. Any other call, or one with no memo, goes to scipy as before.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

__all__ = ["expm", "memo", "solve_continuous_are", "solve_continuous_lyapunov"]

#: The memo in use (key -> recorded result), None outside :func:`memo`.
_MEMO: dict[str, Any] | None = None


def _key(name: str, arrays: tuple[Any, ...]) -> str:
    h = hashlib.sha1(name.encode())
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=float)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _recorded(entry: Any) -> np.ndarray | None:
    """A memo entry as an array, or None when it is not a well-formed finite one (then recomputed)."""
    try:
        shape = tuple(int(s) for s in entry["shape"])
        values = np.array([float.fromhex(v) for v in entry["values"]])
    except (KeyError, TypeError, ValueError, OverflowError):
        return None
    if values.size != math.prod(shape) or not np.all(np.isfinite(values)):
        return None
    return values.reshape(shape)


def _call(name: str, *arrays: Any) -> np.ndarray:
    table = _MEMO
    key = _key(name, arrays) if table is not None else ""
    if table is not None and key in table:
        hit = _recorded(table[key])
        if hit is not None:
            return hit
    import scipy.linalg  # here, not at the top: see the module's docstring

    out = np.asarray(getattr(scipy.linalg, name)(*arrays))
    if table is not None and np.isrealobj(out) and np.all(np.isfinite(out)):
        table[key] = {"shape": list(out.shape), "values": [float.hex(float(v)) for v in out.ravel()]}
    return out


def solve_continuous_are(A: Any, B: Any, Q: Any, R: Any) -> np.ndarray:
    """:func:`scipy.linalg.solve_continuous_are` (``A^T X + X A - X B R^-1 B^T X + Q = 0``)."""
    return _call("solve_continuous_are", A, B, Q, R)


def solve_continuous_lyapunov(A: Any, Q: Any) -> np.ndarray:
    """:func:`scipy.linalg.solve_continuous_lyapunov` (``A X + X A^H = Q``)."""
    return _call("solve_continuous_lyapunov", A, Q)


def expm(A: Any) -> np.ndarray:
    """:func:`scipy.linalg.expm`, the matrix exponential."""
    return _call("expm", A)


@contextmanager
def memo(entries: dict[str, Any] | None = None) -> Iterator[dict[str, Any]]:
    """Run the designs inside with a memo of the solvers' results.

    Parameters
    ----------
    entries : dict, optional
        A memo recorded before (the dict this yielded then, e.g. read back from JSON).

    Yields
    ------
    dict
        The memo: ``entries`` and the results of the calls it did not hold (JSON-ready, exact
        floats in ``float.hex``). Compare its length with ``entries``' to know whether to save it.
    """
    global _MEMO
    previous, _MEMO = _MEMO, dict(entries or {})
    try:
        yield _MEMO
    finally:
        _MEMO = previous
