"""Constrained one-step-ahead adaptive control (Goodwin & Sin), with the actuators in the input choice.

The plant is sampled at ``Ts`` with the input held (zero-order hold,
:func:`~adaptive_ies.control.discrete.zoh`) and predicted one sample ahead as the nominal model with
a matched uncertainty in input units,

    x_{k+1} = Ad x_k + Bd (u_k + sigma_k) + Gamma (D + E w_k),      sigma_k = diag(us) Theta xi_k,

``xi = [x / xs, u / us, sin(x), phi(x), 1]`` (the blocks chosen by :attr:`OneStepSettings.regressors`;
``xs`` the state scale, ``us`` the inputs' ranges; ``sin(x)`` of every state is computed in the compiled
step, ``phi`` any other basis in Python). At each sample the controller picks the input
that minimises the span-weighted absolute one-step prediction error within the actuators,

    min_u  sum_i |x^pred_{k+1,i}(u) - r_{k+1,i}| / span_i  +  eps sum_j |u_j - u_{k-1,j}| / us_j
    s.t.   max(lower, u_{k-1} - rate Ts) <= u <= min(upper, u_{k-1} + rate Ts),

the one-sample horizon of the clairvoyant bound's cost (spec section 8): Goodwin & Sin's
one-step-ahead control (*Adaptive Filtering, Prediction and Control*, 1984, ch. 5-6) with the
input constraint in the choice rather than a clip after it. ``eps`` (:attr:`~OneStepSettings.smoothing`)
is a tie-break far below the error's slopes: among inputs of equal error it takes the one that moves least.

**The linear programme in closed form (two inputs).** The cost is convex and piecewise linear in
``u``; on the box its minimum lies at a vertex of the arrangement of its kink lines
(``x^pred_i(u) = r_i`` for each state, ``u_j = u_{k-1,j}`` for the tie-break) restricted to the box:
a box corner, a kink line's crossing of a box edge, or two kink lines' crossing inside the box.
:func:`lp2_box` evaluates every such point (at most ``4 + 4 L + L (L - 1) / 2`` for ``L`` lines) and
keeps the best, so the solution is exact, not iterated; zero rows, parallel or coincident lines and a
box collapsed to a segment or a point need no special case (a line without a crossing contributes no
point; the corners stay). Where the error's slopes exceed the tie-break's in every direction (two
states, no dead band: the study's programme) the cost has one unconstrained minimiser, the two
states' crossing; inside the box it is the answer, and outside it the minimum lies on the box's
boundary, so only the corners and the edges' crossings are tried. Other input counts solve the same
programme with HiGHS (:func:`scipy.optimize.linprog`).

**Adaptation (``adapt = True``).** ``Theta`` (m, q) is estimated by recursive least squares from
the nominal model's one-step error in scaled input units,
``y_k = diag(us)^-1 Bd^+ (x_{k+1} - Ad x_k - Bd u_k - Gamma (D + E w_k)) = Theta xi_k`` (``u_k`` the
*applied* input, so the actuators' shortfall is not learned as plant), with exponential forgetting
``lambda`` and the covariance's trace bounded by :attr:`~OneStepSettings.max_covariance`. Why least
squares and not the projection (normalised gradient) algorithm of Goodwin & Sin's section 6.2: the
regressor's blocks differ by orders of magnitude in excitation (the bias and the slowly moving
states against the inputs), which a scalar gain adapts along at one rate; least squares equalises
them through ``P``, and with ``lambda = 1`` (the study's constant uncertainty) ``P`` only decreases,
so the estimate is the regularised least-squares fit of every sample so far (no windup). With
``lambda < 1`` an unexcited direction's covariance grows as ``lambda^-k``: the trace bound stops
it (Goodwin & Sin's section 3.7 covariance modifications), so forgetting stays safe in the long
quiet stretches of a plant's operation. The prediction model uses the estimate once it has
:attr:`~OneStepSettings.min_samples` samples.

**Projection.** The learned input gain ``Bd' = Bd diag(us) Lambda diag(us)^-1`` with
``Lambda = I + Theta_u`` is kept invertible and sign-correct by keeping ``Lambda`` strictly row
diagonally dominant with a positive diagonal, ``Lambda_jj - sum_{i != j} |Lambda_ji| >= delta``
(:attr:`~OneStepSettings.dominance`): by Gershgorin's theorem every eigenvalue of ``Lambda`` then
has a real part of at least ``delta``, so no input direction is learned as doing nothing or the
opposite of the nominal model. The set is a convex polytope (``2^(m-1)`` half-spaces per row), it
contains the GHX's true gains over the whole study (``mu`` up to 2: margins 0.26 and 0.81), and each
row of ``Theta`` is projected onto it in the metric ``P^-1`` of the least-squares criterion, the
projection that keeps least squares' convergence properties (Goodwin & Sin, section 3.7); the small
quadratic programme is solved exactly by trying every active set (:func:`project_dominant`).

**Frequency-selective rejection (``rejection_window = H > 0``).** A deadbeat one-step law cancels
the learned matched term ``sigma`` whole, so the input moves with it sample by sample. Where the term
changes faster than it moves the state (the GHX's ``sin(Q)`` of a heat rate in kW, whose phase turns
by a radian per kW while the reference ramps), its fast part costs travel and buys almost no
tracking: the clairvoyant optimum with a travel budget leaves it alone. So the ``sin`` block's part of
the prediction splits into its mean along the next ``H`` samples of the reference,
``sigma_bar = diag(us) Theta_sin mean_j sin(r_{k+j})``, which the input cancels, and the rest
``d_k = diag(us) Theta_sin (sin(x_k) - mean_j sin(r_{k+j}))``, which it lets through: the target
becomes ``r_{k+1} + delta_{k+1}`` with the planned deviation
``delta_{k+1} = lambda_d (Ad delta_k + Bd d_k)`` (what ``d`` does to the nominal model's state,
decaying by ``lambda_d`` per sample so that it stays bounded). On an exact model the input is then
the reference's input less ``sigma_bar`` and the state leaves the reference by ``delta``: ``H`` sets
which part of the term is cancelled (its moving mean over ``H`` samples), ``lambda_d`` how far the
state may drift for what is not.

**The window's phase (``rejection_lag = l``).** The mean may reach ``l`` samples into the past,
``sigma_bar = diag(us) Theta_sin mean_{j=0..H-1} sin(r_{k+j-l})`` (the reference before the first
sample taken as the first). With ``l = 0`` the window lies wholly ahead, so the mean estimates the
term ``(H - 1) / 2`` samples late: at a period ``T`` its phase is ``pi (H - 1) / T`` wrong, and for
the slow components that are cancelled (``T`` of a few ``H``) that error is of order one, so part
of what is cancelled is not there and becomes deviation to correct. With ``l = (H - 1) / 2`` (or
``H // 2``) the window is centred on the present: a zero-phase moving mean, whose only error is its
amplitude response (the boxcar's ``sin(pi H / T) / (H sin(pi / T))``). The preview read falls to
``H - l`` samples.

**Travel budget (``travel_budget = c > 0``).** Each input's moves are bounded by a token bucket whose
credit ``b_j`` [input units] grows with the travel the reference itself asks of that input through
the nominal model, ``u_ff,k = Bd^+ (r_{k+1} - Ad r_k - c)`` (causal: one sample of preview):

    b_j,k = min(b_j,k-1 - |u_j,k-1 - u_j,k-2|, beta_j) + c |u_ff,j,k - u_ff,j,k-1|,    b_j,0 = beta_j,

``beta_j`` = :attr:`~OneStepSettings.budget_size` times the input's range (the saved credit is
capped; one sample's accrual is not, so a step of the reference's input can be followed at once),
and the programme's rate limit becomes ``min(rate_j Ts, b_j,k)``, the box :func:`lp2_box` already
solves. So by construction, after every sample ``K``,

    sum_{k<=K} |u_j,k - u_j,k-1| <= beta_j + c sum_{k<=K} |u_ff,j,k - u_ff,j,k-1|

(each move is at most the credit it leaves; summing, the cap only removes credit). On the study's
``feasible`` reference ``u_ff`` travels 0.93 / 0.91 of ``lqr_nominal``'s travel (valve / pump), so
``c = 3`` with ``beta`` 0.05 of the ranges bounds the travel by 2.84 / 2.75 of ``lqr_nominal``'s.
The bound holds whatever the law does; what it costs does not: the one-step programme spends credit
as it comes (it has no notion of the credit's future value), so once the bucket runs dry the
input waits for the reference to move while the other input and the error take up the slack. On
the GHX the valve's reference input moves in two steps, and where the plant's gain is not the
nominal one (``mu != 1``) the valve must first travel to another operating point: the bucket binds
early and tracking is lost (``benchmarks/bench_deploy_budget.py``). It is a hard wear limit, not a
way to track with less travel.

The step is one compiled call (:func:`_step_kernel`) over packed arrays: no solver, a few
microseconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._lazy import njit
from ..exceptions import ValidationError
from ..models.actuators import Actuators
from ..models.basis import Basis
from ..models.linear import LinearModel
from ..validation import as_count, as_instance, as_scalar, as_step_time, as_vector, settings_table
from .discrete import zoh

__all__ = ["ONE_STEP_BLOCKS", "ONE_STEP_KEYS", "OneStepController", "OneStepSettings", "lp2_box", "lp_box_linprog",
           "one_step_settings", "project_dominant", "reference_move_scale", "rls_update"]

#: The blocks the regressor may hold, in their order in ``xi``.
ONE_STEP_BLOCKS = ("x", "u", "sin", "basis", "bias")


@dataclass(frozen=True)
class OneStepSettings:
    """Design of :class:`OneStepController`.

    Parameters
    ----------
    sample_time : float
        ``Ts`` [s] of the prediction and of the rate limits (1 s for TEDS).
    adapt : bool
        Learn the matched uncertainty (False: the nominal model, no estimate).
    regressors : tuple of str
        Blocks of ``xi`` (:data:`ONE_STEP_BLOCKS`), in the order given: ``x`` and ``u`` learn the model's
        state and input matrices in the matched directions, ``sin`` a matched ``sin`` of every state
        (the study's nonlinearity), ``basis`` the controller's basis, ``bias`` a constant. ``u`` is
        required when adapting (it carries the input gain that the projection keeps sign-correct).
    forgetting : float
        ``lambda`` in (0, 1] (1: none forgotten).
    initial_covariance : float
        ``P_0 = p_0 I`` (> 0) on the scaled regressor: the prior's weight ``1 / p_0`` per entry of
        ``Theta``, towards the nominal model (``Theta = 0``).
    max_covariance : float
        Bound on ``trace(P) / q`` (>= ``initial_covariance``): beyond it ``P`` is scaled down.
    min_samples : int
        Samples before the learned model replaces the nominal one (>= 1).
    dominance : float
        ``delta`` in (0, 1): the row diagonal dominance margin of the learned input gain ``Lambda``.
    smoothing : float
        ``eps >= 0``: the tie-break weight on ``|u - u_prev| / us`` (far below the error's slopes; ``us``
        the input's range, or the controller's ``move_scale``).
    error_pole : float
        ``alpha`` in [0, 1): the one-step target is ``r_{k+1} + alpha (x_k - r_k)``, so the predicted
        error decays as ``alpha^k`` instead of in one sample (0: deadbeat). With a rejection window the
        error is the unplanned one, ``x_k - r_k - delta_k`` (the planned deviation is not an error to
        correct), and the target ``r_{k+1} + delta_{k+1} + alpha (x_k - r_k - delta_k)``. A pole near 1
        passes less of the measurement's noise to the input.
    dead_band : float
        ``beta`` in [0, 1): a predicted error within ``+-beta span_i`` costs nothing, so the input
        does not chase errors smaller than that (the cost is ``max(|e_i| - beta span_i, 0) / span_i``;
        0: none). Trades up to about ``n beta`` of ``wmae`` for travel where an unpredicted fast
        disturbance would make the input chase it.
    rejection_window : int
        ``H >= 0`` [samples]: cancel only the slow part of the learned ``sin`` term (module docstring,
        "Frequency-selective rejection"): its mean along the next ``H`` samples of the reference (the
        controller then takes ``H`` samples of preview), the rest left to move the state along a
        planned deviation. 0: cancel all of it (one sample of preview). Needs the ``sin`` block.
    deviation_leak : float
        ``lambda_d`` in [0, 1): the planned deviation's decay per sample (0: none planned, the
        deadbeat law's full cancellation).
    rejection_lag : int
        ``l`` in [0, H) [samples]: how many of the rejection window's samples lie in the past. The
        cancelled mean is of ``sin(r_{k-l}) .. sin(r_{k+H-1-l})`` (the past from the reference the
        controller was given): 0 is a window of preview only, centred ``(H - 1) / 2`` samples ahead;
        ``H // 2`` centres it on the present, a zero-phase moving mean (module docstring). The preview
        read is ``H - l`` samples.
    travel_budget : float
        ``c >= 0`` [-]: each input's travel (``sum_k |u_k - u_{k-1}|``) is held within ``c`` times the
        travel of the nominal model's inverse of the reference, plus the bucket (module docstring,
        "Travel budget"): a token bucket per input whose credit grows by ``c |u_ff,k - u_ff,k-1|``
        each sample and bounds the move. 0: no budget.
    budget_size : float
        ``b > 0`` [share of each input's range]: the bucket's capacity and its initial credit,
        ``b (upper - lower)`` [input units] (or ``b`` times the input scale where the range is not
        finite). Bounds how far the travel may run ahead of the reference's.
    """

    sample_time: float = 1.0
    adapt: bool = True
    regressors: tuple[str, ...] = ("x", "u", "bias")
    forgetting: float = 1.0
    initial_covariance: float = 100.0
    max_covariance: float = 1e4
    min_samples: int = 5
    dominance: float = 0.1
    smoothing: float = 1e-6
    error_pole: float = 0.0
    dead_band: float = 0.0
    rejection_window: int = 0
    deviation_leak: float = 0.9
    rejection_lag: int = 0
    travel_budget: float = 0.0
    budget_size: float = 0.05


#: The keys of a ``[one_step]`` table and the kind each takes (:func:`one_step_settings`).
ONE_STEP_KEYS = {"sample_time": "number", "adapt": "bool", "regressors": "list[str]", "forgetting": "number",
                 "initial_covariance": "number", "max_covariance": "number", "min_samples": "int",
                 "dominance": "number", "smoothing": "number", "error_pole": "number",
                 "dead_band": "number", "rejection_window": "int", "deviation_leak": "number",
                 "rejection_lag": "int", "travel_budget": "number", "budget_size": "number"}


def _check_settings(s: OneStepSettings, path: str = "OneStepSettings") -> None:
    as_scalar(f"{path}.sample_time", s.sample_time, minimum=0.0, strict=True)
    regs = tuple(s.regressors) if isinstance(s.regressors, (list, tuple)) else None
    if not regs or any(r not in ONE_STEP_BLOCKS for r in regs) or len(set(regs)) != len(regs):
        raise ValidationError(f"{path}.regressors: give one or more distinct blocks of {', '.join(ONE_STEP_BLOCKS)}, "
                              f"got {s.regressors!r}")
    if s.adapt and "u" not in regs:
        raise ValidationError(f"{path}.regressors: adapting needs the 'u' block (the learned input gain), got {regs}")
    lam = as_scalar(f"{path}.forgetting", s.forgetting, minimum=0.0, strict=True)
    if lam > 1:
        raise ValidationError(f"{path}.forgetting: must lie in (0, 1], got {lam:g}")
    p0 = as_scalar(f"{path}.initial_covariance", s.initial_covariance, minimum=0.0, strict=True)
    pm = as_scalar(f"{path}.max_covariance", s.max_covariance, minimum=0.0, strict=True)
    if pm < p0:
        raise ValidationError(f"{path}.max_covariance: must be >= initial_covariance ({p0:g}), got {pm:g}")
    as_count(f"{path}.min_samples", s.min_samples, minimum=1)
    d = as_scalar(f"{path}.dominance", s.dominance, minimum=0.0, strict=True)
    if d >= 1:
        raise ValidationError(f"{path}.dominance: must lie in (0, 1) (the nominal gain's margin is 1), got {d:g}")
    as_scalar(f"{path}.smoothing", s.smoothing, minimum=0.0)
    a = as_scalar(f"{path}.error_pole", s.error_pole, minimum=0.0)
    if a >= 1:
        raise ValidationError(f"{path}.error_pole: must lie in [0, 1), got {a:g}")
    beta = as_scalar(f"{path}.dead_band", s.dead_band, minimum=0.0)
    if beta >= 1:
        raise ValidationError(f"{path}.dead_band: must lie in [0, 1) (a share of each state's span), got {beta:g}")
    H = as_count(f"{path}.rejection_window", s.rejection_window)
    if H and not (s.adapt and "sin" in regs):
        raise ValidationError(f"{path}.rejection_window: filters the learned 'sin' term; it needs adapt = true and the "
                              f"'sin' block in regressors, got adapt = {s.adapt}, regressors = {list(regs)}")
    lam = as_scalar(f"{path}.deviation_leak", s.deviation_leak, minimum=0.0)
    if lam >= 1:
        raise ValidationError(f"{path}.deviation_leak: must lie in [0, 1), got {lam:g}")
    lag = as_count(f"{path}.rejection_lag", s.rejection_lag)
    if lag and lag >= H:
        raise ValidationError(f"{path}.rejection_lag: must be below rejection_window ({H}): the window needs a sample "
                              f"of preview, got {lag}")
    as_scalar(f"{path}.travel_budget", s.travel_budget, minimum=0.0)
    as_scalar(f"{path}.budget_size", s.budget_size, minimum=0.0, strict=True)


def one_step_settings(table: dict[str, Any] | None = None, path: str = "one_step") -> OneStepSettings:
    """:class:`OneStepSettings` from a mapping (a scenario's ``[one_step]`` table), every key checked.

    Raises
    ------
    ValidationError
        An unknown key (the message lists the allowed ones), a value of the wrong kind, or out of range.
    """
    table = settings_table(path, table, ONE_STEP_KEYS, {"list[str]": f"a list of {', '.join(ONE_STEP_BLOCKS)}"})
    s = OneStepSettings(**table)
    _check_settings(s, path)
    return s


def reference_move_scale(u_ref: Any, actuators: Actuators) -> np.ndarray:
    """A ``move_scale`` for :class:`OneStepController` from a reference input: each input's travel
    along it, ``sum_k |u_ref,k+1 - u_ref,k|`` [input units], at least 1 % of the input's range (an
    input the reference does not move is not frozen by the tie-break).

    Raises
    ------
    ValidationError
        ``u_ref`` is not a finite (N, m) array for the actuators' m inputs, or an input neither moves
        along it nor has a finite range.
    """
    from ..validation import as_matrix

    u = as_matrix("u_ref", u_ref, (None, actuators.n_inputs))  # refuses non-finite entries
    width = np.asarray(actuators.upper, float) - np.asarray(actuators.lower, float)
    travel = np.abs(np.diff(u, axis=0)).sum(axis=0)  # actuator_metrics.travel; control may not import simulation
    scale = np.maximum(travel, np.where(np.isfinite(width), 0.01 * width, 0.0))
    if np.any(scale <= 0):
        raise ValidationError(f"reference_move_scale: input {int(np.argmin(scale))} does not move along the reference "
                              "and has no finite range; give move_scale yourself")
    return scale


# ---------------------------------------------------------------------------------------------- kernels
@njit(cache=True, inline="always")
def _lp_cost(G, h, w, band, up, eps, u0, u1):
    f = 0.0
    for i in range(G.shape[0]):
        f += w[i] * max(abs(G[i, 0] * u0 + G[i, 1] * u1 - h[i]) - band[i], 0.0)
    return f + eps[0] * abs(u0 - up[0]) + eps[1] * abs(u1 - up[1])


@njit(cache=True)
def lp2_box(G, h, w, band, up, eps, lo, hi, out):
    """Exact minimiser of ``sum_i w_i max(|G_i u - h_i| - band_i, 0) + sum_j eps_j |u_j - up_j|`` over
    ``lo <= u <= hi`` (2 inputs).

    Parameters
    ----------
    G : ndarray (n, 2)
        The prediction's input matrix [state units per input unit].
    h : ndarray (n,)
        The target less the prediction's input-free part [state units].
    w : ndarray (n,)
        Weights (>= 0) [1 / state units].
    band : ndarray (n,)
        Dead bands (>= 0) [state units]: a predicted error within ``+-band_i`` costs nothing.
    up, eps : ndarray (2,)
        The tie-break's centre [input units] and weights (>= 0) [1 / input units].
    lo, hi : ndarray (2,)
        The box, finite, ``lo <= hi``.
    out : ndarray (2,)
        Receives the minimiser.

    Returns
    -------
    float
        The minimum.

    Notes
    -----
    Every vertex of the arrangement of the kink lines within the box is evaluated (module
    docstring); among equal costs the first found wins (corners, then edges, then crossings).
    """
    L = 2 * G.shape[0] + 2
    return _lp2(G, h, w, band, up, eps, lo, hi, out, np.empty((L, 2)), np.empty(L))


@njit(cache=True, inline="always")
def _error_dominates(G, w, band, eps):
    """Whether the cost has one unconstrained minimiser, the crossing of the two states' kink lines
    (two states, neither with a dead band): true when, along every direction ``d``, the error's
    slope ``sum_i w_i |G_i d|`` exceeds the tie-break's ``sum_j eps_j |d_j|``, by a relative 1e-6.

    Both slopes are linear in ``d`` between the rays where one of them kinks (the axes, and each
    row's null direction ``(-G_i1, G_i0)``), so checking those four rays checks every direction. A
    pair of rows too near parallel for the crossing to be computed (:func:`_lp2`'s test, with
    margin) does not qualify.
    """
    if G.shape[0] != 2 or band[0] != 0.0 or band[1] != 0.0 or not (w[0] > 0.0 and w[1] > 0.0):
        return False
    g00, g01, g10, g11 = G[0, 0], G[0, 1], G[1, 0], G[1, 1]
    det = g00 * g11 - g01 * g10
    if not abs(det) > 1e-12 * (abs(g00) + abs(g01)) * (abs(g10) + abs(g11)):
        return False
    for r in range(4):
        if r == 0:
            d0, d1 = 1.0, 0.0
        elif r == 1:
            d0, d1 = 0.0, 1.0
        elif r == 2:
            d0, d1 = -g01, g00
        else:
            d0, d1 = -g11, g10
        slope = w[0] * abs(g00 * d0 + g01 * d1) + w[1] * abs(g10 * d0 + g11 * d1)
        if not slope > (1.0 + 1e-6) * (eps[0] * abs(d0) + eps[1] * abs(d1)):
            return False
    return True


@njit(cache=True, inline="always")
def _lp2(G, h, w, band, up, eps, lo, hi, out, a, b):
    """:func:`lp2_box` with its scratch ``a`` (2 n + 2, 2) and ``b`` (2 n + 2,) given.

    Where the error dominates the tie-break (:func:`_error_dominates`) the cost's one unconstrained
    minimiser is the states' crossing: strictly inside the box it is the answer, and outside it
    the minimum over the box lies on the box's boundary (a convex function has no other local
    minimum), so the crossings inside the box need not be tried.
    """
    n = G.shape[0]
    unique = _error_dominates(G, w, band, eps)
    if unique:
        # the crossing as the vertex search computes it (lines 0 and 1 are the two states')
        det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
        u0 = (h[0] * G[1, 1] - G[0, 1] * h[1]) / det
        u1 = (G[0, 0] * h[1] - h[0] * G[1, 0]) / det
        if lo[0] < u0 < hi[0] and lo[1] < u1 < hi[1]:
            out[0], out[1] = u0, u1
            return _lp_cost(G, h, w, band, up, eps, u0, u1)
    # the kink lines a . u = b: the states' (weight and row nonzero; two with a dead band), then
    # the tie-break's axes
    nl = 0
    for i in range(n):
        if w[i] > 0.0 and (G[i, 0] != 0.0 or G[i, 1] != 0.0):
            if band[i] > 0.0:
                a[nl, 0], a[nl, 1], b[nl] = G[i, 0], G[i, 1], h[i] + band[i]
                nl += 1
                a[nl, 0], a[nl, 1], b[nl] = G[i, 0], G[i, 1], h[i] - band[i]
            else:
                a[nl, 0], a[nl, 1], b[nl] = G[i, 0], G[i, 1], h[i]
            nl += 1
    for j in range(2):
        if eps[j] > 0.0:
            a[nl, 0], a[nl, 1], b[nl] = 1.0 if j == 0 else 0.0, 1.0 if j == 1 else 0.0, up[j]
            nl += 1
    tol0 = 1e-12 * (1.0 + abs(lo[0]) + abs(hi[0]))
    tol1 = 1e-12 * (1.0 + abs(lo[1]) + abs(hi[1]))
    best = math.inf
    b0 = lo[0]
    b1 = lo[1]
    # corners
    for c in range(4):
        u0 = lo[0] if (c & 1) == 0 else hi[0]
        u1 = lo[1] if (c & 2) == 0 else hi[1]
        f = _lp_cost(G, h, w, band, up, eps, u0, u1)
        if f < best:
            best, b0, b1 = f, u0, u1
    # each line's crossings of the four edges (edge: input `fixed` held at its lower or upper limit)
    for k in range(nl):
        for fixed in range(2):
            free = 1 - fixed
            if a[k, free] == 0.0:
                continue
            tol = tol1 if free == 1 else tol0
            for e in range(2):
                v = lo[fixed] if e == 0 else hi[fixed]
                uf = (b[k] - a[k, fixed] * v) / a[k, free]
                if lo[free] - tol <= uf <= hi[free] + tol:
                    uf = min(max(uf, lo[free]), hi[free])
                    u0, u1 = (v, uf) if fixed == 0 else (uf, v)
                    f = _lp_cost(G, h, w, band, up, eps, u0, u1)
                    if f < best:
                        best, b0, b1 = f, u0, u1
    # two lines' crossings inside the box (parallel lines have none; coincident ones are on the edges)
    for k in range(0 if unique else nl):
        mk = max(abs(a[k, 0]), abs(a[k, 1]))
        for l in range(k + 1, nl):
            det = a[k, 0] * a[l, 1] - a[k, 1] * a[l, 0]
            # parallel when |det| <= 1e-13 |a_k| |a_l|. hypot(x, y) <= sqrt(2) max(|x|, |y|) (to an ulp), so
            # a |det| above `bound` is above that threshold too: the two hypots (the test's cost) are
            # computed only near it, and the decision is the same (a tiny or non-finite bound: computed)
            bound = 2.000001e-13 * mk * max(abs(a[l, 0]), abs(a[l, 1]))
            if not (abs(det) > bound and bound > 1e-290):
                scale = math.hypot(a[k, 0], a[k, 1]) * math.hypot(a[l, 0], a[l, 1])
                if abs(det) <= 1e-13 * scale:
                    continue
            u0 = (b[k] * a[l, 1] - a[k, 1] * b[l]) / det
            u1 = (a[k, 0] * b[l] - b[k] * a[l, 0]) / det
            if lo[0] - tol0 <= u0 <= hi[0] + tol0 and lo[1] - tol1 <= u1 <= hi[1] + tol1:
                u0 = min(max(u0, lo[0]), hi[0])
                u1 = min(max(u1, lo[1]), hi[1])
                f = _lp_cost(G, h, w, band, up, eps, u0, u1)
                if f < best:
                    best, b0, b1 = f, u0, u1
    out[0], out[1] = b0, b1
    return best


def lp_box_linprog(G: np.ndarray, h: np.ndarray, w: np.ndarray, band: np.ndarray, up: np.ndarray, eps: np.ndarray,
                   lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, float]:
    """:func:`lp2_box`'s programme for any number of inputs, by HiGHS (:func:`scipy.optimize.linprog`).

    Variables ``[u (m), p (n), s (m)]``: ``min w.p + eps.s`` s.t. ``-p - band <= G u - h <= p + band``,
    ``p >= 0``, ``-s <= u - up <= s``, ``lo <= u <= hi``. Returns ``(u, cost)``.
    """
    from scipy.optimize import linprog

    n, m = G.shape
    c = np.concatenate([np.zeros(m), w, eps])
    In, Im = np.eye(n), np.eye(m)
    A = np.block([[G, -In, np.zeros((n, m))], [-G, -In, np.zeros((n, m))],
                  [Im, np.zeros((m, n)), -Im], [-Im, np.zeros((m, n)), -Im]])
    bub = np.concatenate([h + band, band - h, up, -up])
    bounds = [(float(lo[j]), float(hi[j])) for j in range(m)] + [(0, None)] * (n + m)
    res = linprog(c, A_ub=A, b_ub=bub, bounds=bounds, method="highs")
    if res.status != 0:
        raise ValidationError(f"one-step programme: HiGHS did not solve it ({res.message})")
    return res.x[:m].copy(), float(res.fun)


@njit(cache=True, inline="always")
def _mv(A, x, out, sign):
    """``out += sign * A x`` by loops (BLAS's call costs more than these sizes' work)."""
    for i in range(A.shape[0]):
        v = 0.0
        for j in range(A.shape[1]):
            v += A[i, j] * x[j]
        out[i] += sign * v


@njit(cache=True, inline="always")
def _dot(a, b):
    v = 0.0
    for i in range(a.size):
        v += a[i] * b[i]
    return v


@njit(cache=True)
def rls_update(theta, P, xi, y, lam, trace_max):
    """One sample of multi-output recursive least squares ``y ~ theta xi`` (shared ``P``), in place.

    ``theta`` (p, q), ``P`` (q, q), ``xi`` (q,), ``y`` (p,); forgetting ``lam`` in (0, 1]; after the
    update ``P`` is scaled down where its trace exceeds ``trace_max`` (the covariance bound).
    """
    _rls(theta, P, xi, y, lam, trace_max, np.zeros(xi.size))


@njit(cache=True, inline="always")
def _rls(theta, P, xi, y, lam, trace_max, Pxi):
    """:func:`rls_update` with its scratch ``Pxi`` (q,) given.

    The covariance's update is the symmetrised ``(P - P xi xi' P / den) / lam``, computed a pair of
    off-diagonal entries at a time: where the two entries are equal (and not zero, whose sign may differ)
    their updates are the same number, so the mean of the two is that number and one is computed; else both
    are and their mean taken. ``lam == 1`` divides by nothing (the quotient is exact). The result is
    the same bits as the full update followed by the symmetrisation: the products and quotients are
    the same ones, in the same order.
    """
    q = xi.size
    Pxi[:] = 0.0
    _mv(P, xi, Pxi, 1.0)
    den = lam + _dot(xi, Pxi)
    for r in range(theta.shape[0]):
        err = y[r]
        for j in range(q):
            err -= theta[r, j] * xi[j]
        for j in range(q):
            theta[r, j] += err * Pxi[j] / den
    forget = lam != 1.0
    tr = 0.0
    for i in range(q):
        pi = Pxi[i]
        d = P[i, i] - pi * pi / den
        if forget:
            d = d / lam
        P[i, i] = d
        tr += d
        for j in range(i + 1, q):
            g = pi * Pxi[j] / den  # Pxi[j] * Pxi[i] / den too: the product commutes exactly
            a = P[i, j]
            b = P[j, i]
            if a == b and a != 0.0:
                v = a - g
                if forget:
                    v = v / lam
            else:  # asymmetric (a caller's P) or a zero of either sign: the mean of the two updates
                va = a - g
                vb = b - g
                if forget:
                    va = va / lam
                    vb = vb / lam
                v = 0.5 * (va + vb)
            P[i, j] = v
            P[j, i] = v
    if tr > trace_max:
        P *= trace_max / tr


@njit(cache=True)
def _solve_small(M, r, out):
    """``out = M^-1 r`` by Gaussian elimination with partial pivoting; False when ``M`` is singular."""
    k = r.size
    A = M.copy()
    x = r.copy()
    return _eliminate(A, x, out, k)


@njit(cache=True)
def _eliminate(A, x, out, k):
    """:func:`_solve_small` on the leading ``k`` x ``k`` block of ``A`` and the first ``k`` of ``x``,
    which it overwrites (the caller's scratch)."""
    for c in range(k):
        p = c
        for i in range(c + 1, k):
            if abs(A[i, c]) > abs(A[p, c]):
                p = i
        big = 0.0  # the largest magnitude of the working matrix, the singularity test's scale
        for i in range(k):
            for j in range(k):
                big = max(big, abs(A[i, j]))
        if abs(A[p, c]) <= 1e-14 * (1.0 + big):
            return False
        if p != c:
            for j in range(k):
                A[c, j], A[p, j] = A[p, j], A[c, j]
            x[c], x[p] = x[p], x[c]
        for i in range(c + 1, k):
            f = A[i, c] / A[c, c]
            for j in range(c, k):
                A[i, j] -= f * A[c, j]
            x[i] -= f * x[c]
    for c in range(k - 1, -1, -1):
        s = x[c]
        for j in range(c + 1, k):
            s -= A[c, j] * out[j]
        out[c] = s / A[c, c]
    return True


@njit(cache=True, inline="always")
def project_dominant(theta, P, iu, delta):
    """Project each row of ``theta`` in the metric ``P^-1`` onto the row-dominance polytope, in place.

    Row ``j``'s input-gain coordinates ``theta[j, iu:iu+m]`` give ``Lambda_j = e_j + theta[j, iu:iu+m]``;
    the set is ``Lambda_jj - sum_{i != j} s_i Lambda_ji >= delta`` for every sign pattern ``s``. A row
    already in the set (the common case) is left as it is after the one test
    ``Lambda_jj - sum_{i != j} |Lambda_ji| >= delta``; for the others the quadratic programme
    ``min (t - theta_j) P^-1 (t - theta_j)^T`` over the set is solved exactly
    (:func:`_project_row`). Returns the number of rows moved.
    """
    m = theta.shape[0]
    moved = 0
    for j in range(m):
        # the polytope is Lambda_jj - sum_{i != j} |Lambda_ji| >= delta: check it without the half-spaces
        margin = 1.0 + theta[j, iu + j]
        for i in range(m):
            if i != j:
                margin -= abs(theta[j, iu + i])
        if margin < delta - 1e-15:
            moved += _project_row(theta, P, iu, delta, j)
    return moved


@njit(cache=True, inline="always")
def _sign(c, i, j):
    """Coefficient ``i`` of row ``j``'s half-space ``c``: ``+1`` on the diagonal, else ``-1`` or ``+1``
    by the bit of ``c`` for the ``i``-th off-diagonal entry."""
    if i == j:
        return 1.0
    bit = i if i < j else i - 1
    return -1.0 if ((c >> bit) & 1) == 0 else 1.0


@njit(cache=True)
def _project_row(theta, P, iu, delta, j):
    """Move row ``j`` of ``theta`` onto the dominance polytope in the metric ``P^-1`` (:func:`project_dominant`).

    Constraint ``c`` is ``A_c . t >= bb`` with ``A_c`` of :func:`_sign` and ``bb = delta - 1`` on the
    input-gain coordinates ``t = theta[j, iu:iu+m]``. Every subset of at most ``m`` of the ``2^(m-1)``
    constraints is tried as active: its multipliers solve ``(A_a P_uu A_a^T) lam = bb - A_a t``, the
    candidate is ``t + P_uu A_a^T lam`` and its cost ``r . lam``; the feasible candidate of least cost
    is kept and the whole row moves by ``P[:, u] A_a^T lam`` (the ``P^-1``-metric projection). One
    scratch array per call, by loops (BLAS's calls cost more than these sizes' work). Returns 1 when
    the row moved.
    """
    m = theta.shape[0]
    q = theta.shape[1]
    nc = 1 << (m - 1)
    bb = delta - 1.0
    tol = 1e-9 * (1.0 + abs(bb))
    ws = np.empty(2 * m * m + 5 * m + q + m * m)
    M = ws[:m * m].reshape((m, m))
    Mw = ws[m * m:2 * m * m].reshape((m, m))
    at = 2 * m * m
    r, rw, lam, v, cand = (ws[at:at + m], ws[at + m:at + 2 * m], ws[at + 2 * m:at + 3 * m],
                           ws[at + 3 * m:at + 4 * m], ws[at + 4 * m:at + 5 * m])
    step = ws[at + 5 * m:at + 5 * m + q]
    act = ws[at + 5 * m + q:].reshape((m, m))  # the active constraints' rows A_a
    best = math.inf
    for mask in range(1, 1 << nc):
        k = 0
        for c in range(nc):
            if (mask >> c) & 1:
                k += 1
        if k > m:
            continue
        at = 0
        for c in range(nc):
            if (mask >> c) & 1:
                s = 0.0
                for i in range(m):
                    act[at, i] = _sign(c, i, j)
                    s += act[at, i] * theta[j, iu + i]
                r[at] = bb - s
                at += 1
        # M = A_a P_uu A_a^T
        for a in range(k):
            for b in range(k):
                s = 0.0
                for i in range(m):
                    t = 0.0
                    for l in range(m):
                        t += P[iu + i, iu + l] * act[b, l]
                    s += act[a, i] * t
                M[a, b] = s
        for a in range(k):
            for b in range(k):
                Mw[a, b] = M[a, b]
            rw[a] = r[a]
        if not _eliminate(Mw, rw, lam, k):
            continue
        cost = 0.0
        for a in range(k):
            cost += r[a] * lam[a]
        for i in range(m):  # v = A_a^T lam
            s = 0.0
            for a in range(k):
                s += act[a, i] * lam[a]
            v[i] = s
        for i in range(m):  # the candidate t + P_uu v
            s = 0.0
            for l in range(m):
                s += P[iu + i, iu + l] * v[l]
            cand[i] = theta[j, iu + i] + s
        ok = True
        for c in range(nc):
            s = 0.0
            for i in range(m):
                s += _sign(c, i, j) * cand[i]
            if s < bb - tol:
                ok = False
                break
        if ok and cost < best:
            best = cost
            for i in range(q):  # the full row's step: P[:, u] v
                s = 0.0
                for l in range(m):
                    s += P[i, iu + l] * v[l]
                step[i] = s
    if best < math.inf:
        for i in range(q):
            theta[j, i] += step[i]
        return 1
    return 0


# index layout of the integer array of :func:`_step_kernel`
(_I_N, _I_M, _I_Q, _I_IX, _I_IU, _I_IB, _I_IP, _I_NP, _I_ADAPT, _I_MIN, _I_COUNT, _I_HAVE, _I_PROJ, _I_CALLS, _I_IS, _I_WIN,
 _I_WPOS, _I_WFILL, _I_FF, _I_LAG) = range(20)
_I_OFF = 20
#: The float arrays of the step (the state, the design and the scratch: the step allocates nothing),
#: packed into the rows of one 2-D array (the compiled call's cost grows with its arguments): a vector
#: is the start of one row, a matrix a block of rows. Their first rows follow the integers above in
#: the integer array, in this order. Rows rather than a flat vector because a matrix is then a slice
#: of the packed array, where a flat one needs ``reshape``, which calls a helper in compiled code.
_FIELDS = ("Ad", "Bd", "Bpinv", "c", "xs", "us", "w", "band", "eps", "lower", "upper", "step", "theta", "P", "last", "pars",
           "G", "h", "out", "phi", "ua", "t", "r", "win", "wsum", "delta", "credit", "cap", "uff", "ffw",
           "xi", "e", "y", "Pxi", "s0", "lo", "hi", "zm", "la", "lb", "sx")
_I_SIZE = _I_OFF + len(_FIELDS)
(_AD, _BD, _BPINV, _C, _XS, _US, _W, _BAND, _EPS, _LOWER, _UPPER, _STEP, _THETA, _P, _LAST, _PARS, _G, _H, _OUT, _PHI,
 _UA, _T, _R, _WIN, _WSUM, _DELTA, _CREDIT, _CAP, _UFF, _FFW, _XI, _E, _Y, _PXI, _S0, _LO, _HI, _ZM, _LA, _LB,
 _SX) = range(len(_FIELDS))


def _field_shapes(n: int, m: int, q: int, npp: int, window: int) -> dict[str, tuple[int, ...]]:
    """Each field's shape for ``n`` states, ``m`` inputs, ``q`` regressors, ``npp`` basis functions and a
    rejection window of ``window`` samples. The last eleven are :func:`_step_kernel`'s: scratch
    ``xi, e, y, P xi, s0`` of the update and the prediction, the box ``lo, hi`` and a zero vector, the
    programme's kink lines ``la . u = lb`` (two per state with a dead band, one per input), and
    ``sin(x)`` of the last measurement (the next step's regressor reads it)."""
    L = 2 * n + 2
    return {"Ad": (n, n), "Bd": (n, m), "Bpinv": (m, n), "c": (n,), "xs": (n,), "us": (m,), "w": (n,), "band": (n,),
            "eps": (m,), "lower": (m,), "upper": (m,), "step": (m,), "theta": (m, q), "P": (q, q),
            "last": (n + npp + m,), "pars": (6,), "G": (n, m), "h": (n,), "out": (m,), "phi": (npp,), "ua": (m,),
            "t": (2,), "r": (n,), "win": (max(window, 1), n), "wsum": (n,), "delta": (n,), "credit": (m,),
            "cap": (m,), "uff": (m,), "ffw": (n,), "xi": (q,), "e": (n,), "y": (m,), "Pxi": (q,), "s0": (m,),
            "lo": (m,), "hi": (m,), "zm": (m,), "la": (L, 2), "lb": (L,), "sx": (n,)}


# inlined into _step_packed by numba: a call with its 28 array arguments costs an atomic reference-count
# increment and decrement of each
@njit(cache=True, inline="always")
def _step_kernel(x, r, phi, ua, learn, Ad, Bd, Bpinv, c, xs, us, w, band, eps, lower, upper, step, theta, P, last,
                 pars, iv, G, h, out, wsum, delta, F, credit):
    """One sample: learn from the interval just ended, build the prediction, solve the programme.

    ``last`` holds ``[x_{k-1} (n), phi_{k-1} (np), u_{k-1} (m)]``; ``ua`` the applied input since
    then (``u_{k-1}``, with ``iv[_I_HAVE]`` set when there was a previous call); ``pars`` is
    ``[lambda, trace_max, delta, alpha, lambda_d, c]``. ``G``, ``h`` receive the prediction (for the caller's LP
    when the input count is not 2). ``wsum`` is the sum of ``sin`` along the rejection window (kept by
    :func:`_step_packed`), ``delta`` the planned deviation, ``credit`` the travel budget's credit (used
    where ``c > 0``: it bounds the move, and the move is spent from it). ``F`` is the packed array, whose
    scratch fields the step uses (:func:`_field_shapes`): it allocates nothing.
    Returns 1 when the closed form solved it, 0 when the caller must.
    """
    n, m, q = iv[_I_N], iv[_I_M], iv[_I_Q]
    ix, iu, ib, ip, npp = iv[_I_IX], iv[_I_IU], iv[_I_IB], iv[_I_IP], iv[_I_NP]
    L = 2 * n + 2
    xi, e, y, Pxi, s0 = _v1(F, iv, _XI, q), _v1(F, iv, _E, n), _v1(F, iv, _Y, m), _v1(F, iv, _PXI, q), _v1(F, iv, _S0, m)
    lo, hi, zm = _v1(F, iv, _LO, m), _v1(F, iv, _HI, m), _v1(F, iv, _ZM, m)
    la, lb, sx = _v2(F, iv, _LA, L, 2), _v1(F, iv, _LB, L), _v1(F, iv, _SX, n)
    xl = last[:n]
    phl = last[n:n + npp]
    have = iv[_I_HAVE] == 1
    if iv[_I_ADAPT] == 1 and have and learn:
        # the nominal model's one-step error, in scaled input units
        xi[:] = 0.0
        for i in range(n):  # by loops: an array expression allocates its result
            e[i] = x[i] - c[i]
        _mv(Ad, xl, e, -1.0)
        _mv(Bd, ua, e, -1.0)
        y[:] = 0.0
        _mv(Bpinv, e, y, 1.0)
        y /= us
        if ix >= 0:
            for i in range(n):
                xi[ix + i] = xl[i] / xs[i]
        if iu >= 0:
            for i in range(m):
                xi[iu + i] = ua[i] / us[i]
        if ip >= 0:
            xi[ip:ip + npp] = phl
        if iv[_I_IS] >= 0:
            for i in range(n):
                xi[iv[_I_IS] + i] = sx[i]  # sin(x_{k-1}): the last step's (below), not computed twice
        if ib >= 0:
            xi[ib] = 1.0
        _rls(theta, P, xi, y, pars[0], pars[1], Pxi)
        if iu >= 0:
            iv[_I_PROJ] += project_dominant(theta, P, iu, pars[2])
        iv[_I_COUNT] += 1
    if iv[_I_IS] >= 0:
        for i in range(n):  # sin(x_k): this step's prediction, and the next step's regressor
            sx[i] = math.sin(x[i])
    # the prediction x+ = Ad x + c + Bd diag(us) (Theta_x x / xs + Theta_phi phi + theta_0) + G u
    for i in range(n):
        h[i] = r[i] - c[i]
    _mv(Ad, x, h, -1.0)
    G[:, :] = Bd
    if iv[_I_ADAPT] == 1 and iv[_I_COUNT] >= iv[_I_MIN]:
        for a in range(m):
            v = 0.0
            if ix >= 0:
                for i in range(n):
                    v += theta[a, ix + i] * x[i] / xs[i]
            if ip >= 0:
                for i in range(npp):
                    v += theta[a, ip + i] * phi[i]
            if iv[_I_IS] >= 0:
                for i in range(n):
                    v += theta[a, iv[_I_IS] + i] * sx[i]
            if ib >= 0:
                v += theta[a, ib]
            s0[a] = us[a] * v
        _mv(Bd, s0, h, -1.0)
        H = iv[_I_WIN]
        if H > 0:
            # frequency-selective rejection: the sin term's part above its window mean is left
            # uncancelled, and the target moves by the deviation it makes (decaying by lambda_d)
            for a in range(m):
                v = 0.0
                for i in range(n):
                    v += theta[a, iv[_I_IS] + i] * (sx[i] - wsum[i] / H)
                s0[a] = us[a] * v
            e[:] = 0.0
            _mv(Ad, delta, e, 1.0)
            _mv(Bd, s0, e, 1.0)
            for i in range(n):
                delta[i] = pars[4] * e[i]
                h[i] += delta[i]
        if iu >= 0:
            # G = Bd diag(us) (I + Theta_u) diag(us)^-1
            for i in range(n):
                for a in range(m):
                    g = 0.0
                    for bb in range(m):
                        g += Bd[i, bb] * us[bb] * theta[bb, iu + a]
                    G[i, a] += g / us[a]
    # the box: magnitude and rate limits around the input held since the last sample, the rate limit
    # narrowed to the travel budget's credit where there is a budget
    zm[:] = 0.0
    up = ua if have else zm
    ew = eps if have else zm
    budget = pars[5] > 0.0
    for a in range(m):
        if have:
            st = min(step[a], credit[a]) if budget else step[a]
            lo[a] = max(lower[a], up[a] - st)
            hi[a] = min(upper[a], up[a] + st)
            if lo[a] > hi[a]:  # held outside the range by more than a step: move towards it at full rate
                v = min(max(min(max(up[a], lower[a]), upper[a]), up[a] - st), up[a] + st)
                lo[a] = v
                hi[a] = v
        else:
            lo[a] = lower[a]
            hi[a] = upper[a]
    last[:n] = x
    last[n:n + npp] = phi
    iv[_I_HAVE] = 1
    if m == 2:
        _lp2(G, h, w, band, up, ew, lo, hi, out, la, lb)
        last[n + npp:] = out
        if budget and have:
            for a in range(m):  # the move is spent (within the credit by the box; round-off clamped)
                credit[a] = max(credit[a] - abs(out[a] - up[a]), 0.0)
        return 1
    out[:] = lo  # the caller solves the programme from G, h and its own box (OneStepController._box)
    return 0


# the views inlined by numba: a view returned from a call costs reference counts
@njit(cache=True, inline="always")
def _v1(F, iv, f, size):
    return F[iv[_I_OFF + f], :size]


@njit(cache=True, inline="always")
def _v2(F, iv, f, rows, cols):
    at = iv[_I_OFF + f]
    return F[at:at + rows, :cols]


@njit(cache=True)
def _step_packed(t, x, xr, u_applied, F, iv):
    """One call of the controller at time ``t`` [s]: :func:`_step_kernel` on the packed arrays
    (``F``'s rows at the offsets of ``iv``, :data:`_FIELDS`).

    ``xr`` (L, n) is the reference at ``t`` and (when ``L > 1``) ``t + Ts``, ...; ``u_applied`` the input
    applied since the last call, or an empty array for the last command. The estimate learns only
    from an interval of ``Ts``. Returns -1 when ``x``, ``xr`` or the applied input is not finite
    (nothing is changed), -2 when a shape is wrong, else :func:`_step_kernel`'s result.
    """
    n, m, q, npp = iv[_I_N], iv[_I_M], iv[_I_Q], iv[_I_NP]
    if x.size != n or xr.shape[1] != n or xr.shape[0] < 1 or (u_applied.size != m and u_applied.size != 0):
        return -2
    ua = _v1(F, iv, _UA, m)
    last = _v1(F, iv, _LAST, n + npp + m)
    tt = _v1(F, iv, _T, 2)
    pars = _v1(F, iv, _PARS, 6)
    r0 = xr[0]
    r1 = xr[1] if xr.shape[0] > 1 else xr[0]
    r = _v1(F, iv, _R, n)
    dl = _v1(F, iv, _DELTA, n)
    for i in range(n):
        if not (math.isfinite(x[i]) and math.isfinite(r0[i]) and math.isfinite(r1[i])):
            return -1
        r[i] = r1[i] + pars[3] * (x[i] - r0[i] - dl[i])  # the error's pole alpha: e_{k+1} = alpha e_k
    if u_applied.size == m:
        for a in range(m):
            if not math.isfinite(u_applied[a]):
                return -1
        ua[:] = u_applied
    elif iv[_I_HAVE] == 1:
        ua[:] = last[n + npp:]
    H = iv[_I_WIN]
    if H > 0:
        # the window's sum of sin(x_ref) over rows 0..H-1 of the preview (the last row repeated where
        # fewer are given), advanced by one row per call from a ring buffer
        win = _v2(F, iv, _WIN, H, n)
        wsum = _v1(F, iv, _WSUM, n)
        L = xr.shape[0]
        lag = iv[_I_LAG]
        lead = H - 1 - lag
        if iv[_I_WFILL] == 0:
            # position j holds sin(r_{k + j - lag}): the past before the first call is taken as r_k
            wsum[:] = 0.0
            for j in range(H):
                for i in range(n):
                    win[j, i] = math.sin(xr[min(max(j - lag, 0), L - 1), i])
                    wsum[i] += win[j, i]
            iv[_I_WFILL], iv[_I_WPOS] = 1, 0
        else:
            p = iv[_I_WPOS]
            for i in range(n):
                v = math.sin(xr[min(lead, L - 1), i])
                wsum[i] += v - win[p, i]
                win[p, i] = v
            iv[_I_WPOS] = (p + 1) % H
    credit = _v1(F, iv, _CREDIT, m)
    if pars[5] > 0.0:
        # the travel budget's accrual: c times the move of the nominal model's inverse of the reference,
        # u_ff,k = Bd^+ (r_{k+1} - Ad r_k - c), onto the saved credit (at most cap)
        ffw = _v1(F, iv, _FFW, n)
        uff = _v1(F, iv, _UFF, m)
        cap = _v1(F, iv, _CAP, m)
        ffw[:] = r1 - _v1(F, iv, _C, n)
        _mv(_v2(F, iv, _AD, n, n), r0, ffw, -1.0)
        Bpinv = _v2(F, iv, _BPINV, m, n)
        for a in range(m):
            v = 0.0
            for i in range(n):
                v += Bpinv[a, i] * ffw[i]
            if iv[_I_FF] == 1:
                # the saved credit is capped, this sample's accrual is not: a step of the reference's
                # input may be followed at once
                credit[a] = min(credit[a], cap[a]) + pars[5] * abs(v - uff[a])
            uff[a] = v
        iv[_I_FF] = 1
    learn = iv[_I_CALLS] > 0 and abs((t - tt[0]) - tt[1]) <= 1e-9 * tt[1]
    tt[0] = t
    iv[_I_CALLS] += 1
    return _step_kernel(x, r, _v1(F, iv, _PHI, npp), ua, learn, _v2(F, iv, _AD, n, n),
                        _v2(F, iv, _BD, n, m), _v2(F, iv, _BPINV, m, n), _v1(F, iv, _C, n), _v1(F, iv, _XS, n),
                        _v1(F, iv, _US, m), _v1(F, iv, _W, n), _v1(F, iv, _BAND, n), _v1(F, iv, _EPS, m),
                        _v1(F, iv, _LOWER, m), _v1(F, iv, _UPPER, m), _v1(F, iv, _STEP, m), _v2(F, iv, _THETA, m, q),
                        _v2(F, iv, _P, q, q), last, pars, iv, _v2(F, iv, _G, n, m),
                        _v1(F, iv, _H, n), _v1(F, iv, _OUT, m), _v1(F, iv, _WSUM, n), _v1(F, iv, _DELTA, n),
                        F, credit)


@njit(cache=True)
def _replay(t, x, xr, u_applied, F, iv):
    """:func:`_step_packed` at every sample of a recorded run (the reference at ``t_k`` and
    ``t_{k+1}``, the input applied over the interval before); the sum of the calls' results."""
    total = 0
    none = np.zeros(0)
    N = t.size
    rows = 1 + max(iv[_I_WIN] - iv[_I_LAG], 1)  # the preview the loop passes (StepControllerLoop, N + 1 rows)
    for k in range(N):
        total += _step_packed(t[k], x[k], xr[k:min(k + rows, N)], u_applied[k - 1] if k > 0 else none, F, iv)
    return total


class OneStepController:
    """Constrained one-step-ahead (adaptive) controller: the step interface of the deploy study.

    Parameters
    ----------
    model : LinearModel
        The nominal model (the prediction model before any learning).
    actuators : Actuators
        Magnitude and rate limits; every input must have a finite range or a finite rate limit
        (the programme's box must be bounded). A lag, if any, is not predicted (the adaptation sees
        its effect through the applied input).
    settings : OneStepSettings
        The design (:attr:`OneStepSettings.adapt` False: the nominal constrained controller).
    span : array_like (n,), optional
        The cost's state scales [state units] (``wmae``'s: the reference's range per state); ones if
        omitted. Also the regressor's state scale ``xs``.
    basis : Basis, optional
        ``phi`` for the ``basis`` block (evaluated in Python at each sample: it costs a few
        microseconds more).
    u0 : array_like (m,), optional
        The input held before the first call; it sets the first rate limit (without it the first
        input is limited in magnitude only).
    move_scale : array_like (m,), optional
        Each input's travel scale [input units] in the tie-break: a move of ``u_j`` costs
        ``smoothing |du_j| / move_scale_j``, so among inputs of equal error the programme moves the
        one whose move is the smaller share of its scale. Positive and finite; the input scale ``us``
        (the range) if omitted. With a dead band the tie-break decides which input takes up the
        flat region's moves: the deploy study passes each input's travel along the reference, so a
        move is priced in the units of its travel target.

    Examples
    --------
    >>> osa = OneStepController(ghx_model(), ghx_actuators(), span=[1.0, 337.0])  # doctest: +SKIP
    >>> u = osa.step(0.0, x, x_ref_preview, u_ref)  # x_ref at t and t + Ts  # doctest: +SKIP
    """

    #: One sample of preview: :class:`~adaptive_ies.online.sampled.StepControllerLoop` passes
    #: ``x_ref`` at ``t`` and ``t + Ts`` (an instance with a rejection window reads ``H - rejection_lag``).
    N = 1
    #: The sampled loop records :attr:`theta` at every sample (the results' ``theta``).
    record_theta = True

    def __init__(self, model: LinearModel, actuators: Actuators, settings: OneStepSettings = OneStepSettings(), *,
                 span: Any = None, basis: Basis | None = None, u0: Any = None, move_scale: Any = None):
        as_instance("OneStepController", "model", model, LinearModel, "a LinearModel")
        as_instance("OneStepController", "actuators", actuators, Actuators, "an Actuators object")
        as_instance("OneStepController", "settings", settings, OneStepSettings)
        _check_settings(settings)
        n, m, k = model.n_states, model.n_inputs, model.n_exogenous
        if actuators.n_inputs != m:
            raise ValidationError(f"OneStepController: the actuators have {actuators.n_inputs} inputs, the model {m}")
        regs = tuple(settings.regressors)
        if settings.adapt and "basis" in regs and basis is None:
            raise ValidationError("OneStepController: the regressor has the 'basis' block; give basis= "
                                  "(e.g. named_basis('sin', n))")
        self.model, self.actuators, self.settings = model, actuators, settings
        self.n, self.m, self.k = n, m, k
        self.Ts = float(settings.sample_time)
        self.basis = basis if (settings.adapt and "basis" in regs) else None
        span = np.ones(n) if span is None else as_vector("span", span, n)
        if np.any(~(span > 0)):  # as_vector refused non-finite entries
            raise ValidationError(f"OneStepController: span must be {n} positive finite numbers, got {span.tolist()}")
        lower, upper = np.asarray(actuators.lower, float), np.asarray(actuators.upper, float)
        rate = np.asarray(actuators.rate, float)
        step = rate * self.Ts
        width = upper - lower
        bounded = np.isfinite(width) | np.isfinite(step)
        if not np.all(bounded):
            raise ValidationError("OneStepController: every input needs a finite range or a finite rate limit (the "
                                  f"programme's box must be bounded); input {int(np.argmin(bounded))} has neither")
        if u0 is None and not np.all(np.isfinite(width)):
            raise ValidationError("OneStepController: an input without a finite range needs u0 (the first input's "
                                  "box is its rate limit around u0)")
        # the input scale: the range, else what the rate limit moves in 100 samples
        us = np.where(np.isfinite(width), width, 100.0 * step)
        z = zoh(model, self.Ts)
        self.zoh = z
        npp = 0 if self.basis is None else len(self.basis.names)
        at, blocks = 0, {}
        if settings.adapt:
            sizes = {"x": n, "u": m, "sin": n, "basis": npp, "bias": 1}
            for b in regs:
                blocks[b] = at
                at += sizes[b]
        q = max(at, 1)
        self.blocks = blocks
        iv = np.zeros(_I_SIZE, dtype=np.int64)
        iv[_I_N], iv[_I_M], iv[_I_Q], iv[_I_NP] = n, m, q, npp
        iv[_I_IX], iv[_I_IU], iv[_I_IB], iv[_I_IP], iv[_I_IS] = (blocks.get(b, -1) for b in ("x", "u", "bias", "basis", "sin"))
        iv[_I_ADAPT], iv[_I_MIN] = int(bool(settings.adapt)), int(settings.min_samples)
        iv[_I_WIN] = int(settings.rejection_window)
        iv[_I_LAG] = int(settings.rejection_lag)
        #: Samples of reference preview the step reads (the loop passes ``N + 1`` rows from ``t``).
        self.N = max(int(settings.rejection_window) - int(settings.rejection_lag), 1)
        self._iv = iv
        shapes = _field_shapes(n, m, q, npp, int(settings.rejection_window))
        rows = [shapes[name][0] if len(shapes[name]) == 2 else 1 for name in _FIELDS]
        first = np.concatenate([[0], np.cumsum(rows)]).astype(np.int64)
        iv[_I_OFF:] = first[:-1]
        width = max(max(shape[-1] for shape in shapes.values()), 1)
        self._F = F = np.zeros((int(first[-1]), width))
        views = {}
        for i, name in enumerate(_FIELDS):  # a matrix is a block of rows, a vector the start of one
            shape = shapes[name]
            views[name] = F[first[i]:first[i + 1], :shape[1]] if len(shape) == 2 else F[first[i], :shape[0]]
        self._v = views  # numpy views of F: what the compiled step reads and writes
        views["Ad"][...], views["Bd"][...] = z.Ad, z.Bd
        views["Bpinv"][...] = np.linalg.pinv(z.Bd)
        views["c"][...] = z.Gamma @ model.D
        views["xs"][...], views["us"][...], views["w"][...] = span, us, 1.0 / span
        if move_scale is not None:
            move_scale = as_vector("move_scale", move_scale, m)
            if np.any(~(move_scale > 0)):  # as_vector refused non-finite entries
                raise ValidationError(f"OneStepController: move_scale must be {m} positive finite numbers [input "
                                      f"units], got {move_scale.tolist()}")
        views["eps"][...] = float(settings.smoothing) / (us if move_scale is None else move_scale)
        views["band"][...] = float(settings.dead_band) * span
        views["lower"][...] = np.where(np.isfinite(lower), lower, -1e300)
        views["upper"][...] = np.where(np.isfinite(upper), upper, 1e300)
        views["step"][...] = np.where(np.isfinite(step), step, 1e300)
        views["P"][...] = float(settings.initial_covariance) * np.eye(q)
        views["t"][1] = self.Ts
        views["pars"][...] = [float(settings.forgetting), float(settings.max_covariance) * q, float(settings.dominance),
                              float(settings.error_pole), float(settings.deviation_leak),
                              float(settings.travel_budget)]
        # the bucket starts full: the first moves (the estimate's transient) need not wait for the reference
        views["cap"][...] = float(settings.budget_size) * us
        views["credit"][...] = views["cap"]
        self.theta_, self.P = views["theta"], views["P"]
        self._c, self._last, self._phi, self._G, self._h = views["c"], views["last"], views["phi"], views["G"], views["h"]
        self._out, self._ua, self._w, self._eps = views["out"], views["ua"], views["w"], views["eps"]
        self._band = views["band"]
        self._credit, self._budget = views["credit"], float(settings.travel_budget) > 0
        self._lower, self._upper, self._step = views["lower"], views["upper"], views["step"]
        self._c_nominal = self._c.copy()
        self._no_input = np.zeros(0)
        if u0 is not None:
            self._last[n + npp:] = as_vector("u0", u0, m)
            self._u0 = True
            iv[_I_HAVE] = 1  # u0 sets the first box; there is no interval to learn from yet
        else:
            self._u0 = False
        self._t: float | None = None
        self._u: np.ndarray | None = None
        self._step_s: list[float] = []
        self._steps = 0
        self.name = "one_step"

    # ------------------------------------------------------------------ read-only views
    @property
    def theta(self) -> np.ndarray:
        """The estimate ``Theta`` (m, q) on the scaled regressor, in scaled input units."""
        return self.theta_.copy()

    @property
    def input_gain(self) -> np.ndarray:
        """The learned ``Lambda = I + Theta_u`` (m, m) in range-scaled inputs (identity without the ``u`` block)."""
        if "u" not in self.blocks:
            return np.eye(self.m)
        iu = self.blocks["u"]
        return np.eye(self.m) + self.theta_[:, iu:iu + self.m]

    @property
    def samples(self) -> int:
        """Samples the estimate has learned from."""
        return int(self._iv[_I_COUNT])

    @property
    def projections(self) -> int:
        """Rows moved by the projection so far."""
        return int(self._iv[_I_PROJ])

    @property
    def credit(self) -> np.ndarray:
        """The travel budget's credit per input [input units]: the most each input may move at the next
        sample (within its rate limit); the bucket's size while there is no budget."""
        return self._credit.copy()

    @property
    def step_times(self) -> np.ndarray:
        """Wall time of each call of :meth:`step` that advanced time [s]."""
        return np.array(self._step_s)

    @property
    def steps(self) -> int:
        """Number of calls to :meth:`step` that advanced time."""
        return self._steps

    def compiled_step_seconds(self, t: Any, x: Any, x_ref: Any, u_applied: Any, repeats: int = 2,
                              samples: int | None = None) -> float:
        """Wall time per sample [s] of the compiled step over a recorded run, without the Python call.

        Replays the run's measurements through the same compiled step the controller calls
        (:func:`_step_packed`) in one compiled loop, on a copy of the controller's arrays (the
        controller is left as it was: give a fresh one), and divides the loop's time by the samples
        (the least over ``repeats`` replays, after an untimed one of two samples that loads the
        compiled loop). The recorded states and applied inputs make the law take the branches it
        took in the closed loop.

        Parameters
        ----------
        t : array_like (N,)
            Sample times [s].
        x, x_ref : array_like (N, n)
            Measured states and the state reference at the samples [state units].
        u_applied : array_like (N, m)
            The input applied from each sample to the next [input units].
        repeats : int
            Timed replays, each from the controller's arrays.
        samples : int, optional
            Replay the run's first ``samples`` samples only (all if omitted).

        Raises
        ------
        ValidationError
            A model with exogenous inputs or a Python basis (their values are set in Python at each
            sample), the input count not 2 (the programme goes to HiGHS), or arrays of the wrong shapes.
        """
        if self.k or self.basis is not None or self.m != 2:
            raise ValidationError("compiled_step_seconds: only a 2-input controller without exogenous inputs or a "
                                  "Python basis has its whole step compiled")
        t = np.ascontiguousarray(t, dtype=float)
        x, xr, ua = (np.ascontiguousarray(a, dtype=float) for a in (x, x_ref, u_applied))
        if x.shape != (t.size, self.n) or xr.shape != (t.size, self.n) or ua.shape != (t.size, self.m):
            raise ValidationError(f"compiled_step_seconds: give t (N,), x and x_ref (N, {self.n}), u_applied "
                                  f"(N, {self.m}); got {t.shape}, {x.shape}, {xr.shape}, {ua.shape}")
        if samples is not None:
            t, x, xr, ua = (a[:max(int(samples), 1)] for a in (t, x, xr, ua))
        _replay(t[:2], x[:2], xr[:2], ua[:2], self._F.copy(), self._iv.copy())  # load or compile the loop
        times = []
        for _ in range(max(int(repeats), 1)):
            F, iv = self._F.copy(), self._iv.copy()
            started = time.perf_counter()
            solved = _replay(t, x, xr, ua, F, iv)
            times.append((time.perf_counter() - started) / max(t.size, 1))
            if solved != t.size:
                raise ValidationError("compiled_step_seconds: a step refused its input (not finite)")
        return float(min(times))

    def prediction(self) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h)`` of the last sample: the predicted error is ``G u - h`` [state units]."""
        return self._G.copy(), self._h.copy()

    # ------------------------------------------------------------------ the loop
    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any = None, *, w: Any = None, u_applied: Any = None) -> np.ndarray:
        """Advance to time ``t`` with the measurement ``x`` and return the input to hold until ``t + Ts``.

        Parameters
        ----------
        t : float
            Controller time [s]; must not go backwards (an equal time returns the last input).
        x : array_like (n,)
            Measured state [state units], finite.
        x_ref : array_like (n,) or (L, n)
            The state reference to reach at ``t + Ts`` (its second row of a preview at ``t, t + Ts``;
            a single row is held).
        u_ref : array_like, optional
            Unused (the one-step programme needs no input reference); accepted for the step interface.
        w : array_like (k,) or (L, k), optional
            Measured exogenous inputs at ``t`` (required when the model has them).
        u_applied : array_like (m,), optional
            The input applied since the last call (after the actuators); the last command if omitted.

        Returns
        -------
        ndarray (m,)
            Within the magnitude limits and the rate limit from the held input.

        Raises
        ------
        ValidationError
            Time going backwards, a measurement or reference of the wrong shape or not finite.
        """
        t = as_step_time(t, self._t)
        if t == self._t and self._u is not None:
            return self._u.copy()
        started = time.perf_counter()
        n, m = self.n, self.m
        xm = np.asarray(x, dtype=float)
        xr = np.asarray(x_ref, dtype=float)
        if xr.ndim != 2:
            xr = xr.reshape(1, -1)
        if xm.ndim != 1:  # the compiled step checks the sizes
            xm = xm.reshape(-1)
        if self.k:
            if w is None:
                raise ValidationError(f"OneStepController.step: the model has exogenous inputs "
                                      f"({', '.join(self.model.exogenous)}); give w")
            wk = np.asarray(w, dtype=float)
            wk = (wk[0] if wk.ndim == 2 else wk).reshape(self.k)
            self._c[:] = self._c_nominal + self.zoh.Gamma @ (self.model.E @ wk)
        if u_applied is None:
            ua = self._no_input
        else:
            ua = np.asarray(u_applied, dtype=float)
            if ua.ndim != 1:
                ua = ua.reshape(-1)
        if self.basis is not None:
            self._phi[:] = np.asarray(self.basis(xm[None, :]), float)[0]
        solved = _step_packed(t, xm, xr, ua, self._F, self._iv)
        if solved == -2:
            raise ValidationError(f"OneStepController.step: x must have shape ({n},), x_ref ({n},) or (L, {n}) and "
                                  f"u_applied ({m},), got {np.shape(x)}, {np.shape(x_ref)} and {np.shape(ua)}")
        if solved < 0:
            raise ValidationError(f"OneStepController.step: x, x_ref and u_applied must be finite, got x = "
                                  f"{xm.tolist()}, x_ref = {xr.tolist()}, u_applied = {np.ravel(ua).tolist()}")
        if solved == 0:
            have = bool(self._iv[_I_CALLS] > 1 or self._u0)
            lo, hi = self._box(have)
            u, _ = lp_box_linprog(self._G, self._h, self._w, self._band, self._ua, self._eps if have else np.zeros(m),
                                  lo, hi)
            self._last[-m:] = u
            if self._budget and have:
                self._credit[:] = np.maximum(self._credit - np.abs(u - self._ua), 0.0)
        else:
            u = self._out.copy()
        self._t, self._u = t, u
        self._steps += 1
        self._step_s.append(time.perf_counter() - started)
        return u

    def _box(self, have: bool) -> tuple[np.ndarray, np.ndarray]:
        """The programme's box (as :func:`_step_kernel` builds it), for the HiGHS path."""
        if not have:
            return self._lower.copy(), self._upper.copy()
        up, st = self._ua, self._step
        if self._budget:
            st = np.minimum(st, self._credit)
        lo, hi = np.maximum(self._lower, up - st), np.minimum(self._upper, up + st)
        bad = lo > hi
        v = np.clip(np.clip(up, self._lower, self._upper), up - st, up + st)
        return np.where(bad, v, lo), np.where(bad, v, hi)
