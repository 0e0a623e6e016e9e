"""Lazy package namespaces (PEP 562) and numba loaded on first compiled use.

A package ``__init__`` that imports every submodule makes each command pay for all of them: a
restarted ``adaptive-ies run`` imported scipy, osqp, the studies and the simulators it never calls
before its first tick. With :func:`lazy_exports` the names stay where they were
(``adaptive_ies.simulate``, ``from adaptive_ies.control import lqr``), and a name's module is
imported the first time the name is looked up.

numba is the same kind of cost: importing it (llvmlite, its typing and lowering modules) is most of
a restarted runtime's start, whose first ticks run the compiled step's source interpreted
(:mod:`adaptive_ies.online.interpreted`) and need none of it. The package's modules therefore
decorate with :func:`njit` and :func:`register_jitable` from here: until numba is loaded they
record the plain function (a :class:`LazyDispatcher`, whose ``py_func`` is the function, as a
dispatcher's); the first compiled use (a call, a compile, a cache look-up, a compiled caller typing
it) runs :func:`load_numba`, which imports numba, makes every recorded dispatcher with the options
it was given (``numba.njit(...)(func)``, exactly what the decorator did at import before) and
puts the dispatchers where the stand-ins were (the package's module namespaces, the recorded
functions' globals and closures), so from then on the package holds numba's own objects. Once
numba is loaded the decorators are numba's. Only numba's public API is used.

scipy.linalg is the other import of a restarted runtime's start, for the controller's design (the
LQR's Riccati equation and the MRAC's Lyapunov equation). :func:`solve` makes those solves and
keeps each result by a hash of its exact inputs (:func:`solves`); a resumed runtime hands the ones
its checkpoint holds to :func:`remember`, and a solve of the same bytes then returns the stored
result, once it has checked that the result solves the equation, without importing scipy. The
design is the same bytes as the run's own before the kill; any other solve is made as usual.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import threading
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["LazyDispatcher", "is_jitted", "lazy_exports", "lazy_jit", "load_numba", "njit", "register_jitable",
           "remember", "solve", "solves"]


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


# ---------------------------------------------------------------------------- numba on first use
_NUMBA: list[Any] = []  # [numba] once load_numba has run
_LOCK = threading.RLock()  # the runtime loads numba in a thread while its loop runs
_PENDING: list["LazyDispatcher"] = []  # the stand-ins made before numba was loaded, in order
_JITABLE: list[Callable[..., Any]] = []  # register_jitable's functions before numba was loaded


class LazyDispatcher:
    """A compiled function whose numba dispatcher is made when numba is loaded (:func:`load_numba`).

    ``py_func`` is the plain function; calling it, or reading any other public attribute of a numba
    dispatcher (``overloads``, ``compile``, ``stats``, numba's typing of it in a compiled caller),
    loads numba and forwards to the dispatcher. ``targetoptions`` are the decorator's options until
    then (numba's own after).
    """

    _OWN = ("py_func", "_make", "_options", "_dispatcher")

    def __init__(self, func: Callable[..., Any], make: Callable[[Any], Callable[[Any], Any]],
                 options: Mapping[str, Any]):
        self.py_func = func
        self._make = make
        self._options = dict(options)
        self._dispatcher: Any = None
        self.__name__, self.__qualname__ = func.__name__, func.__qualname__
        self.__module__, self.__doc__ = func.__module__, func.__doc__

    @property
    def dispatcher(self) -> Any:
        """numba's dispatcher (numba loaded first if it is not yet)."""
        if self._dispatcher is None:
            load_numba()
        return self._dispatcher

    @property
    def targetoptions(self) -> dict[str, Any]:
        """The decorator's options (numba's ``targetoptions`` once the dispatcher exists)."""
        return self._options if self._dispatcher is None else self._dispatcher.targetoptions

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        d = self._dispatcher
        return (self.dispatcher if d is None else d)(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in LazyDispatcher._OWN:
            raise AttributeError(name)  # probing (copy, pickle, inspect) must not load numba
        return getattr(self.dispatcher, name)

    def __reduce__(self) -> Any:
        return self.dispatcher.__reduce__()  # pickled (and copied) as numba's dispatcher is

    def __repr__(self) -> str:
        state = "not loaded" if self._dispatcher is None else repr(self._dispatcher)
        return f"<LazyDispatcher {self.__module__}.{self.__qualname__}: {state}>"


def _numba_elsewhere() -> bool:
    """Whether numba is imported (by anyone) but not yet set up here: :func:`load_numba` is then cheap, and
    needed before anything compiles (a raw ``numba.njit`` of a kernel that calls another)."""
    return not _NUMBA and "numba" in sys.modules


def lazy_jit(make: Callable[[Any], Callable[[Any], Any]], options: Mapping[str, Any] | None = None
             ) -> Callable[[Callable[..., Any]], Any]:
    """A decorator whose real form is ``make(numba)`` (e.g. ``lambda numba: numba.njit(cache=True)``):
    applied before numba is loaded it returns a :class:`LazyDispatcher`, after it ``make(numba)(func)``.
    ``options`` are what ``targetoptions`` reports until then."""

    def decorate(func: Callable[..., Any]) -> Any:
        with _LOCK:
            if _numba_elsewhere():
                load_numba()
            if _NUMBA:
                return make(_NUMBA[0])(func)
            stand_in = LazyDispatcher(func, make, options or {})
            _PENDING.append(stand_in)
            return stand_in

    return decorate


def njit(*args: Any, **options: Any) -> Any:
    """``numba.njit`` with the same arguments (``@njit``, ``@njit(cache=True)``), made on first compiled use."""
    if len(args) == 1 and callable(args[0]) and not options:
        return lazy_jit(lambda numba: numba.njit)(args[0])
    return lazy_jit(lambda numba: numba.njit(*args, **options), options)


def register_jitable(func: Callable[..., Any]) -> Callable[..., Any]:
    """``numba.extending.register_jitable``: ``func`` unchanged in Python, callable from compiled code
    (registered with numba when numba is loaded)."""
    with _LOCK:
        if _numba_elsewhere():
            load_numba()
        if _NUMBA:
            from numba.extending import register_jitable as register

            register(func)
        else:
            _JITABLE.append(func)
    return func


def is_jitted(obj: Any) -> bool:
    """Whether ``obj`` is a compiled function: a :class:`LazyDispatcher` or a numba dispatcher (numba
    is not imported to answer)."""
    if isinstance(obj, LazyDispatcher):
        return True
    if "numba" not in sys.modules:
        return False
    from numba.extending import is_jitted as numba_is_jitted

    return numba_is_jitted(obj)


def load_numba() -> Any:
    """Import numba (once a process), make the dispatchers of every :class:`LazyDispatcher` and register
    the :func:`register_jitable` functions recorded so far, and put the dispatchers in the stand-ins'
    places. Returns the numba module. Also run when numba is imported by anyone else
    (:class:`_AfterNumbaImport`), so that a raw ``numba.njit`` of a kernel finds its callees registered."""
    if _NUMBA:
        return _NUMBA[0]
    with _LOCK:
        if _NUMBA:
            return _NUMBA[0]
        from . import _jit_cache  # noqa: F401  (first: it clears a stale cache before anything loads from it)

        import numba  # (the import hook below may have set everything up meanwhile)

        if not _NUMBA:
            _set_up(numba)
    return _NUMBA[0]


def _set_up(numba: Any) -> None:
    """:func:`load_numba`'s work once numba is imported (under the lock)."""
    with _LOCK:
        if _NUMBA:
            return
        from . import _jit_cache  # noqa: F401
        from numba.extending import register_jitable as register

        for func in _JITABLE:
            register(func)
        for stand_in in _PENDING:
            stand_in._dispatcher = stand_in._make(numba)(stand_in.py_func)
        # numba's objects where the stand-ins were: identity, numba.extending.is_jitted and a direct
        # call as before; only a stand-in kept elsewhere (an attribute, a container) forwards
        spaces = {id(m.__dict__): m.__dict__ for name, m in list(sys.modules.items())
                  if name.startswith("adaptive_ies") and m is not None}
        spaces.update((id(s.py_func.__globals__), s.py_func.__globals__) for s in _PENDING)
        for space in spaces.values():
            for key, value in list(space.items()):
                if isinstance(value, LazyDispatcher) and value._dispatcher is not None:
                    space[key] = value._dispatcher
        for stand_in in _PENDING:
            for cell in stand_in.py_func.__closure__ or ():
                try:
                    value = cell.cell_contents
                except ValueError:  # an empty cell
                    continue
                if isinstance(value, LazyDispatcher) and value._dispatcher is not None:
                    cell.cell_contents = value._dispatcher
        _JITABLE.clear()
        _PENDING.clear()
        _NUMBA.append(numba)


class _AfterNumbaImport(importlib.abc.MetaPathFinder):
    """Sets the package's compiled functions up (:func:`load_numba`) right after numba's import by anyone:
    the finder hands the import on to the others and wraps the loader it gets; once numba's module
    has run, the module's ``__loader__`` and spec point at that loader again."""

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
        if fullname != "numba":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)  # once
        if _NUMBA:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        spec.loader = _SetUpAfter(spec.loader)
        return spec


class _SetUpAfter(importlib.abc.Loader):
    """numba's own loader, then :func:`_set_up`."""

    def __init__(self, loader: Any):
        self.loader = loader

    def create_module(self, spec: Any) -> Any:
        return self.loader.create_module(spec)

    def exec_module(self, module: Any) -> None:
        try:
            self.loader.exec_module(module)
        finally:
            module.__loader__ = self.loader
            if getattr(module, "__spec__", None) is not None:
                module.__spec__.loader = self.loader
        _set_up(module)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.loader, name)


if "numba" not in sys.modules:
    sys.meta_path.insert(0, _AfterNumbaImport())


# ---------------------------------------------------------------------------- the design's solves
#: ``kind`` -> the scipy.linalg function :func:`solve` calls.
SOLVERS = {"care": "solve_continuous_are", "lyap": "solve_continuous_lyapunov"}
_MADE: dict[tuple[str, str], Any] = {}  # (kind, key) -> the solution this process used
_GIVEN: dict[tuple[str, str], Any] = {}  # (kind, key) -> a solution handed to remember()
_KEEP = 64  # solves kept for solves() (a study's thousands of designs are not)


def _key(kind: str, arrays: tuple[Any, ...]) -> str:
    import hashlib

    import numpy as np

    h = hashlib.sha256(kind.encode())
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=float)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _solves_its_equation(kind: str, arrays: tuple[Any, ...], x: Any) -> bool:
    """Whether ``x`` solves ``kind``'s equation for ``arrays`` to rounding (a relative residual under 1e-9)."""
    import numpy as np

    if not np.all(np.isfinite(x)):
        return False
    if kind == "care":  # A^T X + X A - X B R^-1 B^T X + Q = 0
        A, B, Q, R = (np.asarray(a, float) for a in arrays)
        if x.shape != A.shape:
            return False
        terms = (A.T @ x, x @ A, x @ B @ np.linalg.solve(R, B.T @ x), Q)
        residual = terms[0] + terms[1] - terms[2] + terms[3]
    else:  # a X + X a^T = q
        a, q = (np.asarray(v, float) for v in arrays)
        if x.shape != a.shape:
            return False
        terms = (a @ x, x @ a.T, q)
        residual = terms[0] + terms[1] - terms[2]
    scale = sum(float(np.linalg.norm(t)) for t in terms)
    return float(np.linalg.norm(residual)) <= 1e-9 * max(scale, 1e-300)


