"""The declaration of an adaptive law that joins the closed loop: its blocks, sizes and hooks.

A law is declared once, as a :class:`Law`: the sizes its layout depends on (set per run, e.g. the
history stack's length), its run constants in the loop's work vector (named blocks, in the order
its ``packed()`` writes them), its storage there (the continuous loop's sample-time memory), its
states in the loop's state vector ``z``, its blocks in the online controller's state ``S`` (each
a checkpoint field), its per-sample outputs and the compiled functions a driver without it
replaces by stubs. Everything positional is derived from these declarations by
:mod:`adaptive_ies.laws.registry`: the int layout vector's slots, every block's offset, the flag
vector's entries, the compiled drivers' feature keys, the result splitting and the checkpoint's
fields. A block's size is a function of the run's dimensions ``d`` (``d["n"]``, ``d["m"]``,
``d["p"]``, ``d["k"]``, ``d["q"]`` and the law's own sizes by name).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Block", "Law", "LawSlots", "Dims", "HOOK_POINTS", "offsets", "total", "index", "rebind", "law_slots"]

#: The loop's hook points a law may join (see :class:`Law`'s ``hooks``).
HOOK_POINTS = ("reference", "forcing", "input", "rhs", "sample")

#: The run's dimensions and a law's sizes by name (``n``, ``m``, ``p``, ``k``, ``q``, ...).
Dims = Mapping[str, int]


@dataclass(frozen=True)
class Block:
    """A named block of a layout whose size is ``size(d)`` entries (``d``: :data:`Dims`).

    ``shape(d)``, when given, is how the block reads as an array (for results and properties,
    e.g. ``(m, n)`` for a gain matrix); by default it is flat.
    """

    name: str
    size: Callable[[Dims], int]
    shape: Callable[[Dims], tuple[int, ...]] | None = None

    def length(self, d: Dims) -> int:
        """Entries of the block for dimensions ``d``."""
        return int(self.size(d))


def offsets(blocks: tuple[Block, ...], d: Dims, at: int = 0) -> dict[str, int]:
    """Start of each block laid out from ``at`` in the order given (and ``"size"``: the end)."""
    out = {}
    for b in blocks:
        out[b.name] = at
        at += b.length(d)
    out["size"] = at
    return out


def rebind(fn: Any, name: str, **names: Any) -> Any:
    """The Python source of ``fn`` (compiled or not) as a plain function called ``name``, with the
    global ``names`` rebound (how one source serves several compiled variants)."""
    import types

    py = getattr(fn, "py_func", fn)
    glb = dict(py.__globals__)
    glb.update(names)
    out = types.FunctionType(py.__code__, glb, name, py.__defaults__, py.__closure__)
    out.__qualname__ = name
    return out


def index(blocks: tuple[Block, ...], name: str) -> int:
    """The position of block ``name`` among ``blocks`` (e.g. a scalar among a block of named scalars)."""
    return [b.name for b in blocks].index(name)


@dataclass(frozen=True)
class LawSlots:
    """Slots of ``I`` that belong to one law (indices into ``I``, not offsets).

    ``z``: its states' start in ``z`` (-1: the run has none); ``zn``: how many; ``out``: its outputs' first column;
    ``size[name]``: its sizes; ``state[name]``: each state block's start relative to ``z``;
    ``const[name]``: each constant block's start in the work vector; ``store``: its storage's
    start in the work vector; ``storage[name]``: each storage block's start relative to ``store``;
    ``end``: the first slot after the law's.
    """

    z: int
    zn: int
    out: int
    size: dict[str, int]
    state: dict[str, int]
    const: dict[str, int]
    store: int
    storage: dict[str, int]
    end: int


def law_slots(sizes: tuple[str, ...], states: tuple[Block, ...] = (), constants: tuple[Block, ...] = (),
              storage: tuple[Block, ...] = (), at: int = 0) -> LawSlots:
    """A law's :class:`LawSlots` numbered from ``at``, in this order: ``z``, ``zn``, ``out``, its
    sizes, its states, its constants, ``store``, its storage.

    With ``at = 0`` these are the slots relative to the law's first slot, which is what its
    compiled hooks receive (``lb``): a hook reads ``I[lb + SLOTS.const["B_h"]]``, so the law's
    module needs no number the registry gives it.
    """
    z, zn, out = at, at + 1, at + 2
    at += 3
    size = {name: at + i for i, name in enumerate(sizes)}
    at += len(sizes)
    state = {b.name: at + i for i, b in enumerate(states)}
    at += len(states)
    const = {b.name: at + i for i, b in enumerate(constants)}
    at += len(constants)
    store = at
    stored = {b.name: at + 1 + i for i, b in enumerate(storage)}
    at += 1 + len(storage)
    return LawSlots(z, zn, out, size, state, const, store, stored, at)


def total(blocks: tuple[Block, ...], d: Dims) -> int:
    """Entries of ``blocks`` together."""
    return sum(b.length(d) for b in blocks)


@dataclass(frozen=True)
class Law:
    """One adaptive law's declaration (see the module docstring).

    Parameters
    ----------
    name : str
        Its flag and keyword (``flags(cl=True)``, ``layout(..., laws={"cl": sizes})``) and the
        prefix of its slot names.
    title : str
        What it is, for messages and docs.
    sizes : tuple of str
        The layout sizes a run gives it (``layout``'s ``laws[name]``), stored in the int layout vector.
    constants : tuple of Block
        Its run constants in the work vector, in ``packed()``'s order.
    storage : tuple of Block
        Its memory in the work vector after every law's constants (continuous loop).
    states : tuple of Block
        Its states in ``z`` after the loop's own, in order.
    online : tuple of Block
        Its blocks of the online controller's state ``S``: each is a checkpoint field of that name.
    checkpoint_sizes : tuple of Block
        The sizes a checkpoint records under ``sizes`` (and checks on restore).
    outputs : tuple of Block
        Its per-sample outputs of the continuous loop, in order; ``SimulationResult.extra`` holds
        each as ``output_prefix + name``.
    output_prefix : str
        See ``outputs``.
    stubs : tuple of str
        The compiled functions of :mod:`adaptive_ies.simulation.equations` and
        :mod:`adaptive_ies.simulation.laws` a driver without the law rebinds to stubs.
    attribute : str
        The :class:`~adaptive_ies.control.mrac.Controller` attribute that holds the law's design
        (None: the controller has not the law); the design's ``packed()`` gives its run constants.
    sizes_of : callable
        ``sizes_of(design)``: the layout sizes of a design, in the order of ``sizes``.
    none_constants : callable, optional
        ``none_constants(d)``: the run constants of a run without the law in a batch with it
        (zeros of the declared length by default).
    initial : callable, optional
        ``initial(x0, d)``: its states at the start, ``x0`` (b, n) the plant's initial states (zeros
        by default).
    hooks : mapping of str to compiled function
        Its share of the loop at the loop's hook points (:data:`HOOK_POINTS`), each compiled with
        numba and called only when the run has the law: ``"reference"``, ``hook(z, W, I, F, out, row,
        lb)`` adds to ``dx_r/dt`` in ``out[row, n:2n]`` (the continuous loop; ``W`` holds the applied
        ``u`` and the command ``u_cmd``); ``"forcing"``, ``hook(W, I, F, lb)`` adds to the reference
        model's forcing at the start of an interval of the online controller (``W[O_F0:]``, with
        ``du = u_applied - u_cmd`` held over it in ``W[O_DU:]``); ``"input"``, ``hook(z, W, I, F, lb)``
        adds the law's input to ``u`` in ``W[O_U:]`` (after the nominal control, before the
        actuators); ``"rhs"``, ``hook(Am, z, W, I, F, dtk, out, row, lb)`` writes its states'
        derivatives into ``out[row]`` (after the loop's own terms); ``"sample"``, ``hook(k, t, z, I,
        F, W, keep, oex, lb)`` does its work at sample ``k`` of the continuous loop and writes its
        outputs into ``oex[k]`` when ``keep``, returning True when it changed a state. ``lb`` is the
        law's first slot of ``I``: its hooks read its slot ``s`` of :func:`law_slots` (numbered from
        0) at ``I[lb + s]``.
    scenario_keys : mapping of str to str
        Its keys of a scenario's ``[controller]`` table and their types (those of
        :mod:`adaptive_ies.studies.scenario`: ``"bool"``, ``"number"``, ``"str"``, ``"table"``, ...).
    from_scenario : callable, optional
        ``from_scenario(keys, controller, nominal, actuators)``: the design from the scenario's keys
        (only those of ``scenario_keys`` that are given), the resolved controller, the nominal model
        and the actuators (None: ideal); None when the keys leave the law off. Raises ``DesignError`` when its design
        checks fail.
    check : callable, optional
        ``check(design, controller, actuators)``: its design checks, raising ``DesignError`` with what
        is wrong and what to do (run by ``from_scenario``'s caller and by ``adaptive-ies check``).
    kind : str
        For a law that is a controller of its own (``[controller] kind = "l1"``): that kind; its
        ``scenario_keys`` are then the kind's keys, and ``from_kind`` builds the controller.
    from_kind : callable, optional
        ``from_kind(keys, plant, tracker, reference, basis)``: the controller of kind ``kind`` from
        its ``scenario_keys`` that are given (``tracker`` or ``reference``: the reference model's source).
    in_fmu : bool
        Whether the FMU's generated C code carries the law (else the export refuses it).
    samples : bool
        Whether it acts at the samples (its sample-time work is
        :func:`adaptive_ies.simulation.laws.law_sample`): only the package's DOPRI5 driver, which
        stops at every sample, runs it.
    """

    name: str
    title: str
    sizes: tuple[str, ...] = ()
    constants: tuple[Block, ...] = ()
    storage: tuple[Block, ...] = ()
    states: tuple[Block, ...] = ()
    online: tuple[Block, ...] = ()
    checkpoint_sizes: tuple[Block, ...] = ()
    outputs: tuple[Block, ...] = ()
    output_prefix: str = ""
    stubs: tuple[str, ...] = ()
    attribute: str = ""
    sizes_of: Callable[[Any], tuple[int, ...]] = lambda design: ()
    none_constants: Callable[[Dims], np.ndarray] | None = None
    initial: Callable[[np.ndarray, Dims], np.ndarray] | None = None
    hooks: Mapping[str, Any] = field(default_factory=dict)
    scenario_keys: Mapping[str, str] = field(default_factory=dict)
    from_scenario: Callable[[dict[str, Any], Any, Any, Any], Any] | None = None
    check: Callable[[Any, Any, Any], None] | None = None
    kind: str = ""
    from_kind: Callable[[dict[str, Any], Any, Any, Any, Any], Any] | None = None
    in_fmu: bool = False
    samples: bool = False

    def design(self, controller: Any) -> Any:
        """The law's design in ``controller`` (None: it has not the law): its ``attribute``, or its
        entry of the controller's ``laws``."""
        if self.attribute:
            return getattr(controller, self.attribute, None)
        return (getattr(controller, "laws", None) or {}).get(self.name)

    def constants_off(self, d: Dims) -> np.ndarray:
        """The run constants of a run without the law (:attr:`none_constants`)."""
        if self.none_constants is not None:
            return np.asarray(self.none_constants(d), dtype=float)
        return np.zeros(total(self.constants, d))

    def initial_states(self, x0: np.ndarray, d: Dims) -> np.ndarray:
        """Its states at the start for the plant's initial states ``x0`` (b, n) (:attr:`initial`)."""
        if self.initial is not None:
            return np.asarray(self.initial(x0, d), dtype=float)
        return np.zeros((x0.shape[0], total(self.states, d)))

    def dims(self, n: int, m: int, p: int, k: int, q: int, sizes: tuple[int, ...] | None) -> dict[str, int]:
        """The :data:`Dims` of a run with this law's ``sizes`` (zeros when the run has none)."""
        values = tuple(sizes) if sizes is not None else (0,) * len(self.sizes)
        if len(values) != len(self.sizes):
            raise ValueError(f"{self.name}: expected the sizes {self.sizes}, got {values}")
        return {"n": n, "m": m, "p": p, "k": k, "q": q, **dict(zip(self.sizes, (int(v) for v in values)))}
