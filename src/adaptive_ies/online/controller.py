"""A stateful MRAC/LQR controller for a live loop that only sees samples.

Sampled-data definition (one code path for the live loop and :func:`adaptive_ies.online.sampled.simulate_sampled`):

* At call ``k`` (time ``t_k``) the controller receives the measurement ``x_k`` and the references
  ``x_ref(t_k)``, ``u_ref(t_k)``, forms ``r_k = K_r x_ref + u_ref`` and advances its own states
  over the elapsed ``dt = t_k - t_{k-1}`` (any ``dt >= 0``: irregular sampling is allowed):

  - reference model ``dx_r/dt = A_m x_r + B_m r + d_m + E_m w`` with ``r`` and ``w`` linear
    between the calls, integrated over ``dt`` by DOPRI5 (relative tolerance ``rtol``, 1e-8 by
    default, the continuous simulator's);
  - adaptive law ``dTheta/dt = -G e xi^T - sigma Theta``: trapezoidal rule on the forcing with the
    exact leakage factor ``a = exp(-sigma dt)``:
    ``Theta_k = a Theta_{k-1} - dt/2 (a G e_{k-1} xi_{k-1}^T + G e_k xi_k^T)`` (masked blocks fixed).

* It returns ``u_k = Theta_k xi_k``, ``xi_k = [r_k; phi(x_k); x_k; 1]``, which the plant holds
  until the next call (zero-order hold).

Measurement faults (missing, non-finite, stale, out of range) never touch the estimates: the
adaptation freezes (and restarts one clean sample after the fault clears), the input is the last
applied one (``"hold"``) or the nominal LQR law on the last good measurement (``"nominal"``), and
while faulted the input moves at most ``rate_limit * dt`` per call, and after the fault the gap to the
adaptive command closes at that rate.

The per-call arithmetic is :func:`adaptive_ies.online.kernel.step_core` (called through
:func:`~adaptive_ies.online.kernel.step_packed`), compiled by numba over
the loop's shared equations (:mod:`adaptive_ies.simulation.equations`); the reference model is
integrated between the calls by the simulator's DOPRI5 at a tight tolerance (``rtol``), which agrees
with the exact solution to about ``rtol``. This module checks the inputs and keeps the checkpoint
format.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..control.mrac import Controller
from ..validation import as_step_time
from ..exceptions import ValidationError
from ..control.modifications import none_packed
from ..simulation.equations import (
    AUG,
    EXTERNAL,
    LAW_FLAG,
    LAW_SLOTS,
    O_LO,
    O_STORE,
    W_SIZE,
    flags,
    layout,
    run_constants,
)
from ..laws.registry import LAWS, by_name, law_dims
from ..simulation.loop import basis_plan
from .kernel import (
    BAD_SIZE,
    BAD_X_REF,
    C_ADAPTIVE,
    FAULTS,
    HAS_E,
    HAS_U,
    HAS_X_GOOD,
    MODE,
    STARTED,
    STEPS,
    T_MEAS,
    T,
    law_blocks,
    pack_buffers,
    pack_constants,
    ready_step,
    scratch_size,
    state_offsets,
    step_packed,
)
from .supervisor import INPUT_LAWS, SupervisorRecord, SupervisorSettings
from .supervisor import check as check_supervisor
from .state import (
    FAULT_KINDS,
    MODES,
    STATE_FORMAT,
    STATE_VERSION,
    ControllerState,
    restore_state,
)

__all__ = ["ENGINES", "FAULT_KINDS", "STATE_FORMAT", "STATE_VERSION", "FaultSettings", "OnlineController"]

_DT_CACHE_SIZE = 64


@dataclass(frozen=True)
class FaultSettings:
    """How the online controller detects and rides through measurement faults.

    Parameters
    ----------
    lower, upper : sequence of float, optional
        Per-state bounds [state units]; a measurement outside them is ``out_of_range``.
        ``None`` (or +-inf entries) means unbounded.
    max_age : float
        A measurement older than this (``t - t_meas``) [s] is ``stale``. A measurement whose
        timestamp is not newer than the last accepted one is always stale.
    fallback : {"hold", "nominal"}
        Input during a fault: the last applied input, or the nominal law
        ``u = r - K_r x`` (``-K (x - x_ref) + u_ref`` under the LQR tracker) on the last good
        measurement (``x_ref`` if none yet).
    rate_limit : float or sequence of float, optional
        Largest input change per second [input units / s] while faulted and until the adaptive
        command is reached again after a fault; ``None`` means no limit.
    """

    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None
    max_age: float = math.inf
    fallback: Literal["hold", "nominal"] = "hold"
    rate_limit: float | Sequence[float] | None = None

    def resolved(self, n: int, m: int) -> tuple[list[float], list[float], float, str, list[float] | None]:
        """Bounds, age, fallback and rate limit as plain lists, checked against n and m."""
        lo = _bound_list("FaultSettings.lower", self.lower, n, -math.inf)
        hi = _bound_list("FaultSettings.upper", self.upper, n, math.inf)
        if any(a >= b for a, b in zip(lo, hi)):
            raise ValidationError(f"FaultSettings: every lower bound must be below its upper bound, got {lo} and {hi}")
        age = float(self.max_age)
        if not age > 0 or math.isnan(age):
            raise ValidationError(f"FaultSettings.max_age: must be > 0 seconds, got {self.max_age}")
        if self.fallback not in ("hold", "nominal"):
            raise ValidationError(f"FaultSettings.fallback: use 'hold' or 'nominal', got {self.fallback!r}")
        rate = None
        if self.rate_limit is not None:
            rate = _bound_list("FaultSettings.rate_limit", self.rate_limit, m, math.inf)
            if any(not v > 0 for v in rate):
                raise ValidationError(f"FaultSettings.rate_limit: must be > 0 per input, got {rate}")
        return lo, hi, age, self.fallback, rate


def _bound_list(name: str, value: Any, size: int, default: float) -> list[float]:
    if value is None:
        return [default] * size
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(size, arr[0])
    if arr.size != size or np.any(np.isnan(arr)):
        raise ValidationError(f"{name}: expected {size} numbers (one per entry), got {np.asarray(value).tolist()}")
    return [float(v) for v in arr]


ENGINES = ("auto", "numba", "interpreted")


def _resolve_engine(engine: str) -> str:
    if engine == "python":
        return "numba"  # the former interpreted engine: the step is compiled now (numba is a dependency)
    if engine not in ENGINES:
        raise ValidationError(f"OnlineController: engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    return "interpreted" if engine == "interpreted" else "numba"


class OnlineController:
    """The adaptive (or LQR) controller of a :class:`~adaptive_ies.control.mrac.Controller`, one sample at a time.

    Parameters
    ----------
    controller : Controller
        From :func:`~adaptive_ies.control.mrac.mrac_controller` or :func:`~adaptive_ies.control.mrac.lqr_controller`.
    faults : FaultSettings
        Fault detection and ride-through.
    x_r0 : array_like, shape (n,), optional
        Initial reference-model state; the first good measurement if omitted (as the batch
        simulator starts the reference model at the plant's initial state).
    engine : {"auto", "numba", "interpreted"}
        The per-call arithmetic is compiled by numba (the first controller of a process compiles
        it or loads it from numba's cache). ``"python"``, the former interpreted engine, is accepted
        and runs the compiled step. ``"interpreted"`` runs the compiled step's own source in the
        interpreter (:mod:`adaptive_ies.online.interpreted`: nothing compiled or loaded, a few ms a
        call) until :meth:`compile`; a restarted runtime's first ticks.
    rtol : float
        Relative tolerance of the reference model's integration between calls (default 1e-8, as
        the continuous simulator's; the absolute tolerance is ``1e-2 rtol``).

    Examples
    --------
    >>> ctl = OnlineController(mrac_controller(plant, settings, tracker=tracker))  # doctest: +SKIP
    >>> u = ctl.step(t, x_measured, x_ref, u_ref)  # doctest: +SKIP
    """

    def __init__(self, controller: Controller, faults: FaultSettings = FaultSettings(), *, x_r0: Any = None,
                 engine: str = "auto", rtol: float = 1e-8, supervisor: SupervisorSettings | None = None):
        if not isinstance(controller, Controller):
            raise ValidationError(f"OnlineController: expected a Controller, got {type(controller).__name__}")
        if not isinstance(faults, FaultSettings):
            raise ValidationError(f"OnlineController: faults must be FaultSettings, got {type(faults).__name__}")
        ref = controller.reference
        self.controller = controller
        self.fault_settings = faults
        self.engine = _resolve_engine(engine)
        self.n = n = int(ref.A_m.shape[0])
        self.m = m = int(controller.theta0.shape[0])
        self.q = q = int(controller.theta0.shape[1])
        p = controller.basis.size
        lo, hi, max_age, fallback, rate = faults.resolved(n, m)
        self._A_m = np.asarray(ref.A_m, dtype=float)
        self._sigma = float(controller.sigma)
        self._mask = [float(v) for v in controller.adapt_mask]
        k = int(ref.E_m.shape[1])
        self.k = k
        self._plan = basis_plan(controller.basis)
        # features the kernel does not compile are evaluated here
        self._basis = controller.basis if np.any(self._plan[:, 0] == EXTERNAL) else None
        x0 = None if x_r0 is None else _finite_list("x_r0", x_r0, n)
        if not (isinstance(rtol, (int, float)) and 1e-14 <= rtol <= 1e-3):
            raise ValidationError(f"OnlineController: rtol must be a number in [1e-14, 1e-3], got {rtol!r}")
        # the added laws this controller has (:mod:`adaptive_ies.laws`), their designs and layout sizes
        self._designs = {law.name: law.design(controller) for law in LAWS if law.design(controller) is not None}
        self._law_layout = {name: tuple(by_name(name).sizes_of(d)) for name, d in self._designs.items()}
        self._law_dims = {name: law_dims(by_name(name), n, m, p, k, sz) for name, sz in self._law_layout.items()}
        #: each law's blocks of the state (checkpoint fields) with their sizes, and the checkpoint's sizes
        self._law_blocks = {name: size for name, size in law_blocks(n, m, q, k, self._law_layout).items() if size}
        self._checkpoint_sizes = {b.name: b.length(self._law_dims[law.name]) for law in LAWS
                                  if law.name in self._designs for b in law.checkpoint_sizes}
        self._C = pack_constants(
            n, m, q, p, k, adaptive=controller.adaptive, sigma=self._sigma, max_age=max_age,
            bounded=any(math.isfinite(v) for v in lo + hi), rate=rate, fallback_nominal=fallback == "nominal",
            x_r0=x0, rtol=float(rtol), K_r=ref.K_r, G=controller.G, mask=self._mask, lower=lo, upper=hi,
            A_m=ref.A_m, B_m=ref.B_m, d_m=ref.d_m, E_m=ref.E_m, laws=self._law_layout)
        self._off = state_offsets(n, m, q, k, laws=self._law_layout)
        self._I = layout(n, m, p, 1, k, laws=self._law_layout)
        # where each law's online hooks find its states (Law.online_z: in its online block or in a
        # scratch row, not after the loop's states as in the continuous loop)
        for name, d in self._law_dims.items():
            online_z = by_name(name).online_z
            if online_z is not None:
                self._I[LAW_SLOTS[name].z] = online_z(d)
        laws_scratch = max((by_name(name).online_scratch_size(d) for name, d in self._law_dims.items()), default=0)
        self._W = np.zeros(int(self._I[W_SIZE]) + scratch_size(n, m, q, laws_scratch))
        # the law's modifications: run constants of the work vector and flags, as in the continuous loop
        md = controller.mods
        packed = none_packed(n, m, q) if md is None else md.packed()
        constants = np.concatenate([run_constants(np.full(m, -np.inf), np.full(m, np.inf), np.full(m, np.inf),
                                                  np.zeros(m), packed)]
                                   + [d.packed() for d in self._designs.values()])  # registry order
        o_lo = int(self._I[O_LO])
        if o_lo + constants.size != int(self._I[O_STORE]):
            raise AssertionError("OnlineController: the law's constants do not fill the work vector's layout")
        self._W[o_lo:o_lo + constants.size] = constants
        on = (lambda name: False) if md is None else (lambda name: bool(getattr(md, name)))  # noqa: E731
        #: the flags of the laws that give an input: off while the supervisor's nominal controller acts
        self._input_flags = [LAW_FLAG[name] for name in INPUT_LAWS]
        self._F = flags(adaptive=controller.adaptive, leaky=self._sigma != 0.0, emod=on("has_e_mod"),
                        deadzone=on("has_dead_zone"), proj=on("has_projection"), crm=on("has_crm"),
                        aug=on("augmented"), **{name: True for name in self._designs})
        if supervisor is not None and not isinstance(supervisor, SupervisorSettings):
            raise ValidationError(f"supervisor: expected SupervisorSettings, got {type(supervisor).__name__}")
        self._sup = None if supervisor is None else supervisor.resolved(n)
        #: The supervisor's record (None without a supervisor); see :mod:`adaptive_ies.online.supervisor`.
        self.supervisor = None if supervisor is None else SupervisorRecord()
        md = controller.mods
        self._theta_nominal = (md.proj_centre if md is not None else np.asarray(controller.theta0, float)).reshape(-1)
        self._adapted = np.tile(np.asarray(controller.adapt_mask) != 0, m)
        self._out = np.zeros(m)
        self._phi = np.zeros(p)
        self._none_x = np.zeros(n)
        # one float and one int buffer for the kernel, the arrays above as views into them
        self._B, self._J, views = pack_buffers(
            (np.zeros(self._off["size"]), self._C, self._W, self._phi, self._out, np.zeros(k), np.zeros(m)),
            (self._I, self._F, self._plan))
        self._S, self._C, self._W, self._phi, self._out, self._w, self._ua, self._I, self._F, self._plan = views
        self._step = step_packed
        if self.engine == "interpreted":
            from .interpreted import interpreted_step

            self._step = interpreted_step()
        else:
            ready_step(self._B, self._J, n, m)
        self._set_state(ControllerState(theta=np.asarray(controller.theta0, dtype=float).reshape(-1).tolist()))

    def compile(self) -> None:
        """From now on the compiled step (loaded from numba's cache, or compiled): the engine
        ``"interpreted"``'s switch; the state is the buffers both run on, so nothing else changes."""
        if self._step is not step_packed:
            ready_step(self._B, self._J, self.n, self.m)
            self._step = step_packed
            self.engine = "numba"

    # ------------------------------------------------------------------ read-only views
    def _block(self, name: str, size: int) -> list[float]:
        at = self._off[name]
        return [float(v) for v in self._S[at:at + size]]

    @property
    def t(self) -> float | None:
        """Time of the last call [s] (None before the first)."""
        return float(self._S[T]) if self._S[STARTED] else None

    @property
    def theta(self) -> np.ndarray:
        """Current estimates ``Theta`` (m, q) over the blocks ``[r, phi, x, bias]``."""
        return np.array(self._block("theta", self.m * self.q)).reshape(self.m, self.q)

    @property
    def x_r(self) -> np.ndarray:
        """Current reference-model state (n,); empty before the first call."""
        return np.array(self._block("x_r", self.n) if self._S[STARTED] else [])

    def _law_views(self, name: str) -> dict[str, np.ndarray]:
        """The online blocks of the law ``name`` the controller has, as views of the state ``S``."""
        d = self._law_dims[name]
        return {b.name: self._S[self._off[b.name]:self._off[b.name] + b.length(d)] for b in by_name(name).online}

    def law_states(self, name: str) -> dict[str, Any] | None:
        """The outputs of the added law ``name`` (:data:`adaptive_ies.laws.registry.NAMES`) read from
        its online state, as the continuous loop's ``extra[output_prefix + key]`` (each law's
        ``online_outputs``); None when the controller has not the law or the law declares none.

        Raises
        ------
        KeyError
            No law of that name is registered.
        """
        law = by_name(name)
        if name not in self._designs or law.online_outputs is None:
            return None
        return law.online_outputs(self._law_views(name), self._law_dims[name])

    @property
    def stack(self) -> dict[str, float] | None:
        """Concurrent learning's history stack: ``{"rank", "min_sv", "count"}`` (None without it);
        :meth:`law_states` of ``"cl"``, kept for existing code."""
        return self.law_states("cl")

    @property
    def l1_states(self) -> dict[str, np.ndarray] | None:
        """The L1 augmentation's states (None without it): ``xhat`` (n), ``theta`` (m, n),
        ``sigma`` (m), ``sigma_full`` (n) and ``filter`` (order m), as the continuous loop's
        ``extra["l1_*"]``; :meth:`law_states` of ``"l1"``, kept for existing code."""
        return self.law_states("l1")

    @property
    def faults(self) -> dict[str, int]:
        """Faults seen so far, by kind (:data:`FAULT_KINDS`)."""
        return {k: int(self._S[FAULTS + i]) for i, k in enumerate(FAULT_KINDS)}

    @property
    def mode(self) -> str:
        """``"ok"``, ``"fault"`` or ``"recover"`` (rate-limited return to the adaptive command)."""
        return MODES[int(self._S[MODE])]

    @property
    def steps(self) -> int:
        """Number of calls to :meth:`step`."""
        return int(self._S[STEPS])

    # ------------------------------------------------------------------ the loop
    def _input(self, name: str, value: Any, size: int) -> Any:
        """``value`` as a new float64 vector, the kernel's type (ValidationError on the wrong size or type)."""
        return np.array(_float_list(name, value, size))

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, t_meas: float | None = None,
             w: Any = None, u_applied: Any = None) -> np.ndarray:
        """Advance to time ``t`` with measurement ``x`` and return the input to hold.

        Parameters
        ----------
        t : float
            Controller time [s]; must not go backwards (equal times are allowed: no advance).
        x : array_like (n,) or None
            Measured state [state units]; None when the sample is missing.
        x_ref : array_like (n,)
            State reference at ``t``.
        u_ref : array_like (m,)
            Feed-forward (or, for a directly given reference model, the command) at ``t``.
        t_meas : float, optional
            Timestamp of the measurement [s] (``t`` if omitted); see :class:`FaultSettings`.
        w : array_like (k,), optional
            Measured exogenous inputs at ``t``, when the controller's model has any.
        u_applied : array_like (m,), optional
            The input the actuators actually applied since the last call (after their limits);
            the augmented error adapts on ``u_applied - u_cmd``. Omitted: the last returned input
            is taken as applied.

        Returns
        -------
        ndarray, shape (m,)
            The input to apply until the next call [input units].

        Raises
        ------
        ValidationError
            Time going backwards, or references of the wrong size or non-finite (operator
            errors, unlike measurement faults, are not ridden through).
        """
        return self._advance(t, x, x_ref, u_ref, t_meas, w, u_applied).copy()

    def step_list(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, t_meas: float | None = None,
                  w: Any = None, u_applied: Any = None) -> list[float]:
        """:meth:`step` returning a list of floats."""
        return self._advance(t, x, x_ref, u_ref, t_meas, w, u_applied).tolist()

    def _advance(self, t: Any, x: Any, x_ref: Any, u_ref: Any, t_meas: Any, w: Any = None,
                 u_applied: Any = None) -> Any:
        S = self._S
        started = bool(S[STARTED])
        t = as_step_time(t, float(S[T]) if started else None)
        has_x = x is not None
        has_tm = t_meas is not None
        tm = float(t_meas) if has_tm else t
        if self.k:
            if w is None:
                raise ValidationError(f"step: the controller's model has {self.k} measured exogenous inputs; give w=")
            wv = self._input("w", w, self.k)
            if not np.all(np.isfinite(wv)):
                raise ValidationError(f"w: contains a non-finite value ({list(wv)}); give finite numbers")
            self._w[:] = wv
        has_ua = u_applied is not None
        if has_ua:
            ua = self._input("u_applied", u_applied, self.m)
            if not np.all(np.isfinite(ua)):
                raise ValidationError(f"u_applied: contains a non-finite value ({list(ua)}); give finite numbers")
            self._ua[:] = ua
        code = BAD_SIZE
        if self._basis is None and self._step is step_packed:  # float64 vectors go straight in: the kernel checks
            try:                                                 # their sizes
                code = step_packed(self._B, self._J, t, x if has_x else self._none_x, has_x, x_ref, u_ref, tm, has_tm,
                                   has_ua)
            except TypeError:  # not float64 contiguous arrays: converted below
                pass
        if code == BAD_SIZE:  # checked and converted one by one, with the error that says which
            xr = self._input("x_ref", x_ref, self.n)
            ur = self._input("u_ref", u_ref, self.m)
            xv = self._input("x", x, self.n) if has_x else self._none_x
            if self._basis is not None and has_x and all(map(math.isfinite, xv)):
                self._phi[:] = _float_list("phi(x)", self._basis(np.array(xv, dtype=float)[None, :], t)[0],
                                           self._phi.size)
            code = self._step(self._B, self._J, t, xv, has_x, xr, ur, tm, has_tm, has_ua)
        if code:
            name, value = ("x_ref", x_ref) if code == BAD_X_REF else ("u_ref", u_ref)
            raise ValidationError(f"{name}: contains a non-finite value ({list(np.ravel(value))}); give finite numbers")
        if self._sup is not None and not self.supervisor.tripped and S[HAS_E] and S[MODE] == 0.0:
            self._supervise(t)
        return self._out

    def _supervise(self, t: float) -> None:
        """Leave the adaptive law for the nominal controller when this call left the safe set
        (:func:`adaptive_ies.online.supervisor.check`, compiled; the sampled loop's too)."""
        check_supervisor(self, t)

    def rearm(self) -> None:
        """Resume adaptation after the supervisor took over (from the nominal gains)."""
        if self.supervisor is not None and self.supervisor.tripped:
            self.supervisor.tripped = False
            self._C[C_ADAPTIVE] = float(self.controller.adaptive)
            x_good = self._S[self._off["x_good"]:self._off["x_good"] + self.n]
            for name in self._designs:  # each law's inputs on again, then what it declares a rearm does
                law = by_name(name)
                if law.gives_input:
                    self._F[LAW_FLAG[name]] = 1
                if law.rearm is not None:
                    law.rearm(self._law_views(name), x_good, self._law_dims[name])

    def freeze(self, frozen: bool = True) -> None:
        """Hold the estimates (``frozen``), e.g. while an operator sets the inputs by hand, or let them
        adapt again (not while the supervisor holds the nominal controller)."""
        tripped = self.supervisor is not None and self.supervisor.tripped
        self._C[C_ADAPTIVE] = 0.0 if (frozen or tripped) else float(self.controller.adaptive)

    @property
    def frozen(self) -> bool:
        """True while the estimates are held (by :meth:`freeze` or the supervisor)."""
        return self.controller.adaptive and self._C[C_ADAPTIVE] == 0.0

    def restore_supervisor(self, record: dict[str, Any]) -> None:
        """Restore the supervisor's record (``SupervisorRecord.to_dict()``) after loading a checkpoint:
        a tripped supervisor keeps the nominal controller (adaptation frozen, no added law's input)."""
        if self.supervisor is None:
            return
        self.supervisor = SupervisorRecord(tripped=bool(record.get("tripped")),
                                           events=[dict(e) for e in record.get("events", [])])
        if self.supervisor.tripped:
            self._C[C_ADAPTIVE] = 0.0
            self._F[self._input_flags] = 0

    # ------------------------------------------------------------------ checkpoints
    def _get_state(self) -> ControllerState:
        """The state vector as a :class:`ControllerState` (Python floats, exactly)."""
        S, n, m, q = self._S, self.n, self.m, self.q
        started, mode = bool(S[STARTED]), self.mode
        blk = self._block
        return ControllerState(
            t=float(S[T]) if started else None, x_r=blk("x_r", n) if started else [], theta=blk("theta", m * q),
            r=blk("r", m) if started else None, e=blk("e", n) if S[HAS_E] else None,
            xi=blk("xi", q) if S[HAS_E] else None, u=blk("u", m) if S[HAS_U] else None,
            x_good=blk("x_good", n) if S[HAS_X_GOOD] else None, t_meas=float(S[T_MEAS]), mode=mode,
            offset=blk("offset", m) if mode == "recover" else None, faults=self.faults, steps=self.steps,
            w=blk("w", self.k) if self.k else None,
            e_d=blk("e_d", n) if self._F[AUG] else None, k_d=blk("k_d", m * m) if self._F[AUG] else None,
            laws={name: blk(name, size) for name, size in self._law_blocks.items()})

    def _set_state(self, st: ControllerState) -> None:
        """Load a :class:`ControllerState` into the state vector."""
        off = self._off
        S = [0.0] * off["size"]
        S[T] = 0.0 if st.t is None else st.t
        for slot, present in ((STARTED, st.t), (HAS_E, st.e), (HAS_U, st.u), (HAS_X_GOOD, st.x_good)):
            S[slot] = float(present is not None)
        S[MODE], S[STEPS], S[T_MEAS] = float(MODES.index(st.mode)), float(st.steps), st.t_meas
        for i, k in enumerate(FAULT_KINDS):
            S[FAULTS + i] = float(st.faults[k])
        for name, values in (("x_r", st.x_r), ("theta", st.theta), ("r", st.r), ("e", st.e), ("xi", st.xi),
                             ("u", st.u), ("x_good", st.x_good), ("offset", st.offset), ("w", st.w),
                             ("e_d", st.e_d), ("k_d", st.k_d), *st.laws.items()):
            if values:
                S[off[name]:off[name] + len(values)] = values
        self._S[:] = S  # in place: the kernel's buffer holds it

    def state_dict(self) -> dict[str, Any]:
        """The controller's dynamic state and sizes, JSON-ready with exact floats (``float.hex``).

        See :func:`adaptive_ies.online.checkpoint.save_checkpoint` to write it to a file.
        """
        s = self._get_state()
        hx = _hex_list
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "controller": self.controller.name,
            "sizes": {"n": self.n, "m": self.m, "q": self.q, **self._law_sizes()},
            "basis": list(self.controller.basis.names),
            "theta_labels": list(self.controller.labels),  # state.theta's entries, row-major
            "design": {"G": hx(np.asarray(self.controller.G).reshape(-1).tolist()),
                       "A_m": hx(self._A_m.reshape(-1).tolist()), "sigma": float.hex(self._sigma),
                       "mask": hx(self._mask)},
            "state": {
                "t": None if s.t is None else float.hex(s.t),
                "x_r": hx(s.x_r), "theta": hx(s.theta), "r": _hex_or_none(s.r), "e": _hex_or_none(s.e),
                "xi": _hex_or_none(s.xi), "u": _hex_or_none(s.u), "x_good": _hex_or_none(s.x_good),
                "t_meas": float.hex(s.t_meas), "mode": s.mode, "offset": _hex_or_none(s.offset),
                **({"w": _hex_list(s.w)} if s.w is not None else {}),
                **({"e_d": _hex_list(s.e_d), "k_d": _hex_list(s.k_d)} if s.e_d is not None else {}),
                **{name: _hex_list(values) for name, values in s.laws.items()},
                "faults": dict(s.faults), "steps": s.steps,
            },
        }

    def _law_sizes(self) -> dict[str, int]:
        """The added laws' state sizes, in the checkpoint's ``sizes`` (as each law declares them; absent for plain MRAC)."""
        return dict(self._checkpoint_sizes)

    def load_state_dict(self, doc: Any) -> None:
        """Restore a state from :meth:`state_dict` (refuses other versions, sizes and designs).

        Raises
        ------
        CheckpointError
            Not a controller state, another format version, another plant size or design.
        """
        self._set_state(restore_state(self, doc))

    @classmethod
    def from_state_dict(cls, controller: Controller, doc: Any, faults: FaultSettings = FaultSettings(),
                        *, engine: str = "auto") -> OnlineController:
        """A controller for ``controller`` resumed from the state ``doc``."""
        ctl = cls(controller, faults, engine=engine)
        ctl.load_state_dict(doc)
        return ctl


def _float_list(name: str, value: Any, size: int) -> list[float]:
    """``value`` as a list of ``size`` floats (ValidationError on the wrong size or type)."""
    if type(value) is np.ndarray and value.shape == (size,) and value.dtype == np.float64:
        return value.tolist()  # the common case: already Python floats, skip the conversions
    try:
        vals = value.tolist() if isinstance(value, np.ndarray) else value
        out = list(map(float, vals)) if isinstance(vals, (list, tuple)) else [float(vals)]
    except (TypeError, ValueError):
        raise ValidationError(f"{name}: expected {size} numbers, got {value!r}") from None
    if len(out) != size:
        raise ValidationError(f"{name}: expected {size} entries, got {len(out)}")
    return out


def _finite_list(name: str, value: Any, size: int) -> list[float]:
    """As :func:`_float_list`, and every entry finite."""
    out = _float_list(name, value, size)
    if not all(map(math.isfinite, out)):
        raise ValidationError(f"{name}: contains a non-finite value ({out}); give finite numbers")
    return out


def _hex_list(values: Sequence[float]) -> list[str]:
    return [float.hex(float(v)) for v in values]


def _hex_or_none(values: Sequence[float] | None) -> list[str] | None:
    return None if values is None else _hex_list(values)
