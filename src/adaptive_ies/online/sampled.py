"""Sampled-data closed loops: the online controller against a simulated plant.

:func:`simulate_sampled` is the batch counterpart of a live loop. At every sample the
:class:`~adaptive_ies.online.controller.OnlineController` of each run sees the plant state and the
references at that sample and returns an input; the plant then goes to the next sample with the
input held (zero-order hold) by :class:`PlantStepper` (the exact step of a linear plant, else DOPRI5). A hand-written loop
that calls ``OnlineController.step`` and ``PlantStepper.advance`` gives the same trajectory.

A controller may also be any object with its own ``step(t, x, x_ref, u_ref, *, w=None,
u_applied=None) -> u`` (the MPC, the PID): :class:`StepControllerLoop` calls it at each sample, with
the reference preview a controller with a horizon ``N`` and period ``Ts`` asks for and the input the
plant held since the last sample, so baselines and MRAC run through one loop against the same plant.
"""

from __future__ import annotations

import inspect
import time as _time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..control.mrac import Controller
from ..control.zoh_loop import is_uniform, reference_preview
from ..exceptions import SimulationDivergedError, ValidationError
from ..models.data import ReferenceTrajectory
from ..models.plant import Plant
from ..simulation.equations import (
    EXTERNAL,
    O_PHIP,
    O_U,
    O_W0,
    O_WS,
    PLAN_WIDTH,
    W_SIZE,
    flags,
)
from ..simulation.kernel import (
    PLANT,
    _compiled_rhs,
    _instance,
    _rebind,
    dopri5_interval,
    zoh_size,
)
from ..simulation.loop import basis_plan
from ..simulation.metrics import MetricAccumulator, cached_layout
from ..simulation.results import BatchResult, SimulationResult
from ..simulation.simulate import check_piecewise_period
from ..validation import as_scalar
from .controller import FaultSettings, OnlineController
from .sampled_kernel import _advance_plant, _record_laws, clip_jit, compilable, run_compiled, step_jit

__all__ = ["PlantStepper", "StepControllerLoop", "simulate_sampled"]


