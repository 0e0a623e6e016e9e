"""One entry point to simulate plant + reference model + controller over a time grid."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..control.mrac import Controller
from ..exceptions import SimulationDivergedError, ValidationError
from ..laws.base import total
from ..laws.l1 import L1 as L1_DECL
from ..laws.registry import LAWS, law_dims, split
from ..models.data import ReferenceTrajectory
from ..models.plant import Plant
from ..validation import as_time_grid
from .engine import run_loop
from .integrate import SolverOptions
from .loop import build_loop
from .results import BatchResult, SimulationResult
from .signals import as_signal

__all__ = ["check_piecewise_period", "simulate", "simulate_batch", "split_l1_states"]


def _signals(t: Any, reference: ReferenceTrajectory | None, x_ref: Any, u_ref: Any, w: Any, n: int, m: int, k: int):
    if reference is not None:
        if not isinstance(reference, ReferenceTrajectory):
            raise ValidationError(f"reference: expected a ReferenceTrajectory, got {type(reference).__name__}")
        if t is not None or x_ref is not None or u_ref is not None:
            raise ValidationError("give either reference= or t=/x_ref=/u_ref=, not both")
        t, x_ref, u_ref = reference.t, reference.x_ref, reference.u_ref
        if w is None:
            w = getattr(reference, "w", None)
    if t is None:
        raise ValidationError("simulate: give a time grid t [s] or a reference trajectory")
    t = as_time_grid("t", t)
    if k and w is None:
        raise ValidationError(f"the plant has {k} measured exogenous inputs; give their samples w= (N, {k})")
    ws = as_signal("w", w, t, k) if k else None
    return t, as_signal("x_ref", x_ref, t, n), as_signal("u_ref", u_ref, t, m), ws, x_ref is not None


def check_piecewise_period(controllers: Sequence[Controller], t: np.ndarray) -> None:
    """A law that acts at the samples at a fixed period (its declared ``period``, L1's
    piecewise-constant law) needs a time grid of that step."""
    for c in controllers:
        for law in LAWS:
            Ts = law.sample_period(c)
            dt = np.diff(t)
            if Ts is not None and not np.allclose(dt, Ts, rtol=1e-6, atol=0.0):
                raise ValidationError(f"{c.name}: the {law.title} updates at the samples every {Ts:g} s; give a time "
                                      f"grid of step {Ts:g} s (its sample_period), got steps {dt.min():g}..{dt.max():g} s")


def law_outputs(loop: Any, controller: Controller, ex: np.ndarray | None) -> dict[str, np.ndarray]:
    """A run's added-law outputs by name (``SimulationResult.extra``), as each registered law
    declares them (:mod:`adaptive_ies.laws`): the history stack's ``stack_rank``, ``stack_min_sv``
    and ``stack_count`` per sample, the L1 states ``l1_xhat`` (N, n), ``l1_theta`` (N, m, n),
    ``l1_sigma`` (N, m), ``l1_sigma_full`` (N, n) and ``l1_filter`` (N, order m), ..."""
    if ex is None:
        return {}
    out, at, sizes = {}, 0, loop.law_sizes or {}
    for law in LAWS:  # the outputs' columns, in the registry's order, for the laws some run has
        if law.name not in sizes:
            continue
        d = law_dims(law, loop.n, loop.m, loop.basis.size, loop.E.shape[2], sizes[law.name])
        if law.design(controller) is not None:
            out.update(split(law.outputs, ex[:, at:at + total(law.outputs, d)], d, law.output_prefix))
        at += total(law.outputs, d)
    return out


def split_l1_states(e: np.ndarray, n: int, m: int, order: int) -> dict[str, np.ndarray]:
    """The L1 states along the last axis of ``e`` (their declaration, :data:`adaptive_ies.laws.l1.STATES`),
    as copies: ``xhat`` (n), ``theta`` (m, n), ``sigma`` (m), ``sigma_full`` (n), ``filter`` (order m)."""
    return split(L1_DECL.states, e, {"n": n, "m": m, "order": order})


def simulate_batch(
    plants: Sequence[Plant],
    controllers: Sequence[Controller],
    reference: ReferenceTrajectory | None = None,
    *,
    t: Any = None,
    x_ref: Any = None,
    u_ref: Any = None,
    w: Any = None,
    x0: Any = None,
    solver: SolverOptions = SolverOptions(),
    keep_trajectories: bool = True,
    engine: str = "auto",
    actuators: Any = None,
    xm0: Any = None,
) -> BatchResult:
    """Simulate many runs at once (plants and controllers paired, sharing sizes and references).

    Runs that diverge are flagged in the result, not raised; see :func:`simulate` for the
    arguments. Metrics are streamed, so ``keep_trajectories=False`` keeps memory O(batch).
    ``engine`` picks the compiled driver or the same driver interpreted with Python hooks
    (``"auto"``: compiled where it applies; see :mod:`adaptive_ies.simulation.engine`).
    ``actuators`` (:class:`~adaptive_ies.models.actuators.Actuators`) gives the applied input:
    ``u = clip(Theta xi, lower, upper)``, or for an input with a lag ``tau > 0`` a state with
    ``du/dt = clamp((u_cmd - u) / tau, -rate, rate)`` held within the limits (a rate limit needs
    a lag here); the command ``u_cmd`` is then in each run's ``extra["u_cmd"]``.
    """
    plants, controllers = list(plants), list(controllers)
    if not plants:
        raise ValidationError("simulate_batch: give at least one plant")
    n, m, k = plants[0].n_states, plants[0].n_inputs, plants[0].n_exogenous
    t, xs, us, ws, has_ref = _signals(t, reference, x_ref, u_ref, w, n, m, k)
    loop = build_loop(plants, controllers, xs, us, x0, ws, xm0)
    check_piecewise_period(controllers, t)
    limits = None
    if actuators is not None:
        if not hasattr(actuators, "lower") or np.size(actuators.lower) != m:
            raise ValidationError(f"actuators: expected an Actuators object with {m} inputs "
                                  "(adaptive_ies.models.actuators.Actuators)")
        rate, tau = np.asarray(actuators.rate, float), np.asarray(actuators.tau, float)
        if np.any(np.isfinite(rate) & (tau <= 0)):
            bad = [actuators.names[i] if actuators.names else str(i) for i in np.flatnonzero(np.isfinite(rate) & (tau <= 0))]
            raise ValidationError(f"actuators: input(s) {', '.join(bad)} have a rate limit without a lag; in continuous "
                                  "time a rate limit acts through a lag - give tau > 0 (the actuator's time constant), "
                                  "or rate=inf, or use the sampled loop (simulate_sampled), which applies it per sample")
        limits = (np.asarray(actuators.lower, float), np.asarray(actuators.upper, float), rate, tau)
    out = run_loop(loop, t, target_is_ref=has_ref, keep_trajectories=keep_trajectories, solver=solver, engine=engine,
                   limits=limits)
    b = loop.batch
    metrics = out.metrics(float(t[-1] - t[0]))
    runs = None
    if keep_trajectories:
        tr = out.trajectories
        runs = [
            SimulationResult(
                t=t, x=tr["x"][i], x_r=tr["x_r"][i], target=tr["target"][i], u=tr["u"][i], theta=tr["theta"][i],
                metrics=metrics[i], state_names=plants[i].model.state_names,
                input_names=plants[i].model.input_names, theta_labels=controllers[i].labels,
                theta_ideal=controllers[i].theta_ideal, controller=controllers[i].name,
                extra={**({"u_cmd": tr["u_cmd"][i]} if "u_cmd" in tr else {}),
                       **law_outputs(loop, controllers[i], tr["laws"][i] if "laws" in tr else None)},
            )
            for i in range(b)
        ]
    return BatchResult(metrics, out.diverged.copy(), out.divergence_time.copy(), list(out.causes), runs, out.cpu_s)


def simulate(
    plant: Plant,
    controller: Controller,
    reference: ReferenceTrajectory | None = None,
    *,
    t: Any = None,
    x_ref: Any = None,
    u_ref: Any = None,
    w: Any = None,
    x0: Any = None,
    solver: SolverOptions = SolverOptions(),
    engine: str = "auto",
    actuators: Any = None,
    xm0: Any = None,
) -> SimulationResult:
    """Simulate one closed loop over a time grid.

    Parameters
    ----------
    plant : Plant
        The true plant.
    controller : Controller
        From :func:`~adaptive_ies.control.mrac.lqr_controller` or :func:`~adaptive_ies.control.mrac.mrac_controller`.
    reference : ReferenceTrajectory, optional
        Sampled ``t``, ``x_ref`` and ``u_ref`` (e.g. ``Experiment.reference()``).
    t : array_like, optional
        Time grid [s] (instead of ``reference``); the outputs are sampled on it.
    x_ref, u_ref : array_like (N, n) / (N, m), callable or constant, optional
        State reference and feed-forward, or for a directly given reference model, the command
        ``r(t)`` as ``u_ref``. Arrays are interpolated linearly between samples.
    w : array_like (N, k) or callable, optional
        Measured exogenous inputs, when the plant has any (``reference.w`` if the reference
        trajectory carries them).
    x0 : array_like, optional
        Initial plant state; ``x_ref(t0)`` by default.
    solver : SolverOptions
        Integration method and tolerances.
    engine : {"auto", "numba", "python"}
        Compiled driver, or the same driver interpreted (see :mod:`adaptive_ies.simulation.engine`).
    actuators : Actuators, optional
        The inputs' actuators: the plant receives ``clip(Theta xi, lower, upper)``, or through a
        first-order lag with its rate limit (see :func:`simulate_batch`);
        :func:`~adaptive_ies.online.sampled.simulate_sampled` applies them per sample.
    xm0 : array_like, optional
        Initial reference-model state; the plant's ``x0`` by default.

    Returns
    -------
    SimulationResult

    Raises
    ------
    SimulationDivergedError
        If the run diverges or produces non-finite values (message names the time and likely
        cause).
    """
    res = simulate_batch([plant], [controller], reference, t=t, x_ref=x_ref, u_ref=u_ref, w=w, x0=x0, solver=solver,
                         engine=engine, actuators=actuators, xm0=xm0)
    if res.diverged[0]:
        raise SimulationDivergedError(
            f"simulation diverged at t = {res.divergence_time[0]:.6g} s: {res.causes[0]}", res.divergence_time[0]
        )
    return res.runs[0]