def solve(kind: str, *arrays: Any) -> Any:
    """``scipy.linalg.solve_continuous_are(A, B, Q, R)`` (``kind="care"``) or
    ``solve_continuous_lyapunov(a, q)`` (``"lyap"``), or the result :func:`remember` was given for the
    same inputs (byte for byte) when it solves the equation (scipy not imported then)."""
    import numpy as np

    if kind not in SOLVERS:
        raise ValueError(f"solve: kind must be one of {', '.join(SOLVERS)}, got {kind!r}")
    key = (kind, _key(kind, arrays))
    x = _GIVEN.get(key)
    if x is None or not _solves_its_equation(kind, arrays, x):
        import scipy.linalg as sla

        x = np.array(getattr(sla, SOLVERS[kind])(*arrays), dtype=float)
    if len(_MADE) < _KEEP or key in _MADE:  # a runtime's designs are its process's first solves
        _MADE[key] = x
    return x.copy()


def solves() -> list[dict[str, Any]]:
    """The solves this process used, for :func:`remember` in another: kind, key, shape, entries in ``float.hex``."""
    return [{"kind": kind, "key": key, "shape": list(x.shape), "x": [float.hex(float(v)) for v in x.ravel()]}
            for (kind, key), x in _MADE.items()]


def remember(entries: Any) -> int:
    """Hand :func:`solves`' entries (e.g. from a checkpoint) to :func:`solve`; malformed ones are skipped.
    Returns how many were taken."""
    import numpy as np

    taken = 0
    for e in entries if isinstance(entries, list) else ():
        try:
            kind, key, shape = e["kind"], str(e["key"]), tuple(int(v) for v in e["shape"])
            x = np.array([float.fromhex(v) for v in e["x"]], dtype=float).reshape(shape)
        except (KeyError, TypeError, ValueError):
            continue
        if kind in SOLVERS:
            _GIVEN[(kind, key)] = x
            taken += 1
    return taken