class PlantStepper:
    """Integrates a batch of plants over one sample interval with the input held.

    A linear plant (no matched nonlinearity, no disturbance ``d(t)``) takes the exact step over
    the interval (:func:`adaptive_ies.simulation.kernel.zoh_coefficients`: the input held, the
    measured exogenous inputs linear), computed once per plant and interval length. Any other plant
    is integrated by the simulator's DOPRI5 over its right-hand side
    (:data:`adaptive_ies.simulation.kernel.dopri5_plant`), so a sampled loop and a continuous one
    share every equation; a plant basis the compiled equations do not evaluate, or a disturbance
    ``d(t)``, runs the same integrator interpreted with those evaluated in Python.

    Parameters
    ----------
    plants : sequence of Plant
        Plants sharing n, m and basis.
    rtol, atol : float
        Tolerances of the DOPRI5 integration over each interval (a nonlinear plant's).
    max_step : float, optional
        Kept for compatibility; the step is chosen by error control.
    """

    def __init__(self, plants: Sequence[Plant], max_step: float = 0.25, *, rtol: float = 1e-10, atol: float = 1e-12):
        plants = list(plants)
        if not plants or not all(isinstance(p, Plant) for p in plants):
            raise ValidationError("PlantStepper: give one or more Plant objects")
        p0 = plants[0]
        self.n, self.m, self.k = p0.n_states, p0.n_inputs, p0.n_exogenous
        for i, p in enumerate(plants):
            if (p.n_states, p.n_inputs) != (self.n, self.m) or p.basis.names != p0.basis.names:
                raise ValidationError(f"PlantStepper: plant {i} differs from plant 0 in size or basis")
            if p.disturbance is not p0.disturbance:
                raise ValidationError(f"PlantStepper: plant {i} has another disturbance than plant 0")
        self.max_step = as_scalar("max_step", max_step, minimum=0.0, strict=True)
        self.rtol = as_scalar("rtol", rtol, minimum=0.0, strict=True)
        self.atol = as_scalar("atol", atol, minimum=0.0, strict=True)
        n, m, k = self.n, self.m, self.k
        pplan = basis_plan(p0.basis)
        self.basis, self.disturbance = p0.basis, p0.disturbance
        none = np.zeros((0, PLAN_WIDTH), dtype=np.int64)
        self._P = [(p.model.A, p.model.B, p.model.E, p.model.D, p.nominal.B @ p.theta_nl, np.zeros((n, n)),
                    np.zeros((m, n)), np.zeros(1), 0.0, none, pplan) for p in plants]
        self._Br = [p.nominal.B for p in plants]
        self._F = [flags(has_nl=p.has_nonlinearity, has_d=self.disturbance is not None) for p in plants]
        self._I = cached_layout(n, m, 0, pplan.shape[0], k)
        self._W = np.zeros(int(self._I[W_SIZE]))
        self._ks, self._ztmp, self._Brd = np.zeros((7, n)), np.zeros(n), np.zeros(n)
        # each plant's step cache (the exact step's coefficients for the last interval length)
        self._Z = [np.full(zoh_size(n, m, k), np.nan) for _ in plants]
        self._python = bool(np.any(pplan[:, 0] == EXTERNAL)) or self.disturbance is not None
        if self._python:
            self._step = _interpreted_plant_step(self)

    def advance(self, t0: float, t1: float, x: np.ndarray, u: np.ndarray, w0: Any = None, w1: Any = None) -> np.ndarray:
        """State at ``t1`` [s] of every plant from ``x`` (b, n) at ``t0`` with ``u`` (b, m) held.

        ``w0``, ``w1`` are the measured exogenous inputs at ``t0`` and ``t1`` (linear in between),
        when the plants have any.
        """
        dt = float(t1) - float(t0)
        x = np.array(x, dtype=float, ndmin=2)
        if dt <= 0:
            return x.copy()
        u = np.asarray(u, dtype=float).reshape(x.shape[0], self.m)
        I, W, k = self._I, self._W, self.k
        if k:
            if w0 is None or w1 is None:
                raise ValidationError(f"PlantStepper.advance: the plants have {k} exogenous inputs; give w0 and w1")
            w0, w1 = np.asarray(w0, dtype=float), np.asarray(w1, dtype=float)
            W[I[O_W0]:I[O_W0] + k] = w0
            W[I[O_WS]:I[O_WS] + k] = (w1 - w0) / dt
        out = np.empty_like(x)
        for i in range(x.shape[0]):
            W[I[O_U]:I[O_U] + self.m] = u[i]
            z = np.ascontiguousarray(x[i])
            if self._python:
                self._step(z, float(t0), float(t1), i)
            else:
                _advance_plant(z, self._ks, self._ztmp, dt, self._P[i], I, self._F[i], W, self._Brd, self.rtol,
                               self.atol, self._Z[i])
            out[i] = z
        return out


def _interpreted_plant_step(st: PlantStepper) -> Any:
    """The plant integrator run by CPython with the plant basis and ``d(t)`` evaluated in Python."""
    n = st.n
    now = {"t0": 0.0, "i": 0}

    def rhs(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row):
        t = now["t0"] + dtk
        ext = pplan[:, 0] == EXTERNAL
        if ext.any():
            at = int(I[O_PHIP])
            blk = W[at:at + ext.size]
            blk[ext] = st.basis(z[None, :n], t)[0][ext]
        if st.disturbance is not None:
            Brd[:] = st._Br[now["i"]] @ np.asarray(st.disturbance(t), dtype=float).reshape(st.m)
        _compiled_rhs(PLANT, z, dtk, (A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan), I, F, W, Brd, out, row)

    def first(z, ks, P, I, F, W, Brd):
        rhs(z, 0.0, *P, I, F, W, Brd, ks, 0)

    # _advance_plant's own source, with the plant's right-hand side evaluated here
    step = _rebind(_advance_plant, first_plant=first,
                   dopri5_plant=_instance(dopri5_interval, rhs, "plant_interpreted", None))

    def advance(z, t0, t1, i):
        now["t0"], now["i"] = t0, i
        step(z, st._ks, st._ztmp, t1 - t0, st._P[i], st._I, st._F[i], st._W, st._Brd, st.rtol, st.atol, st._Z[i])

    return advance


