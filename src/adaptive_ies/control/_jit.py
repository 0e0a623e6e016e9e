"""The ``kernel`` marker: plain Python functions that numba-compiled code may also call.

:func:`kernel` registers the function with ``numba.extending.register_jitable`` so that a function
compiled by ``numba.njit`` (the simulation loop, or a kernel calling another kernel) can call it;
the function itself is returned unchanged and runs as plain Python. The registration is made when
numba is loaded (:func:`adaptive_ies._lazy.register_jitable`): importing a module of kernels
imports no numba.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from .._lazy import register_jitable

F = TypeVar("F", bound=Callable)

__all__ = ["kernel"]


def kernel(func: F) -> F:
    """Mark ``func`` as a kernel: unchanged in Python, callable from numba-compiled code."""
    return register_jitable(func)
