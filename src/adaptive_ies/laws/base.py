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

__all__ = ["Block", "Law", "LawSlots", "Dims", "HOOK_POINTS", "ONLINE_HOOK_POINTS", "offsets", "total", "index",
           "rebind", "law_slots", "split"]

#: The loop's hook points a law may join (see :class:`Law`'s ``hooks``).
HOOK_POINTS = ("reference", "forcing", "input", "rhs", "sample", "adaptation")
#: The online controller's hook points (:func:`adaptive_ies.online.kernel.step_core`; see :class:`Law`'s ``hooks``).
ONLINE_HOOK_POINTS = ("online_rhs", "online_interval", "online_adapt", "online_sample", "online_fault", "online_input")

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


def split(blocks: tuple[Block, ...], e: np.ndarray, d: Dims, prefix: str = "") -> dict[str, np.ndarray]:
    """The blocks laid out along the last axis of ``e`` by name (``prefix + name``), as copies in
    their declared shapes."""
    lead, off, out = e.shape[:-1], offsets(blocks, d), {}
    for b in blocks:
        v = e[..., off[b.name]:off[b.name] + b.length(d)]
        out[prefix + b.name] = (v.reshape(*lead, *b.shape(d)) if b.shape is not None else v).copy()
    return out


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
    online_scratch : callable, optional
        ``online_scratch(d)``: the work-vector entries its online hook ``"online_interval"`` needs
        from ``ws`` (0 by default; the integration of ``"online_rhs"`` sizes its own).
    online_z : callable, optional
        ``online_z(d)``: where its states start (its slot ``z``, ``I[lb + z]``) in the online
        controller's layout, which its online hooks read: within its first online block for the
        hook ``"online_rhs"`` (L1: ``n``, after the measured state), or within the scratch row its
        hooks write (concurrent learning's rate of ``s``: 0). None: the continuous loop's slot is kept.
    online_outputs : callable, optional
        ``online_outputs(blocks, d)``: its outputs (named as ``outputs``, without ``output_prefix``)
        read from its online blocks ``blocks`` (name to a view of ``S``), what
        :meth:`OnlineController.law_states <adaptive_ies.online.controller.OnlineController.law_states>`
        returns and the sampled-data loop records per sample under ``output_prefix + name``.
    rearm : callable, optional
        ``rearm(blocks, x_good, d)``: what :meth:`OnlineController.rearm
        <adaptive_ies.online.controller.OnlineController.rearm>` does to its online blocks (views of
        ``S``, changed in place) when the supervisor hands control back, ``x_good`` the last good
        measurement (n). A law that gives an input (:attr:`gives_input`) is switched off by the
        supervisor's trip (its flag cleared: the nominal controller acts alone) and on again at the
        rearm, before this hook.
    outputs : tuple of Block
        Its per-sample outputs of the continuous loop, in order; ``SimulationResult.extra`` holds
        each as ``output_prefix + name``.
    output_prefix : str
        See ``outputs``.
    stubs : tuple of str
        The compiled functions its hooks call (globals of its module) that a driver without the law
        rebinds to stubs.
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
        outputs into ``oex[k]`` when ``keep``, returning True when it changed a state;
        ``"adaptation"``, ``hook(th, tho, W, I, F, out, row, o0, lb)`` adds its term to ``dTheta/dt``
        in ``out[row, o0:]`` (``Theta = th[tho:]``, before projection). ``lb`` is the
        law's first slot of ``I``: its hooks read its slot ``s`` of :func:`law_slots` (numbered from
        0) at ``I[lb + s]``.

        The online controller's hook points (:data:`ONLINE_HOOK_POINTS`, one controller call of
        :func:`adaptive_ies.online.kernel.step_core`) also pass ``cb``, the slot of the constant
        vector ``C`` that holds where the law's first ``online`` block starts in the state ``S``
        (its ``i``-th block starts at ``int(C[cb + i])``): ``"online_rhs"``, ``hook(Am, z, W, I, F,
        dtk, out, row, lb)``, its states' derivatives between two calls, ``z`` its first online block
        ``[x; states]`` (the measured state, linear over the interval, then its states at
        ``I[lb + z]``), which the controller integrates by DOPRI5 over each good interval (from one
        accepted measurement to the next); ``"online_interval"``, ``hook(S, C, I, F, W, x, dt, ws, lb,
        cb)``, its other work over a good interval (``W`` holds the interval's forcing, ``x`` linear
        from ``W[O_X0:]`` to the measurement ``x``, the input held over it at ``O_U``, ``w`` at the
        last call at ``O_W0`` and now at ``O_W``; ``W[ws:]`` its scratch, ``online_scratch``
        entries); ``"online_adapt"``, ``hook(S, th, C, I, F, W, dt, lb, cb)``, its term of the gain
        update over the interval (``Theta = S[th:]``, after the trapezoid, before projection);
        ``"online_sample"``, ``hook(S, th, C, I, F, W, t, x, new, advanced, lb, cb)``, its work at an
        accepted measurement ``x`` (after the adaptation; ``new``: the call is at a new time,
        ``advanced``: a good interval led to it); ``"online_fault"``, ``hook(S, C, I, F, W, lb, cb)``,
        at a rejected measurement; ``"online_input"``, ``hook(S, C, I, F, W, lb, cb)``, adds its
        input to ``u`` in ``W[O_U:]``.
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
    condition : callable, optional
        ``condition(design)``: a design condition that reports a number rather than raising (L1's
        ``||G||_L1 L < 1``), as ``(key, title, record)``: ``adaptive-ies check`` prints
        ``title: record["message"]`` and writes ``record`` under ``key`` of its JSON.
    option : str
        For a law that is an option of the direct MRAC design (concurrent learning): the name of its
        table of a scenario's ``[controller]`` (``[controller.concurrent]``), which is also the
        :class:`~adaptive_ies.control.mrac.MRACSettings` field that ``from_option`` sets.
    option_keys : mapping of str to str
        That table's keys and their types (``"int"`` or ``"number"``).
    from_option : callable, optional
        ``from_option(keys)``: the settings from the table's keys (types checked by the scenario);
        raises an ``AdaptiveIESError`` for a bad value.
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
    period : callable, optional
        ``period(design)``: the fixed period [s] at which the design acts at the samples (L1's
        piecewise-constant law: its ``sample_period``), which a time grid's step and the interval
        between two calls of a governed controller must equal; None (or no callable): any grid.
    """

    name: str
    title: str
    sizes: tuple[str, ...] = ()
    constants: tuple[Block, ...] = ()
    storage: tuple[Block, ...] = ()
    states: tuple[Block, ...] = ()
    online: tuple[Block, ...] = ()
    checkpoint_sizes: tuple[Block, ...] = ()
    online_scratch: Callable[[Dims], int] | None = None
    online_z: Callable[[Dims], int] | None = None
    online_outputs: Callable[[Mapping[str, np.ndarray], Dims], dict[str, Any]] | None = None
    rearm: Callable[[Mapping[str, np.ndarray], np.ndarray, Dims], None] | None = None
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
    condition: Callable[[Any], tuple[str, str, dict[str, Any]]] | None = None
    option: str = ""
    option_keys: Mapping[str, str] = field(default_factory=dict)
    from_option: Callable[[dict[str, Any]], Any] | None = None
    kind: str = ""
    from_kind: Callable[[dict[str, Any], Any, Any, Any, Any], Any] | None = None
    in_fmu: bool = False
    samples: bool = False
    period: Callable[[Any], float | None] | None = None

    def design(self, controller: Any) -> Any:
        """The law's design in ``controller`` (None: it has not the law): its ``attribute``, or its
        entry of the controller's ``laws``."""
        if self.attribute:
            return getattr(controller, self.attribute, None)
        return (getattr(controller, "laws", None) or {}).get(self.name)

    @property
    def gives_input(self) -> bool:
        """Whether it adds an input to ``u`` (its hook ``"input"`` or ``"online_input"``): the
        supervisor's nominal controller switches it off (see :attr:`rearm`)."""
        return "input" in self.hooks or "online_input" in self.hooks

    def sample_period(self, controller: Any) -> float | None:
        """The fixed period [s] of the law's design in ``controller`` (:attr:`period`; None: none)."""
        design = self.design(controller)
        return None if design is None or self.period is None else self.period(design)

    def online_scratch_size(self, d: Dims) -> int:
        """Work-vector entries its online hooks need after the controller's own scratch: those of
        :attr:`online_scratch`, and DOPRI5's (7 stages, a stage state and 6 step-controller entries)
        over its first online block where it has the hook ``"online_rhs"``."""
        own = int(self.online_scratch(d)) if self.online_scratch is not None else 0
        if "online_rhs" in self.hooks:
            size = self.online[0].length(d)
            own = max(own, 8 * size + 6)
        return own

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
