"""The controller's compiled step as plain Python: the same source, run by the interpreter.

A process's first call of a numba-compiled function pays for numba's CPU target (its typing and
lowering registries, imported and built on first use) and for loading the machine code from the
cache. A restarted runtime would pay both before its first tick while the plant holds the last
command. :func:`interpreted_step` gives the Python function behind
:data:`~adaptive_ies.online.kernel.step_packed` instead: the source of ``_packed`` and of every
compiled function below it (``step_core``, the reference model, the laws' hooks, the integrators),
each copied with its compiled callees replaced by their own interpreted copies. Nothing is written
twice and nothing is compiled; a call costs a few milliseconds instead of microseconds, which a
1 s period affords until the compiled step has loaded (:meth:`OnlineController.compile
<adaptive_ies.online.controller.OnlineController.compile>`).

The arithmetic is the same operations in the same order on IEEE doubles (numba compiles without
fast-math), so the two agree to rounding (the tests compare them on the buffers of a run).
"""

from __future__ import annotations

import types
from typing import Any

from .._lazy import is_jitted

__all__ = ["interpreted", "interpreted_step"]

_STEP: Any = None


def _is_ours(obj: Any) -> bool:
    """A compiled function (a numba dispatcher, or its stand-in before numba is loaded) or a plain
    function of this package."""
    if is_jitted(obj):
        return True
    return isinstance(obj, types.FunctionType) and (obj.__module__ or "").startswith("adaptive_ies.")


def _names(code: types.CodeType) -> set[str]:
    """The global names ``code`` and the code nested in it (comprehensions, inner functions) look up."""
    out = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            out |= _names(const)
    return out


def interpreted(fn: Any, memo: dict[int, Any] | None = None) -> types.FunctionType:
    """``fn``'s Python source (its ``py_func`` when compiled) with every compiled function or package
    function it reaches (globals and closure cells) replaced by its interpreted copy, recursively.

    ``memo`` (by id of the Python function) makes a function reached twice one copy, and lets a
    recursive reference resolve to the copy being made.
    """
    memo = {} if memo is None else memo
    py = getattr(fn, "py_func", fn)
    if id(py) in memo:
        return memo[id(py)]
    glb = dict(py.__globals__)
    closure = py.__closure__
    out = types.FunctionType(py.__code__, glb, py.__name__, py.__defaults__, None if closure is None else
                             tuple(types.CellType() for _ in closure))
    out.__qualname__, out.__doc__ = py.__qualname__, py.__doc__
    if py.__kwdefaults__:
        out.__kwdefaults__ = dict(py.__kwdefaults__)
    memo[id(py)] = out  # before the callees: a cycle finds this copy
    for name in _names(py.__code__):
        value = glb.get(name)
        if value is not None and value is not py and _is_ours(value):
            glb[name] = interpreted(value, memo)
    if closure is not None:
        for cell, new in zip(closure, out.__closure__):
            try:
                value = cell.cell_contents
            except ValueError:  # an empty cell (a name bound later): left empty
                continue
            new.cell_contents = interpreted(value, memo) if _is_ours(value) else value
    return out


def interpreted_step() -> Any:
    """The interpreted :data:`~adaptive_ies.online.kernel.step_packed` (made once a process): the same
    arguments, the same buffers updated, the same return code."""
    global _STEP
    if _STEP is None:
        from . import kernel

        memo: dict[int, Any] = {}
        step = interpreted(kernel._packed, memo)
        # step_packed's own step_core is the IR-only layer copy (no CPython wrapper): the interpreted
        # copy of the source it was made from takes its place
        step.__globals__["step_core"] = interpreted(kernel.step_core, memo)
        _STEP = step
    return _STEP
