"""Lazy package namespaces: a package's public names imported on first use (PEP 562).

A package ``__init__`` that imports every submodule makes each command pay for all of them: a
restarted ``adaptive-ies run`` imported scipy, osqp, the studies and the simulators it never calls
before its first tick. With :func:`lazy_exports` the names stay where they were
(``adaptive_ies.simulate``, ``from adaptive_ies.control import lqr``), and a name's module is
imported the first time the name is looked up.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: Mapping[str, str], namespace: dict[str, Any]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of a package whose names are imported on first use.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    exports : mapping of str to str
        Public name -> the module (relative, e.g. ``".control.lqr"``) that defines it.
    namespace : dict
        The package's ``globals()``: a name, once imported, is stored there (later look-ups cost
        nothing).

    Returns
    -------
    (getattr, dir)
        Assign them to the package's ``__getattr__`` and ``__dir__``. A submodule's name (e.g.
        ``adaptive_ies.control``) is imported too, as the eager package made it an attribute.
    """

    def __getattr__(name: str) -> Any:
        where = exports.get(name)
        if where is not None:
            value = getattr(importlib.import_module(where, package), name)
        elif not name.startswith("__"):
            try:
                value = importlib.import_module(f".{name}", package)
            except ModuleNotFoundError as exc:
                if exc.name != f"{package}.{name}":
                    raise
                raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
