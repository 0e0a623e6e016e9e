"""Small input checks shared by every public entry point.

Each helper turns a user value into a float ndarray of the expected shape or raises
:class:`~adaptive_ies.exceptions.ValidationError` with a message that names the argument, says
what was expected and what was given.
"""

from __future__ import annotations

import math

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .exceptions import ValidationError

__all__ = ["as_matrix", "as_vector", "as_scalar", "as_count", "as_choice", "as_time_grid", "as_square_weight", "unique_names",
           "settings_table"]


def _as_float_array(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{name}: expected numbers, got {type(value).__name__} ({exc})") from None
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValidationError(
            f"{name}: contains a non-finite value ({arr[tuple(bad)]}) at index {tuple(int(i) for i in bad)};"
            " give finite numbers"
        )


def _shape_text(shape: Sequence[int | None]) -> str:
    return "x".join("?" if s is None else str(s) for s in shape)


def as_matrix(name: str, value: Any, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array, checking its shape.

    Parameters
    ----------
    name : str
        Name used in error messages (e.g. ``"plant.B"``).
    value : array_like
        The matrix.
    shape : tuple of (int or None), optional
        Expected shape; ``None`` in a position accepts any size there.

    Returns
    -------
    numpy.ndarray
        A new 2-D float array.
    """
    arr = _as_float_array(name, value)
    if arr.ndim == 0 and shape is not None and shape == (1, 1):
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        want = _shape_text(shape) if shape else "a 2-D matrix"
        raise ValidationError(f"{name}: expected {want}, got an array with {arr.ndim} dimension(s) {arr.shape}")
    if shape is not None:
        if any(s is not None and s != g for s, g in zip(shape, arr.shape)):
            raise ValidationError(f"{name}: expected {_shape_text(shape)}, got {_shape_text(arr.shape)}")
    _check_finite(name, arr)
    return arr


def as_vector(name: str, value: Any, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite 1-D float array of length ``size`` (any length if None).

    A scalar is accepted when ``size`` is 1, and an ``(size, 1)`` or ``(1, size)`` matrix is
    flattened, since control engineers write column vectors both ways.
    """
    arr = _as_float_array(name, value)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    elif arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise ValidationError(f"{name}: expected a vector, got an array of shape {arr.shape}")
    if size is not None and arr.size != size:
        raise ValidationError(f"{name}: expected {size} entries, got {arr.size}")
    _check_finite(name, arr)
    return arr


def as_scalar(name: str, value: Any, *, minimum: float | None = None, strict: bool = False) -> float:
    """Return ``value`` as a finite float, optionally bounded below.

    Parameters
    ----------
    minimum : float, optional
        Lower bound; with ``strict`` the value must exceed it.
    """
    if isinstance(value, bool):
        raise ValidationError(f"{name}: expected a number, got a boolean")
    arr = _as_float_array(name, value)
    if arr.ndim != 0:
        raise ValidationError(f"{name}: expected a single number, got an array of shape {arr.shape}")
    v = float(arr)
    if not np.isfinite(v):
        raise ValidationError(f"{name}: expected a finite number, got {v}")
    if minimum is not None and (v <= minimum if strict else v < minimum):
        raise ValidationError(f"{name}: must be {'>' if strict else '>='} {minimum}, got {v}")
    return v


def as_count(name: str, value: Any, *, minimum: int = 0) -> int:
    """Return ``value`` as a whole number of samples, at least ``minimum`` (booleans refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValidationError(f"{name}: a whole number of samples >= {minimum}, got {value!r}")
    return int(value)


def as_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """Return ``value`` when it is one of the words ``choices``, else raise with the allowed ones."""
    if not isinstance(value, str) or value not in choices:
        raise ValidationError(f"{name}: expected one of {', '.join(repr(c) for c in choices)}, got {value!r}")
    return value


def as_instance(owner: str, name: str, value: Any, cls: type, what: str | None = None) -> Any:
    """``value`` if it is a ``cls``, else a :class:`ValidationError` that names ``owner``'s argument
    ``name``, what it must be (``what``, default ``cls``'s name) and the type it got."""
    if not isinstance(value, cls):
        raise ValidationError(f"{owner}: {name} must be {what or cls.__name__}, got {type(value).__name__}")
    return value


def as_time_grid(name: str, value: Any, *, min_len: int = 2) -> np.ndarray:
    """Return a finite, strictly increasing 1-D time grid [s]."""
    t = as_vector(name, value)
    if t.size < min_len:
        raise ValidationError(f"{name}: needs at least {min_len} samples, got {t.size}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        kind = "duplicated" if dt[k] == 0 else "decreasing"
        raise ValidationError(
            f"{name}: time must be strictly increasing; {kind} at index {k + 1} ({t[k]} then {t[k + 1]})"
        )
    return t


def as_square_weight(name: str, value: Any, size: int, *, positive_definite: bool) -> np.ndarray:
    """Return a symmetric weight matrix of shape ``(size, size)``.

    A scalar ``w`` means ``w * I``; a vector means ``diag(value)``.

    Parameters
    ----------
    positive_definite : bool
        Require positive definiteness (otherwise positive semi-definiteness).
    """
    arr = _as_float_array(name, value)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(size)
    elif arr.ndim == 1:
        arr = np.diag(as_vector(name, arr, size))
    arr = as_matrix(name, arr, (size, size))
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-14 * max(1.0, np.abs(arr).max())):
        raise ValidationError(f"{name}: must be symmetric")
    eig = np.linalg.eigvalsh(arr)
    if positive_definite and eig.min() <= 0:
        raise ValidationError(f"{name}: must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if not positive_definite and eig.min() < -1e-12 * max(1.0, abs(eig.max())):
        raise ValidationError(f"{name}: must be positive semi-definite (smallest eigenvalue {eig.min():.3g})")
    return arr


def as_step_time(t: Any, last: float | None) -> float:
    """A controller call's time [s]: a finite number, not before the last call's (``None``: first call)."""
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise ValidationError(f"step: time must be a number of seconds, got {t!r}") from None
    if not math.isfinite(t):
        raise ValidationError(f"step: time must be a finite number, got {t}")
    if last is not None and t < last:
        raise ValidationError(f"step: time went backwards ({t} s after {last} s); give non-decreasing times")
    return t


def unique_names(what: str, names: Sequence[str]) -> None:
    """Refuse a list of column or entry names in which a name appears twice.

    A result written with two columns of one name loses one of them silently (a dict keeps the
    last, a reader of the CSV the first), so every writer of named columns calls this first.

    Raises
    ------
    ValidationError
        Naming the repeated names and ``what`` they belong to.
    """
    seen: set[str] = set()
    twice = sorted({s for s in names if s in seen or seen.add(s)})
    if twice:
        raise ValidationError(
            f"{what} has two entries named {', '.join(repr(s) for s in twice)}: every column must have its "
            "own name; rename the states, inputs, basis features or exogenous inputs so that they differ"
        )


#: What each kind of :func:`settings_table` value accepts, and how an error names it.
_KINDS = {
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "a whole number"),
    "number": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number"),
    "list[str]": (lambda v: isinstance(v, (list, tuple)) and all(isinstance(e, str) for e in v), "a list of names"),
}


def settings_table(path: str, table: Any, keys: Mapping[str, str], words: Mapping[str, str] | None = None
                   ) -> dict[str, Any]:
    """A settings table (a scenario's ``[governor]``, ``[mpc_adaptive]``, ...) checked key by key.

    Parameters
    ----------
    path : str
        The table's name in error messages.
    table : mapping or None
        The given keys (None: none given).
    keys : mapping
        Allowed key -> its kind: ``"bool"``, ``"int"``, ``"number"`` or ``"list[str]"``.
    words : mapping, optional
        Kind -> how an error message describes it, where the default words say too little.

    Returns
    -------
    dict
        A copy of the table (lists as tuples), for the settings' dataclass.

    Raises
    ------
    ValidationError
        Not a table, an unknown key (the message lists the allowed ones), or a value of the wrong kind.
    """
    if table is not None and not isinstance(table, Mapping):
        raise ValidationError(f"{path}: expected a table of settings, got {type(table).__name__}")
    out = dict(table or {})
    for key, value in out.items():
        if key not in keys:
            raise ValidationError(f"{path}.{key}: unknown key; allowed keys: {', '.join(keys)}")
        accepts, text = _KINDS[keys[key]]
        if not accepts(value):
            raise ValidationError(f"{path}.{key}: expected {(words or {}).get(keys[key], text)}, got {value!r}")
        if isinstance(value, list):
            out[key] = tuple(value)
    return out