class StepControllerLoop:
    """A controller with its own ``step()`` (MPC, PID) as one run of :func:`simulate_sampled`.

    At sample ``k`` it calls ``controller.step(t_k, x_k, x_ref, u_ref, w=..., u_applied=...)``:
    ``x_ref``, ``u_ref`` (and ``w``) are the samples at ``t_k`` or, for a controller with a horizon
    ``N`` and a period ``Ts``, their preview at ``t_k, t_k + Ts, ...`` (``N + 1`` and ``N`` rows);
    ``u_applied`` is the input the plant held since the last sample (after the actuators). Keyword
    arguments the controller's ``step`` does not take are not passed (the PID takes neither).

    Parameters
    ----------
    controller : object with ``step``
        E.g. :class:`~adaptive_ies.control.mpc.MPCController`, :class:`~adaptive_ies.control.pid.PIDController`.
    t : ndarray (N,)
        Sample times [s].
    x_ref, u_ref : ndarray (N, n), (N, m)
        References at the samples.
    w : ndarray (N, k), optional
        Measured exogenous inputs at the samples (passed only to a controller with a model of them).
    """

    q = 0  # no adaptive parameters to record (unless the controller declares record_theta)

    def __init__(self, controller: Any, t: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray, w: np.ndarray | None = None):
        step = getattr(controller, "step", None)
        if not callable(step):
            raise ValidationError(f"simulate_sampled: a controller must be a Controller or have step(t, x, x_ref, "
                                  f"u_ref); got {type(controller).__name__}")
        params = inspect.signature(step).parameters
        self.controller = controller
        self.name = str(getattr(controller, "name", type(controller).__name__))
        self._applied = "u_applied" in params
        self._w = w if ("w" in params and w is not None and getattr(controller, "k", 0)) else None
        self._t, self._xr, self._ur = t, x_ref, u_ref
        self._N = int(getattr(controller, "N", 0) or 0)
        Ts = float(getattr(controller, "Ts", 0.0) or 0.0)
        self._Ts = Ts
        self._sliced = self._N == 0 or is_uniform(t, Ts)
        self.x_r = np.full(x_ref.shape[1], np.nan)
        # a controller that declares record_theta has its estimate (m, q) recorded at every sample
        self._record = bool(getattr(controller, "record_theta", False))
        self.theta = np.asarray(controller.theta, float) if self._record else np.zeros((u_ref.shape[1], 0))
        self.q = self.theta.shape[1]
        self.faults: dict[str, int] = {}

    def _rows(self, arr: np.ndarray, k: int, rows: int) -> np.ndarray:
        if not self._N:
            return arr[k]
        return reference_preview(self._t, arr, k, rows, self._Ts, self._sliced)

    def step(self, k: int, x: np.ndarray, u_applied: np.ndarray | None) -> np.ndarray:
        """The input to hold from sample ``k``, given the plant state ``x`` there."""
        N = self._N
        kw: dict[str, Any] = {}
        if self._w is not None:
            kw["w"] = self._rows(self._w, k, N)
        if self._applied and u_applied is not None:
            kw["u_applied"] = u_applied
        self.x_r = self._xr[k]
        u = np.asarray(self.controller.step(float(self._t[k]), x, self._rows(self._xr, k, N + 1),
                                            self._rows(self._ur, k, N), **kw), dtype=float)
        if self._record:
            self.theta = self.controller.theta
        return u


