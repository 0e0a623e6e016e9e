"""Compile the compiled driver's inner layers to LLVM IR only; the driver optimises them once.

numba finalises every function it compiles on its own: it links in its callees' IR, runs LLVM's
module optimisation over the result and generates its machine code. The loop's layers are only
ever inlined into the compiled driver (LLVM's ``alwaysinline``), so that optimisation and machine
code were thrown away, and the tree below each layer was optimised again at every level above it,
the largest avoidable part of a first driver's compile. A function compiled by
:data:`deferred_jit` keeps its IR after numba's per-function passes and links its callees' IR
into it; the driver compiled by :data:`driver_jit`
that inlines it runs LLVM's module optimisation once over the whole and makes the only machine
code. The same IR reaches the same LLVM passes at the top, and every metric of the paper's study
came out bitwise equal to the fully finalised tree's.

Such a function has no CPython wrapper: only compiled code may call it (a call from Python would
crash, as for any function compiled with ``no_cpython_wrapper``). Nor has it numba's reference
counts (``_nrt=False``): the arrays it is given are its caller's, alive for the whole call, and a
layer allocates none and returns none (a function that returns a view is inlined by numba instead,
``inline="always"``). With them, every array argument of a layer cost an atomic increment and
decrement at each call, which LLVM's inlining leaves and numba's pruning of reference counts does
not remove across the layers' loops, so a trajectory would spend a share of its time on
bookkeeping that the former single-function kernel never did (the changelog has the figure).
Its disk-cache entry is its IR,
with every function body ``available_externally`` (LLVM may inline it but emits no code for it), so
loading it to compile a driver of a new size costs no machine code either.

The classes below use numba's code-library internals (written against numba 0.68). Where they are
missing, or with the environment variable ``ADAPTIVE_IES_DEFERRED=0``, both decorators are
plain ``numba.njit`` ones (the same results, compiled the former way).

Both decorators record the function and make its dispatcher when numba is loaded
(:func:`adaptive_ies._lazy.lazy_jit`), and the pipeline classes are built then too
(:data:`ENABLED` is read after that): importing this module imports no numba.
"""

from __future__ import annotations

import os
from typing import Any

from .._lazy import lazy_jit, load_numba

__all__ = ["ENABLED", "deferred_jit", "driver_jit", "load_cached"]

#: The mangled-name prefix of numba's own compiled helpers.
_NUMBA_HELPERS = "_ZN5numba"
_OPTIONS: dict[str, Any] = {"cache": True, "forceinline": True, "no_cfunc_wrapper": True, "no_cpython_wrapper": True,
                           "_nrt": False}  # no reference counts: see the module's docstring


