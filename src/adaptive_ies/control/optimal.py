"""The physical limit of tracking: the clairvoyant optimum within the actuators (spec section 8).

The smallest weighted MAE that any controller, causal or not, can reach on a linear plant with
inputs held over each sample (zero-order hold), knowing the plant and the whole reference:

    min  (1/N) sum_{k=0}^{N-1} sum_i |x_k,i - x_ref,k,i| / span_i
    s.t. x_0 = x_ref,0 (or a given x0),
         x_{k+1} = Ad_k x_k + Bd_k u_k + Gamma_k D + g_k,          k = 0 .. N-2,
         lower <= u_k <= upper,
         |u_k - u_{k-1}| <= rate (t_k - t_{k-1}),                  k = 1 .. N-2,

with ``Ad_k``, ``Bd_k``, ``Gamma_k`` the exact zero-order-hold discretisation over the interval
``[t_k, t_{k+1}]`` (:func:`~adaptive_ies.control.discrete.zoh`) and ``g_k`` an optional known
additive increment per interval (the sequential convex programme of a matched nonlinearity freezes
it there: :func:`adaptive_ies.studies.optimal.optimal_bound`). The variables are the inputs and the
errors ``e_k = x_k - x_ref,k`` split into ``e+_k - e-_k`` (both >= 0, so ``|e_k| = e+_k + e-_k`` at
the optimum); the dynamics are written in the errors, the magnitude limits are bounds and the whole
problem is one sparse linear program, solved by scipy's HiGHS (:func:`scipy.optimize.linprog`).
Against the epigraph form (``-p_k <= x_k - x_ref,k <= p_k`` with the states as variables) it has
half the rows and solves about twice as fast on the GHX. ``span_i`` is the reference's range of state ``i``
(``np.ptp``), the weights of ``wmae``; ``N`` counts every sample, the first included (its error is
fixed by ``x0``), as the package's MAE does.

The first input has no rate limit unless ``u_prev`` is given: the sampled loop starts its actuators
where the first command puts them (:func:`~adaptive_ies.online.sampled.simulate_sampled`). The last
sample's input reaches no sample, so it is set equal to the one before it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from ..exceptions import ValidationError
from ..models.actuators import Actuators
from ..models.data import ReferenceTrajectory
from ..models.linear import LinearModel
from ..models.plant import Plant
from ..validation import as_vector
from .discrete import zoh

__all__ = ["TrackingBound", "tracking_bound", "travel_budget", "weighted_mae"]


def weighted_mae(mae: Any, span: Any) -> float:
    """``wmae = sum_i MAE_i / span_i`` (spec section 8) [dimensionless].

    Parameters
    ----------
    mae : array_like (n,)
        Mean absolute error per state [state units].
    span : array_like (n,)
        The reference's range per state [state units], > 0.

    Raises
    ------
    ValidationError
        Sizes that differ, a span that is not positive and finite, or a non-finite MAE.
    """
    mae = np.asarray(mae, float).reshape(-1)
    span = np.asarray(span, float).reshape(-1)
    if mae.shape != span.shape:
        raise ValidationError(f"weighted_mae: {mae.size} MAE values for {span.size} spans; give one per state")
    if not np.all(np.isfinite(span) & (span > 0)):
        raise ValidationError(f"weighted_mae: every span must be finite and > 0, got {span.tolist()} (a state whose "
                              "reference does not move has no range to weigh its error by)")
    if not np.all(np.isfinite(mae)):
        raise ValidationError(f"weighted_mae: the MAE must be finite, got {mae.tolist()}")
    return float(np.sum(mae / span))


@dataclass(frozen=True, eq=False)
class TrackingBound:
    """The solution of :func:`tracking_bound`.

    Attributes
    ----------
    wmae : float
        The optimum's weighted MAE [dimensionless].
    mae : ndarray (n,)
        Its mean absolute error per state [state units].
    span : ndarray (n,)
        The weights' spans [state units].
    t : ndarray (N,)
        Sample times [s].
    x : ndarray (N, n)
        The optimal trajectory at the samples (by the discrete model).
    u : ndarray (N, m)
        The optimal inputs, held from each sample to the next [input units].
    status : str
        HiGHS's message.
    iterations : int
        Simplex or interior-point iterations.
    solve_s : float
        Wall time of the solve [s].
    n_variables, n_constraints : int
        Size of the linear program.
    """

    wmae: float
    mae: np.ndarray
    span: np.ndarray
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    status: str
    iterations: int
    solve_s: float
    n_variables: int
    n_constraints: int


def _linear_model(plant: Plant | LinearModel) -> LinearModel:
    if isinstance(plant, LinearModel):
        model = plant
    elif isinstance(plant, Plant):
        if plant.has_nonlinearity:
            raise ValidationError("tracking_bound: the plant has a matched nonlinearity, so the bound is not a linear "
                                  "program; use adaptive_ies.studies.optimal.optimal_bound (sequential convex "
                                  "programming) or give its linear part with disturbance=")
        if plant.disturbance is not None:
            raise ValidationError("tracking_bound: the plant has a disturbance d(t); give its effect per interval "
                                  "with disturbance= and the plant's linear part, or use "
                                  "adaptive_ies.studies.optimal.optimal_bound")
        model = plant.model
    else:
        raise ValidationError(f"tracking_bound: expected a Plant or a LinearModel, got {type(plant).__name__}")
    if model.n_exogenous:
        raise ValidationError(f"tracking_bound: the model has {model.n_exogenous} measured exogenous inputs; the bound "
                              "is written for models without them")
    return model


def travel_budget(travel: Any, m: int) -> np.ndarray:
    """``travel`` as ``m`` budgets [input units], each ``>= 0`` or ``inf`` (none); ValidationError otherwise."""
    try:
        raw = np.array(travel, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValidationError(f"travel: give {m} numbers >= 0 (inf: none), got {travel!r}") from None
    budget = as_vector("travel", np.where(np.isposinf(raw), 0.0, raw), m)  # the size and NaN checks
    budget[np.isposinf(raw)] = np.inf
    if np.any(budget < 0):
        raise ValidationError(f"travel: must be >= 0 per input (inf: none), got {budget.tolist()}")
    return budget


def _travel_rows(budget: np.ndarray, u_prev: Any, K: int, m: int, nx: int, A_eq: Any, A_ub: Any, b_ub: Any,
                 cost: np.ndarray, bounds: np.ndarray) -> tuple[Any, Any, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`tracking_bound`'s programme with a travel budget: moves ``s >= |u_k - u_{k-1}|`` appended
    to the variables and ``sum_k s_kj <= budget_j`` per input with a finite budget."""
    nu = K * m
    # rows u_k - u_{k-1}; the first (u_0 alone) is the move from u_prev, none without it
    diff = sp.kron(sp.eye(K) - sp.eye(K, k=-1), sp.eye(m), format="csr")[(m if u_prev is None else 0):]
    ns = diff.shape[0]
    shift = np.zeros(ns)
    if u_prev is not None:
        shift[:m] = as_vector("u_prev", u_prev, m)
    nvar = cost.size
    zx = sp.csr_matrix((ns, nvar - nu))
    Is = sp.eye(ns, format="csr")
    rows = [sp.hstack([diff, zx, -Is]), sp.hstack([-diff, zx, -Is])]
    rhs = [shift, -shift]
    finite = np.isfinite(budget)
    if np.any(finite):
        per_input = sp.kron(sp.csr_matrix(np.ones((1, ns // m))), sp.eye(m, format="csr"), format="csr")[finite]
        rows.append(sp.hstack([sp.csr_matrix((int(finite.sum()), nvar)), per_input]))
        rhs.append(budget[finite])
    old = [] if A_ub is None else [sp.hstack([A_ub, sp.csr_matrix((A_ub.shape[0], ns))])]
    A_ub = sp.vstack([*old, *rows], format="csc")
    b_ub = np.concatenate([*([] if b_ub is None else [b_ub]), *rhs])
    A_eq = sp.hstack([A_eq, sp.csr_matrix((A_eq.shape[0], ns))], format="csc")
    cost = np.r_[cost, np.zeros(ns)]
    bounds = np.vstack([bounds, np.column_stack([np.zeros(ns), np.full(ns, np.inf)])])
    return A_eq, A_ub, b_ub, cost, bounds


def tracking_bound(
    plant: Plant | LinearModel,
    reference: ReferenceTrajectory,
    actuators: Actuators,
    *,
    x0: Any = None,
    u_prev: Any = None,
    disturbance: Any = None,
    span: Any = None,
    travel: Any = None,
    method: str = "highs",
) -> TrackingBound:
    """The lowest ``wmae`` reachable on ``plant`` within ``actuators``, knowing everything in advance.

    Parameters
    ----------
    plant : Plant or LinearModel
        A linear plant (``plant.model`` of a :class:`~adaptive_ies.models.plant.Plant` without a
        matched nonlinearity, or a bare model).
    reference : ReferenceTrajectory
        The sample times [s] and ``x_ref`` at them (its ``u_ref`` is not used).
    actuators : Actuators
        Magnitude and rate limits; a lag (``tau > 0``) is refused.
    x0 : array_like (n,), optional
        Initial state [state units]; ``x_ref`` at the first sample if omitted (as the loops).
    u_prev : array_like (m,), optional
        The input held before the first sample: the first input is then rate-limited from it.
    disturbance : array_like (N - 1, n), optional
        Known additive increments ``g_k`` of the state over each interval [state units].
    span : array_like (n,), optional
        The weights' spans; the reference's range per state if omitted.
    travel : array_like (m,), optional
        A budget on each input's travel, ``sum_k |u_k - u_{k-1}| <= travel_j`` [input units] (from
        ``u_prev`` when given; ``inf``: none): the bound of a controller that may move each input
        only so far over the run.
    method : {"highs", "highs-ds", "highs-ipm"}
        :func:`scipy.optimize.linprog`'s method.

    Returns
    -------
    TrackingBound

    Raises
    ------
    ValidationError
        Sizes that differ, a lagged actuator, a reference with fewer than two samples, a state
        whose reference does not move (no span), or a linear program HiGHS cannot solve.
    """
    model = _linear_model(plant)
    if not isinstance(reference, ReferenceTrajectory):
        raise ValidationError(f"tracking_bound: reference must be a ReferenceTrajectory, got {type(reference).__name__}")
    if not isinstance(actuators, Actuators):
        raise ValidationError(f"tracking_bound: actuators must be an Actuators object, got {type(actuators).__name__}")
    n, m = model.n_states, model.n_inputs
    lo, hi, rate, tau = (np.asarray(a, float) for a in actuators.kernel_arrays())
    if lo.size != m:
        raise ValidationError(f"tracking_bound: the actuators have {lo.size} inputs, the model {m}")
    if np.any(tau > 0):
        raise ValidationError("tracking_bound: actuators with a lag (tau > 0) are not supported: the bound holds each "
                              "input over its sample; give tau = 0")
    t, xr = np.asarray(reference.t, float), np.asarray(reference.x_ref, float)
    N = t.size
    if N < 2 or xr.shape != (N, n):
        raise ValidationError(f"tracking_bound: need a reference of at least 2 samples with {n} states, got {xr.shape}")
    span = np.ptp(xr, axis=0) if span is None else as_vector("span", span, n)
    weighted_mae(np.zeros(n), span)  # validates the spans
    x_start = xr[0].copy() if x0 is None else as_vector("x0", x0, n)
    K = N - 1  # intervals: u_0..u_{K-1} reach x_1..x_K
    g = np.zeros((K, n)) if disturbance is None else np.asarray(disturbance, float)
    if g.shape != (K, n) or not np.all(np.isfinite(g)):
        raise ValidationError(f"tracking_bound: disturbance must be finite with shape ({K}, {n}), got {g.shape}")
    dts = np.diff(t)
    if np.any(dts <= 0):
        raise ValidationError("tracking_bound: the reference's sample times must increase strictly")
    # exact ZOH per interval (one discretisation per distinct interval length)
    cache: dict[float, Any] = {}
    Ads, Bds, cs = [], [], []
    for dt in dts:
        key = round(float(dt), 12)
        z = cache.get(key)
        if z is None:
            z = cache[key] = zoh(model, float(dt))
        Ads.append(z.Ad)
        Bds.append(z.Bd)
        cs.append(z.Gamma @ model.D)
    nu, nx = K * m, K * n
    # variables: [u_0..u_{K-1}, e+_1..e+_K, e-_1..e-_K], e_k = x_k - x_ref,k = e+_k - e-_k, e+, e- >= 0;
    # the dynamics in the errors: e_{k+1} - Ad_k e_k - Bd_k u_k = Gamma_k D + g_k + Ad_k x_ref,k - x_ref,k+1
    E = sp.eye(nx, format="csr")
    if K > 1:  # -Ad_k on the block below the diagonal
        sub = sp.block_diag([sp.csr_matrix(a) for a in Ads[1:]], format="csr")
        E = E - sp.bmat([[sp.csr_matrix((n, nx - n)), None], [sub, sp.csr_matrix((nx - n, n))]], format="csr")
    Eu = -sp.block_diag([sp.csr_matrix(b) for b in Bds], format="csr")
    A_eq = sp.hstack([Eu, E, -E], format="csc")
    Ad_stack = np.asarray(Ads)
    b_eq = (np.asarray(cs) + g + np.einsum("kij,kj->ki", Ad_stack, xr[:-1]) - xr[1:]).ravel()
    e0 = x_start - xr[0]
    b_eq[:n] += Ads[0] @ e0
    A_ub, b_ub = None, None
    finite = np.isfinite(rate)
    if np.any(finite):
        diff = sp.kron(sp.eye(K) - sp.eye(K, k=-1), sp.eye(m), format="csr")
        step = (rate[None, :] * np.r_[dts[0], dts[:-1]][:, None]).ravel()  # u_k - u_{k-1} over [t_{k-1}, t_k]
        keep = np.tile(finite, K)
        shift = np.zeros(nu)  # the first row is u_0 alone: |u_0 - u_prev| <= step
        if u_prev is None:
            keep[:m] = False
        else:
            shift[:m] = as_vector("u_prev", u_prev, m)
        D = diff[keep]
        zD = sp.csr_matrix((D.shape[0], 2 * nx))
        A_ub = sp.vstack([sp.hstack([D, zD]), sp.hstack([-D, zD])], format="csc")
        b_ub = np.concatenate([step[keep] + shift[keep], step[keep] - shift[keep]])
    w = np.tile(1.0 / span, K) / N
    cost = np.r_[np.zeros(nu), w, w]
    bounds = np.vstack([np.column_stack([np.tile(lo, K), np.tile(hi, K)]),
                        np.column_stack([np.zeros(2 * nx), np.full(2 * nx, np.inf)])])
    if travel is not None:
        A_eq, A_ub, b_ub, cost, bounds = _travel_rows(travel_budget(travel, m), u_prev, K, m, nx, A_eq, A_ub, b_ub,
                                                      cost, bounds)
    if method not in ("highs", "highs-ds", "highs-ipm"):
        raise ValidationError(f"tracking_bound: method must be 'highs', 'highs-ds' or 'highs-ipm', got {method!r}")
    start = time.perf_counter()
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method=method)
    elapsed = time.perf_counter() - start
    if res.status != 0 or res.x is None:
        raise ValidationError(f"tracking_bound: HiGHS found no optimum ({res.message}); are the limits consistent "
                              "with the initial input (u_prev)?")
    u = np.vstack([res.x[:nu].reshape(K, m), res.x[nu - m:nu][None, :]])
    e = (res.x[nu:nu + nx] - res.x[nu + nx:nu + 2 * nx]).reshape(K, n)
    x = np.vstack([x_start[None, :], xr[1:] + e])
    mae = np.mean(np.abs(x - xr), axis=0)
    return TrackingBound(wmae=weighted_mae(mae, span), mae=mae, span=span, t=t, x=x, u=u, status=str(res.message),
                         iterations=int(getattr(res, "nit", 0) or 0), solve_s=elapsed,
                         n_variables=int(cost.size),
                         n_constraints=int(A_eq.shape[0] + (0 if A_ub is None else A_ub.shape[0])))