def simulate_sampled(
    plants: Sequence[Plant],
    controllers: Sequence[Any],
    reference: ReferenceTrajectory,
    *,
    faults: FaultSettings = FaultSettings(),
    x0: Any = None,
    w: Any = None,
    actuators: Any = None,
    xm0: Any = None,
    supervisor: Any = None,
    max_step: float = 0.25,
    keep_trajectories: bool = True,
    divergence_bound: float = 1e8,
    measurement_noise: Any = None,
    engine: str = "auto",
) -> BatchResult:
    """Simulate sampled-data loops: the online controller at every sample, the plant in between.

    Parameters
    ----------
    plants, controllers : sequences of equal length
        One plant and one controller per run (sharing n, m and bases). A controller is a
        :class:`~adaptive_ies.control.mrac.Controller` (run by an
        :class:`~adaptive_ies.online.controller.OnlineController`) or any object with
        ``step(t, x, x_ref, u_ref, *, w=None, u_applied=None) -> u`` (run by
        :class:`StepControllerLoop`; its ``x_r`` in the results is ``x_ref``, its ``theta`` empty unless it
        declares ``record_theta``: then its ``theta`` (m, q) at every sample).
    reference : ReferenceTrajectory
        The sample times [s] (the controller is called at each) and the references there.
    faults : FaultSettings
        Passed to every :class:`~adaptive_ies.online.controller.OnlineController`.
    x0 : array_like, optional
        Initial plant state (one for all runs, or one per run); ``x_ref(t_0)`` if omitted.
    w : array_like (N, k), optional
        Measured exogenous inputs at the samples, when the plants have any (``reference.w`` if
        the reference carries them); linear between samples for the plant.
    xm0 : array_like (n,), optional
        Initial reference-model state of every controller (the first measurement if omitted).
    supervisor : SupervisorSettings, optional
        The controllers' safe set (:mod:`adaptive_ies.online.supervisor`); each run's record is in
        ``extra["supervisor"]``.
    actuators : Actuators, optional
        The inputs' actuators (:class:`~adaptive_ies.models.actuators.Actuators`): at each sample
        the controller's command ``u_cmd`` passes the lag (exact over the sample period), the rate
        limit and the magnitude limits (:func:`~adaptive_ies.models.actuators.actuator_step`), and
        the plant holds the result until the next sample. ``u`` in the results is the applied input,
        ``extra["u_cmd"]`` the command. Each controller is told the applied input at its next call
        (``u_applied``; the augmented error adapts on it).
    max_step : float
        Kept for compatibility (:class:`PlantStepper` chooses its steps by error control).
    keep_trajectories : bool
        Keep the sampled trajectories (else only the metrics).
    divergence_bound : float
        A run whose state leaves ``|x| <= divergence_bound`` or becomes non-finite is frozen
        and flagged.
    measurement_noise : array_like (N, n) or (runs, N, n), optional
        Added to the plant state [state units] that each controller sees at each sample (one
        sequence for every run, or one per run). The plant itself stays noise-free, and the
        metrics and ``x`` in the results are the true state's.
    engine : {"auto", "compiled", "python"}
        ``"auto"``: the compiled loop (:mod:`adaptive_ies.online.sampled_kernel`) when every
        controller is a :class:`~adaptive_ies.control.mrac.Controller` with a compiled basis and
        the plants' equations are compiled (no Python basis, no ``d(t)``), else the per-step
        Python loop; ``"python"``: the per-step loop (the reference); ``"compiled"``: the
        compiled loop or a ValidationError saying why it cannot run.

    Returns
    -------
    BatchResult
        Metrics against ``x_ref`` at the samples, divergence flags and (optionally) the runs;
        ``u`` is the input held from each sample to the next.
    """
    plants, controllers = list(plants), list(controllers)
    if len(plants) != len(controllers) or not plants:
        raise ValidationError(f"simulate_sampled: give one controller per plant ({len(plants)} plants, {len(controllers)} controllers)")
    if not isinstance(reference, ReferenceTrajectory):
        raise ValidationError(f"reference: expected a ReferenceTrajectory, got {type(reference).__name__}")
    stepper = PlantStepper(plants, max_step)
    b, n, m = len(plants), stepper.n, stepper.m
    t, xref, uref = reference.t, reference.x_ref, reference.u_ref
    kw = stepper.k
    if w is None:
        w = getattr(reference, "w", None)
    if kw:
        if w is None:
            raise ValidationError(f"simulate_sampled: the plants have {kw} measured exogenous inputs; give w= (N, {kw})")
        w = np.asarray(w, dtype=float).reshape(t.size, kw)
        if not np.all(np.isfinite(w)):
            raise ValidationError("w: contains non-finite values; give finite numbers")
    w_at = (lambda k: w[k]) if kw else (lambda k: None)  # noqa: E731
    if xref.shape[1] != n or uref.shape[1] != m:
        raise ValidationError(f"reference has {xref.shape[1]} states and {uref.shape[1]} inputs; the plants have {n} and {m}")
    check_piecewise_period([c for c in controllers if isinstance(c, Controller)], t)
    ctls = [OnlineController(c, faults, x_r0=xm0, supervisor=supervisor) if isinstance(c, Controller)
            else StepControllerLoop(c, t, xref, uref, w) for c in controllers]
    act = actuators
    if act is not None and (not hasattr(act, "kernel_arrays") or np.size(act.lower) != m):
        raise ValidationError(f"actuators: expected an Actuators object with {m} inputs "
                              "(adaptive_ies.models.actuators.Actuators)")
    x = np.tile(xref[0], (b, 1)) if x0 is None else np.broadcast_to(np.asarray(x0, dtype=float), (b, n)).copy()
    if not np.all(np.isfinite(x)):
        raise ValidationError("x0: give finite numbers")
    N = t.size
    noise = _noise(measurement_noise, b, N, n)
    acc = MetricAccumulator(b, n)
    if engine not in ("auto", "compiled", "python"):
        raise ValidationError(f"simulate_sampled: engine must be auto, compiled or python, got {engine!r}")
    fast = engine != "python" and compilable(ctls, stepper)
    if engine == "compiled" and not fast:
        raise ValidationError("simulate_sampled: the compiled loop runs Controller objects with compiled bases on "
                              "plants without a Python basis or d(t); use engine='auto' or 'python'")
    cpu0 = _time.process_time()
    if fast:
        xref_c, uref_c = np.ascontiguousarray(xref, dtype=float), np.ascontiguousarray(uref, dtype=float)
        out = run_compiled(ctls, stepper, np.ascontiguousarray(t, dtype=float), xref_c, uref_c, w if kw else None,
                           x, noise, act, acc, keep_trajectories, divergence_bound)
        diverged, div_time = out["diverged"], out["div_time"]
        if keep_trajectories:
            X, XR, U, TH, LAWS = out["X"], out["XR"], out["U"], out["TH"], out["laws"]
            U_cmd = out["U_cmd"]
    else:
        X, XR, U, TH, LAWS, U_cmd, diverged, div_time = _python_loop(
            ctls, stepper, t, xref, uref, w_at, x, noise, act, acc, keep_trajectories, divergence_bound)
    causes = ["" if not d else (f"plant state left |x| <= {divergence_bound:g} at t = {tt:.6g} s; the sampled loop "
                                "is unstable at this sample period (lower the adaptation gain or sample faster)")
              for d, tt in zip(diverged, div_time)]
    cpu = _time.process_time() - cpu0
    duration = float(t[-1] - t[0])
    metrics = [acc.result(i, cpu / b, duration) for i in range(b)]
    runs = None
    if keep_trajectories:
        runs = [
            SimulationResult(
                t=t, x=X[i], x_r=XR[i], target=np.asarray(xref), u=U[i], theta=TH[i], metrics=metrics[i],
                state_names=plants[i].model.state_names, input_names=plants[i].model.input_names,
                theta_labels=getattr(controllers[i], "labels", ()),
                theta_ideal=getattr(controllers[i], "theta_ideal", None), controller=_name(ctls[i], controllers[i]),
                extra={"faults": ctls[i].faults, "sampled": True, **({"u_cmd": U_cmd[i]} if act is not None else {}),
                       **({"counts": dict(getattr(controllers[i], "counts", {}) or {})}
                          if isinstance(ctls[i], StepControllerLoop) else {}),
                       **({"step_s": np.asarray(controllers[i].step_times, float)}
                          if isinstance(ctls[i], StepControllerLoop) and hasattr(controllers[i], "step_times") else {}),
                       **({"solve_s": np.asarray(controllers[i].solve_times, float)}
                          if isinstance(ctls[i], StepControllerLoop) and hasattr(controllers[i], "solve_times") else {}),
                       **({"supervisor": ctls[i].supervisor.to_dict()}
                          if getattr(ctls[i], "supervisor", None) is not None else {}),
                       **{key: np.array(v) for key, v in LAWS[i].items()}},
            )
            for i in range(b)
        ]
    return BatchResult(metrics, diverged, div_time, causes, runs, cpu)