def _build() -> tuple[Any, Any]:
    """The two pipeline classes (deferred layers, driver), on numba's internals."""
    from llvmlite import binding as ll
    from numba.core.codegen import JITCodeLibrary
    from numba.core.compiler import CompilerBase, DefaultPassBuilder
    from numba.core.compiler_lock import require_global_compiler_lock
    from numba.core.compiler_machinery import LoweringPass, register_pass
    from numba.core.environment import lookup_environment
    from numba.core.typed_passes import AnnotateTypes

    class _NoEnvCodegen:
        """The codegen, except that ``set_env`` is left to the driver (the layer's IR is in no engine)."""

        def __init__(self, codegen: Any):
            self._codegen = codegen

        def set_env(self, env_name: str, env: Any) -> None:
            return None

        def __getattr__(self, name: str) -> Any:
            return getattr(self._codegen, name)

    class DeferredLibrary(JITCodeLibrary):
        """A code library that links its callees' IR and stops there: no optimisation, no machine code."""

        def finalize(self) -> None:
            require_global_compiler_lock()
            self._raise_if_finalized()
            seen = set()
            for library in self._linking_libraries:
                if library not in seen:
                    seen.add(library)
                    self._reload_init.update(library._reload_init)
                    self._final_module.link_in(library._get_module_for_linking(), preserve=True)
            self._final_module.verify()
            self._finalized = True

        def get_pointer_to_function(self, name: str) -> int:
            # no machine code: the library is only ever linked into a compiled caller
            return 0

        @property
        def codegen(self) -> Any:
            return _NoEnvCodegen(self._codegen)

        def serialize_using_object_code(self) -> tuple[str, str, bytes]:
            # the IR for callers to inline; available_externally: loading it emits no code. Not
            # numba's own helpers (e.g. reshape's, compiled in-process only when missing from every
            # cache): a driver compiled in a process that loaded this would keep a call to one and
            # no body for it ("not linked properly")
            mod = self._get_module_for_linking().clone()
            for fn in mod.functions:
                if not fn.is_declaration and not fn.name.startswith(_NUMBA_HELPERS):
                    fn.linkage = ll.Linkage.available_externally
            return (self.name, "bitcode", mod.as_bitcode())

    class DriverLibrary(JITCodeLibrary):
        """A normal library that afterwards points the environments of the inlined layers at theirs."""

        def finalize(self) -> None:
            super().finalize()
            for gv in self._final_module.global_variables:
                if gv.name.startswith("_ZN08NumbaEnv"):
                    env = lookup_environment(gv.name)
                    if env is not None and self._codegen._engine.get_global_value_address(gv.name):
                        self._codegen.set_env(gv.name, env)

    def library_pass(cls: type, pass_name: str) -> type:
        @register_pass(mutates_CFG=False, analysis_only=True)
        class UseLibrary(LoweringPass):
            _name = pass_name

            def __init__(self) -> None:
                LoweringPass.__init__(self)

            def run_pass(self, state: Any) -> bool:
                if state.library is None:
                    state.library = cls(state.targetctx.codegen(), state.func_id.func_qualname)
                    state.library.enable_object_caching()
                return False  # the IR is unchanged

        return UseLibrary

    def compiler(library_pass_cls: type, name: str) -> type:
        class Compiler(CompilerBase):
            def define_pipelines(self) -> list[Any]:
                pm = DefaultPassBuilder.define_nopython_pipeline(self.state)
                pm.add_pass_after(library_pass_cls, AnnotateTypes)
                pm.finalize()
                return [pm]

        Compiler.__name__ = Compiler.__qualname__ = name
        return Compiler

    return (compiler(library_pass(DeferredLibrary, "adaptive_ies_deferred_library"), "DeferredCompiler"),
            compiler(library_pass(DriverLibrary, "adaptive_ies_driver_library"), "DriverCompiler"))


_REQUESTED = os.environ.get("ADAPTIVE_IES_DEFERRED", "1") != "0"
_pipelines: list[tuple[Any, Any] | None] = []  # [the two classes, or None: another numba or not asked]


def _pipeline(which: int) -> dict[str, Any]:
    """``{"pipeline_class": ...}`` for the deferred layers (0) or the driver (1); {} on the plain path."""
    if not _pipelines:
        built = None
        if _REQUESTED:
            try:
                built = _build()
            except (ImportError, AttributeError):  # another numba: compile the former way
                built = None
        _pipelines.append(built)
    built = _pipelines[0]
    return {} if built is None else {"pipeline_class": built[which]}


def __getattr__(name: str) -> Any:
    if name == "ENABLED":  # whether the deferred pipelines are in use: known once numba is loaded
        load_numba()
        return _pipeline(0) != {}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_cached(dispatcher: Any, argtypes: tuple[Any, ...]) -> bool:
    """Whether ``dispatcher`` has compiled code for ``argtypes`` now, loading it from numba's disk
    cache if it is there; it compiles nothing (``False``: not cached, or another numba)."""
    try:
        from numba.core.compiler_lock import global_compiler_lock

        with global_compiler_lock:
            if tuple(argtypes) in dispatcher.overloads:
                return True
            cres = dispatcher._cache.load_overload(tuple(argtypes), dispatcher.targetctx)
            if cres is None:
                return False
            # as numba's Dispatcher.compile does with a cache hit
            dispatcher.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
            dispatcher.add_overload(cres)
            return True
    except (AttributeError, ImportError, TypeError):
        return False


#: ``numba.njit`` for a layer only compiled code calls, inlined into its callers and finalised by them.
deferred_jit = lazy_jit(lambda numba: numba.njit(**_OPTIONS, **_pipeline(0)), _OPTIONS)


def driver_jit(**options: Any) -> Any:
    """``numba.njit(**options)`` for a function that inlines :data:`deferred_jit` layers."""
    return lazy_jit(lambda numba: numba.njit(**options, **_pipeline(1)), options)