def _noise(noise: Any, b: int, N: int, n: int) -> np.ndarray | None:
    """``measurement_noise`` checked: None, or an array (N, n) or (b, N, n) of finite numbers."""
    if noise is None:
        return None
    try:
        arr = np.asarray(noise, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError("measurement_noise: expected an array of numbers [state units]") from None
    if arr.shape not in ((N, n), (b, N, n)):
        raise ValidationError(f"measurement_noise: expected shape ({N}, {n}) or ({b}, {N}, {n}) (samples, states; "
                              f"or runs, samples, states), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValidationError("measurement_noise: contains non-finite values; give finite numbers")
    return arr


def _python_loop(ctls: list[Any], stepper: PlantStepper, t: np.ndarray, xref: np.ndarray, uref: np.ndarray,
                 w_at: Any, x: np.ndarray, noise: np.ndarray | None, act: Any, acc: MetricAccumulator, keep: bool,
                 divergence_bound: float) -> tuple[Any, ...]:
    """The per-step loop: each controller called in Python at each sample (the reference, and the
    path for controllers with their own ``step()``). Returns ``X, XR, U, TH, LAWS, U_cmd, diverged,
    div_time`` (the trajectories None without ``keep``, ``U_cmd`` None without actuators)."""
    b, N, n, m = len(ctls), t.size, xref.shape[1], uref.shape[1]
    X = XR = U = TH = LAWS = U_cmd = None
    if act is not None:
        act_lo, act_hi, act_rate, act_tau = act.kernel_arrays()
        u_app = np.zeros((b, m))
        U_cmd = np.empty((b, t.size, m))
    if keep:
        X, XR, U = np.empty((b, N, n)), np.empty((b, N, n)), np.empty((b, N, m))
        TH = [np.empty((N, m, ctl.q)) for ctl in ctls]
        LAWS = [{} for _ in ctls]  # the added laws' states per sample
    diverged = np.zeros(b, dtype=bool)
    div_time = np.full(b, np.nan)
    u = np.zeros((b, m))
    held = None  # the input each plant held over the last interval (for step() controllers)
    for k in range(N):
        tk = float(t[k])
        xr_k, ur_k = xref[k], uref[k]
        xm = x if noise is None else x + (noise[k] if noise.ndim == 2 else noise[:, k])
        for i, ctl in enumerate(ctls):
            if diverged[i]:
                continue
            if isinstance(ctl, StepControllerLoop):
                u[i] = ctl.step(k, xm[i], None if held is None else held[i])
            else:
                # the controller is told what the actuators applied over the interval just ended
                u[i] = ctl.step_list(tk, xm[i], xr_k, ur_k, w=w_at(k), u_applied=None if held is None else held[i])
        if act is not None:
            U_cmd[:, k] = u
            for i in range(b):
                if k == 0:  # the actuator starts where the first command puts it, within its limits
                    clip_jit(u[i].copy(), act_lo, act_hi, u_app[i])
                else:
                    step_jit(u_app[i].copy(), u[i].copy(), act_lo, act_hi, act_rate, act_tau,
                             float(t[k] - t[k - 1]), u_app[i])
            u = u_app.copy()
        held = u.copy()
        acc.add(tk, x - xr_k, u)
        if keep:
            X[:, k], U[:, k] = x, u
            for i, ctl in enumerate(ctls):
                XR[i, k], TH[i][k] = ctl.x_r, ctl.theta
                _record_laws(ctl, LAWS[i])
        if k + 1 < N:
            x_new = stepper.advance(tk, float(t[k + 1]), x, u, w_at(k), w_at(k + 1))
            bad = ~np.all(np.isfinite(x_new) & (np.abs(x_new) <= divergence_bound), axis=1) & ~diverged
            for i in np.flatnonzero(bad):
                diverged[i], div_time[i] = True, float(t[k + 1])
            x = np.where(diverged[:, None], x, x_new)
    return X, XR, U, TH, LAWS, U_cmd, diverged, div_time


def _name(loop: Any, controller: Any) -> str:
    return loop.name if isinstance(loop, StepControllerLoop) else controller.name


def simulate_sampled_one(plant: Plant, controller: Controller, reference: ReferenceTrajectory, **kwargs: Any) -> SimulationResult:
    """:func:`simulate_sampled` for one run; raises if it diverges."""
    res = simulate_sampled([plant], [controller], reference, **kwargs)
    if res.diverged[0]:
        raise SimulationDivergedError(res.causes[0], res.divergence_time[0])
    return res.runs[0]
