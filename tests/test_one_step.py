"""The constrained one-step-ahead (adaptive) controller (control/one_step.py).

Oracles, all written here: the one-step linear programme in its own formulation solved by scipy's
HiGHS (``linprog``); the least-squares estimate by ``numpy.linalg.lstsq`` on the whole (weighted,
regularised) batch; the projection's quadratic programme by scipy's SLSQP; and the closed loop
re-implemented sample by sample with scipy's ``cont2discrete`` for the model and the plant and
``linprog`` for the input.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import linprog, minimize
from scipy.signal import cont2discrete

from adaptive_ies.control.one_step import (OneStepController, OneStepSettings, lp2_box, one_step_settings,
                                           project_dominant, reference_move_scale, rls_update)
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.actuators import Actuators
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.sampled import simulate_sampled


def _oracle_lp(G, h, w, band, up, eps, lo, hi):
    """``min sum w_i max(|G_i u - h_i| - band_i, 0) + sum eps_j |u_j - up_j|`` on the box, by HiGHS.

    Variables ``[u, t, sp, sn]``: ``t_i >= G_i u - h_i - band_i``, ``t_i >= h_i - G_i u - band_i``,
    ``t >= 0``, ``u - up = sp - sn`` with ``sp, sn >= 0``.
    """
    n, m = G.shape
    c = np.concatenate([np.zeros(m), w, eps, eps])
    Z = np.zeros((n, m))
    A_ub = np.vstack([np.hstack([G, -np.eye(n), Z, Z]), np.hstack([-G, -np.eye(n), Z, Z])])
    b_ub = np.concatenate([h + band, band - h])
    A_eq = np.hstack([np.eye(m), np.zeros((m, n)), -np.eye(m), np.eye(m)])
    bounds = [(lo[j], hi[j]) for j in range(m)] + [(0, None)] * (n + 2 * m)
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=up, bounds=bounds, method="highs")
    assert res.status == 0, res.message
    return res.x[:m], res.fun


def _cost(G, h, w, band, up, eps, u):
    return float(np.sum(w * np.maximum(np.abs(G @ u - h) - band, 0.0)) + np.sum(eps * np.abs(u - up)))


def _random_problem(rng, case):
    n = int(rng.integers(1, 5))
    G = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-3, 1, size=(n, 1))
    lo = rng.uniform(-2, 1, size=2)
    hi = lo + rng.uniform(0.0, 3.0, size=2)
    up = rng.uniform(lo, hi)
    u_t = rng.uniform(lo - 1, hi + 1)  # the exact-tracking input, in or out of the box
    h = G @ u_t + rng.normal(scale=0.1, size=n) * rng.integers(0, 2)
    w = rng.uniform(0.1, 10.0, size=n)
    band = rng.uniform(0, 0.2, size=n) * rng.integers(0, 2, size=n)
    eps = rng.uniform(0, 1e-3, size=2) * rng.integers(0, 2)
    if case == 1 and n >= 2:  # parallel rows
        G[1] = -2.5 * G[0]
    elif case == 2 and n >= 2:  # coincident lines
        G[1], h[1] = 3.0 * G[0], 3.0 * h[0]
    elif case == 3:  # a zero row and a zero weight
        G[0] = 0.0
        w[-1] = 0.0
    elif case == 4:  # the box collapsed to a segment or a point
        hi[0] = lo[0]
        if rng.integers(0, 2):
            hi[1] = lo[1]
        up = np.clip(up, lo, hi)
    elif case == 5:  # a line through a corner, and a line along an axis
        h[0] = G[0] @ hi
        G[-1] = [0.0, 1.0 + rng.uniform()]
    return G, h, w, band, up, eps, lo, hi


@pytest.mark.parametrize("case", range(6))
def test_closed_form_lp_matches_highs(case):
    rng = np.random.default_rng(2200 + case)
    out = np.zeros(2)
    for _ in range(150):
        G, h, w, band, up, eps, lo, hi = _random_problem(rng, case)
        f = lp2_box(G, h, w, band, up, eps, lo, hi, out)
        _, f_star = _oracle_lp(G, h, w, band, up, eps, lo, hi)
        assert np.all(out >= lo) and np.all(out <= hi)
        assert f == pytest.approx(_cost(G, h, w, band, up, eps, out), rel=1e-12, abs=1e-12)
        assert f <= f_star + 1e-9 * (1.0 + abs(f_star))
        assert f >= f_star - 1e-7 * (1.0 + abs(f_star))  # HiGHS's own tolerance


def test_rls_equals_batch_least_squares():
    """Noise-free data: RLS with forgetting equals the weighted, regularised batch fit."""
    rng = np.random.default_rng(7)
    q, p, N, p0, lam = 5, 2, 60, 50.0, 0.97
    theta_true = rng.normal(size=(p, q))
    Xi = rng.normal(size=(N, q))
    Y = Xi @ theta_true.T
    theta, P = np.zeros((p, q)), p0 * np.eye(q)
    for k in range(N):
        rls_update(theta, P, Xi[k].copy(), Y[k].copy(), lam, 1e12)
    # sum_i lam^(N-1-i) ||y_i - Theta xi_i||^2 + lam^N ||Theta||^2 / p0
    wts = np.sqrt(lam ** (N - 1 - np.arange(N)))
    A = np.vstack([Xi * wts[:, None], np.sqrt(lam ** N / p0) * np.eye(q)])
    b = np.vstack([Y * wts[:, None], np.zeros((q, p))])
    batch = np.linalg.lstsq(A, b, rcond=None)[0].T
    np.testing.assert_allclose(theta, batch, rtol=1e-8, atol=1e-10)
    Pinv = A.T @ A
    np.testing.assert_allclose(P @ Pinv, np.eye(q), atol=1e-7)


def test_rls_covariance_bound():
    rng = np.random.default_rng(8)
    theta, P = np.zeros((1, 3)), 10.0 * np.eye(3)
    for _ in range(500):  # one direction excited only: forgetting grows the others' covariance
        rls_update(theta, P, np.array([1.0, 0.0, 0.0]) * rng.normal(), np.array([0.3]), 0.9, 300.0)
    assert np.trace(P) <= 300.0 * (1 + 1e-12)
    assert np.trace(P) > 250.0  # the bound, not a collapse, is what holds it


@pytest.mark.parametrize("m", [1, 2, 3])
def test_projection_matches_slsqp(m):
    rng = np.random.default_rng(30 + m)
    q, iu, delta = m + 3, 1, 0.1
    for _ in range(30):
        theta = rng.normal(scale=0.8, size=(m, q))
        L = rng.normal(size=(q, q))
        P = L @ L.T + 0.1 * np.eye(q)
        before = theta.copy()
        project_dominant(theta, P, iu, delta)
        Pinv = np.linalg.inv(P)
        for j in range(m):
            def dominance(t, j=j):
                lam = np.eye(m)[j] + t[iu:iu + m]
                return lam[j] - np.sum(np.abs(np.delete(lam, j))) - delta
            t0 = before[j]
            if dominance(t0) >= -1e-12:
                np.testing.assert_array_equal(theta[j], t0)
                continue
            # the polytope as its 2^(m-1) half-spaces, for SLSQP
            cons = []
            for mask in range(1 << (m - 1)):
                sgn = [(-1.0 if (mask >> b) & 1 else 1.0) for b in range(m - 1)]
                def g(t, j=j, sgn=sgn):
                    lam = np.eye(m)[j] + t[iu:iu + m]
                    others = np.delete(lam, j)
                    return lam[j] - np.dot(sgn, others) - delta
                cons.append({"type": "ineq", "fun": g})
            res = minimize(lambda t: (t - t0) @ Pinv @ (t - t0), t0 + 0.0, constraints=cons, method="SLSQP",
                           options={"ftol": 1e-14, "maxiter": 500})
            assert dominance(theta[j]) >= -1e-9
            f_ours = (theta[j] - t0) @ Pinv @ (theta[j] - t0)
            assert f_ours <= res.fun * (1 + 1e-6) + 1e-10


# ------------------------------------------------------------------ closed loop against an oracle
A_C = np.array([[-0.3, 0.1], [0.05, -0.2]])
B_C = np.array([[0.5, 0.1], [-0.2, 0.8]])
D_C = np.array([0.02, -0.01])
NOMINAL = LinearModel(A_C, B_C, D_C)
TRUE = LinearModel(A_C * np.array([[1.0, 1.0], [1.3, 1.0]]), B_C * np.array([[1.0, 1.0], [0.7, 0.75]]),
                   D_C * np.array([1.0, 1.6]))
ACT = Actuators([-1.0, -0.5], [1.0, 1.5], rate=[0.3, 0.2])
SPAN = np.array([1.0, 2.0])


def _disc(model):
    Ad, BD, *_ = cont2discrete((model.A, np.column_stack([model.B, model.D]), np.eye(2), np.zeros((2, 3))), 1.0,
                               method="zoh")
    return Ad, BD[:, :2], BD[:, 2]


def _reference(N=80):
    t = np.arange(N, dtype=float)
    xr = np.column_stack([0.6 * np.sin(0.08 * t), 1.2 * np.cos(0.05 * t) - 0.3 + 0.5 * (t > 40)])
    return ReferenceTrajectory(t, xr, np.zeros((N, 2)))


def _oracle_loop(ref, settings: OneStepSettings, u0, move_scale=None, pole_on_planned=False):
    """The loop re-implemented: scipy's ZOH, the batch least-squares estimate, HiGHS per sample; with a
    rejection window, the sin term's mean over the reference rows ``k - lag .. k + H - 1 - lag`` (the
    first row before the start, the last row held) and the planned deviation of the module docstring;
    with a travel budget, the token bucket of the module docstring (the box's rate limit narrowed to the
    credit), all from their definitions."""
    Ad, Bd, c = _disc(NOMINAL)
    Adt, Bdt, ct = _disc(TRUE)
    us = ACT.upper - ACT.lower
    eps = settings.smoothing / (us if move_scale is None else np.asarray(move_scale, float))
    band = settings.dead_band * SPAN
    x, up = ref.x_ref[0].copy(), np.asarray(u0, float)
    Xi, Y, U = [], [], []
    x_last = None
    delta = np.zeros(2)
    H, N = settings.rejection_window, ref.t.size
    lag = settings.rejection_lag
    cap = settings.budget_size * us
    credit, uff_last = cap.copy(), None
    alpha = settings.error_pole
    for k in range(ref.t.size):
        planned = delta.copy()  # delta_k: the deviation planned for x_k
        if settings.travel_budget:
            uff = np.linalg.solve(Bd, ref.x_ref[min(k + 1, N - 1)] - Ad @ ref.x_ref[k] - c)
            if uff_last is not None:
                credit = np.minimum(credit, cap) + settings.travel_budget * np.abs(uff - uff_last)
            uff_last = uff
        sin = "sin" in settings.regressors  # the order x, u, [sin], bias
        if settings.adapt and x_last is not None:
            Xi.append(np.concatenate([x_last / SPAN, up / us] + ([np.sin(x_last)] if sin else []) + [[1.0]]))
            Y.append(np.linalg.solve(Bd, x - Ad @ x_last - Bd @ up - c) / us)
        G, h0 = Bd.copy(), Ad @ x + c
        if settings.adapt and len(Xi) >= settings.min_samples:
            q = len(Xi[0])
            Xa = np.vstack([np.array(Xi), np.eye(q) / np.sqrt(settings.initial_covariance)])
            Ya = np.vstack([np.array(Y), np.zeros((q, 2))])
            th = np.linalg.lstsq(Xa, Ya, rcond=None)[0].T
            s0 = th[:, :2] @ (x / SPAN) + th[:, -1] + (th[:, 4:6] @ np.sin(x) if sin else 0.0)
            h0 = h0 + Bd @ (us * s0)
            G = Bd @ np.diag(us) @ (np.eye(2) + th[:, 2:4]) @ np.diag(1 / us)
            if H:
                mean = np.mean([np.sin(ref.x_ref[min(max(k + j - lag, 0), N - 1)]) for j in range(H)], axis=0)
                delta = settings.deviation_leak * (Ad @ delta + Bd @ (us * (th[:, 4:6] @ (np.sin(x) - mean))))
        # the error pole acts on the unplanned error x_k - r_k - delta_k (pole_on_planned: on x_k - r_k)
        unplanned = x - ref.x_ref[k] - (0.0 if pole_on_planned else planned)
        r = ref.x_ref[min(k + 1, ref.t.size - 1)] + delta + alpha * unplanned
        step = np.minimum(ACT.rate, credit) if settings.travel_budget else ACT.rate
        lo = np.maximum(ACT.lower, up - step)
        hi = np.minimum(ACT.upper, up + step)
        u, _ = _oracle_lp(G, r - h0, 1 / SPAN, band, up, eps, lo, hi)
        credit = np.maximum(credit - np.abs(u - up), 0.0)
        U.append(u)
        x_last = x
        x = Adt @ x + Bdt @ u + ct
        up = u
    return np.array(U)


@pytest.mark.parametrize("adapt,band,regs", [(False, 0.0, ()), (True, 0.0, ("x", "u", "bias")),
                                             (True, 0.0, ("x", "u", "sin", "bias")), (False, 0.01, ())])
def test_closed_loop_matches_linprog_oracle(adapt, band, regs):
    ref = _reference()
    settings = OneStepSettings(adapt=adapt, dead_band=band, smoothing=1e-3, min_samples=6,
                               **({"regressors": regs} if regs else {}))
    u0 = np.array([0.0, 0.5])
    ctl = OneStepController(NOMINAL, ACT, settings, span=SPAN, u0=u0)
    plant = Plant(TRUE, NOMINAL)
    res = simulate_sampled([plant], [ctl], ref, actuators=ACT)
    U = _oracle_loop(ref, settings, u0)
    assert ctl.projections == 0  # the oracle has no projection: it must not have acted
    np.testing.assert_allclose(res.runs[0].u, U, atol=2e-6)
    # the sampled loop records the estimate at every sample (record_theta): its last is the controller's
    np.testing.assert_array_equal(res.runs[0].theta[-1], ctl.theta)
    assert res.runs[0].theta.shape == (ref.t.size, *ctl.theta.shape)
    if adapt:  # the learned input gain moved most of the way from the nominal one to the plant's
        Lam = np.linalg.solve(_disc(NOMINAL)[1] @ np.diag(ACT.upper - ACT.lower),
                              _disc(TRUE)[1] @ np.diag(ACT.upper - ACT.lower))
        assert np.linalg.norm(ctl.input_gain - Lam) < 0.2 * np.linalg.norm(np.eye(2) - Lam)


def test_move_scale_prices_each_input_in_the_dead_band():
    """``move_scale``: with a dead band the tie-break decides which input takes up the flat region's moves;
    the loop against the oracle's HiGHS with ``eps_j = smoothing / move_scale_j``, and a dear input 0
    (scale 0.05 against 5) travels less than with the ranges' scales while input 1 travels more."""
    ref = _reference()
    settings = OneStepSettings(adapt=False, dead_band=0.05, smoothing=1e-3)
    u0 = np.array([0.0, 0.5])
    scale = np.array([0.05, 5.0])
    ctls = [OneStepController(NOMINAL, ACT, settings, span=SPAN, u0=u0, move_scale=s) for s in (scale, None)]
    res = simulate_sampled([Plant(TRUE, NOMINAL)] * 2, ctls, ref, actuators=ACT)
    np.testing.assert_allclose(res.runs[0].u, _oracle_loop(ref, settings, u0, move_scale=scale), atol=2e-6)
    np.testing.assert_allclose(res.runs[1].u, _oracle_loop(ref, settings, u0), atol=2e-6)
    tv = [np.abs(np.diff(r.u, axis=0)).sum(axis=0) for r in res.runs]
    assert tv[0][0] < 0.8 * tv[1][0] and tv[0][1] > tv[1][1]
    for bad in ([0.0, 1.0], [1.0, np.inf], [1.0]):
        with pytest.raises(ValidationError, match="move_scale"):
            OneStepController(NOMINAL, ACT, settings, span=SPAN, u0=u0, move_scale=bad)
    # from a reference input: its travel per input, at least 1 % of the range
    u_ref = np.column_stack([np.zeros(6), [0.0, 0.2, 0.1, 0.4, 0.4, 0.0]])
    np.testing.assert_allclose(reference_move_scale(u_ref, ACT), [0.02, 0.2 + 0.1 + 0.3 + 0.4])
    with pytest.raises(ValidationError, match="does not move"):
        reference_move_scale(u_ref, Actuators([-np.inf, 0.0], [np.inf, 1.0], rate=[1.0, 1.0]))


@pytest.mark.parametrize("H,leak,lag", [(7, 0.9, 0), (25, 0.5, 0), (9, 0.9, 4), (25, 0.7, 24)])
def test_rejection_window_matches_oracle(H, leak, lag):
    """The frequency-selective rejection (window mean, planned deviation, the ring buffer's sums, the
    preview's end, a window reaching into the past) against the oracle's direct definitions; it
    changes the inputs (not a no-op)."""
    ref = _reference()
    base = OneStepSettings(regressors=("x", "u", "sin", "bias"), smoothing=1e-3, min_samples=6)
    settings = OneStepSettings(**{**base.__dict__, "rejection_window": H, "deviation_leak": leak,
                                  "rejection_lag": lag})
    u0 = np.array([0.0, 0.5])
    ctls = [OneStepController(NOMINAL, ACT, s, span=SPAN, u0=u0) for s in (settings, base)]
    assert ctls[0].N == H - lag and ctls[1].N == 1
    res = simulate_sampled([Plant(TRUE, NOMINAL)] * 2, ctls, ref, actuators=ACT)
    U = _oracle_loop(ref, settings, u0)
    np.testing.assert_allclose(res.runs[0].u, U, atol=2e-6)
    assert np.max(np.abs(res.runs[0].u - res.runs[1].u)) > 1e-3


def test_error_pole_acts_on_the_unplanned_error():
    """``error_pole`` with a rejection window: the target is ``r_{k+1} + delta_{k+1} + alpha (x_k - r_k -
    delta_k)``, so the deviation the law plans is not fed back as an error to correct (against the
    oracle; the old rule, ``alpha (x_k - r_k)``, gives other inputs, so the test tells them apart); and
    without a window it is ``r_{k+1} + alpha (x_k - r_k)``."""
    ref = _reference()
    u0 = np.array([0.0, 0.5])
    base = OneStepSettings(regressors=("x", "u", "sin", "bias"), smoothing=1e-3, min_samples=6, error_pole=0.7)
    for s in (replace(base, rejection_window=9, rejection_lag=4, deviation_leak=0.9), base):
        ctl = OneStepController(NOMINAL, ACT, s, span=SPAN, u0=u0)
        res = simulate_sampled([Plant(TRUE, NOMINAL)], [ctl], ref, actuators=ACT)
        np.testing.assert_allclose(res.runs[0].u, _oracle_loop(ref, s, u0), atol=2e-6)
        if s.rejection_window:
            old = _oracle_loop(ref, s, u0, pole_on_planned=True)
            assert np.max(np.abs(res.runs[0].u - old)) > 1e-3


def test_rejection_window_settings_are_checked():
    assert one_step_settings({"rejection_window": 30, "deviation_leak": 0.95,
                              "regressors": ["x", "u", "sin", "bias"]}).rejection_window == 30
    for table, match in [({"rejection_window": -1, "regressors": ["x", "u", "sin"]}, "rejection_window"),
                         ({"rejection_window": 2.5, "regressors": ["x", "u", "sin"]}, "rejection_window"),
                         ({"rejection_window": 10}, "sin"),
                         ({"rejection_window": 10, "adapt": False, "regressors": ["sin"]}, "adapt"),
                         ({"deviation_leak": 1.0}, "deviation_leak"), ({"deviation_leak": -0.1}, "deviation_leak"),
                         ({"rejection_lag": 3}, "below rejection_window"),
                         ({"rejection_window": 10, "rejection_lag": 10, "regressors": ["x", "u", "sin"]},
                          "below rejection_window"),
                         ({"rejection_window": 10, "rejection_lag": -1, "regressors": ["x", "u", "sin"]}, "rejection_lag"),
                         ({"rejection_window": 10, "rejection_lag": 2.0, "regressors": ["x", "u", "sin"]}, "rejection_lag"),
                         ({"travel_budget": -1.0}, "travel_budget"), ({"travel_budget": np.inf}, "travel_budget"),
                         ({"budget_size": 0.0}, "budget_size"), ({"budget_size": "a"}, "budget_size")]:
        with pytest.raises(ValidationError, match=match):
            one_step_settings(table)


def test_three_inputs_use_highs():
    """Three inputs: the programme goes to HiGHS; the input equals the oracle's on one sample."""
    A = -0.2 * np.eye(2)
    B = np.array([[1.0, 0.2, -0.3], [0.1, 0.7, 0.4]])
    model = LinearModel(A, B, np.zeros(2))
    act = Actuators([-1, -1, -1], [1, 1, 1], rate=[0.5, 0.5, 0.5])
    ctl = OneStepController(model, act, OneStepSettings(adapt=False, smoothing=1e-3), u0=np.zeros(3))
    x, r = np.array([0.1, -0.2]), np.array([0.4, 0.3])
    u = ctl.step(0.0, x, np.vstack([x, r]), np.zeros(3))
    Ad, BD, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 3))), 1.0, method="zoh")
    want, _ = _oracle_lp(BD, r - Ad @ x, np.ones(2), np.zeros(2), np.zeros(3), np.full(3, 1e-3 / 2),
                         np.full(3, -0.5), np.full(3, 0.5))
    np.testing.assert_allclose(u, want, atol=1e-7)


def test_bad_input_is_refused():
    ctl = OneStepController(NOMINAL, ACT, OneStepSettings(), span=SPAN, u0=[0.0, 0.0])
    with pytest.raises(ValidationError, match="finite"):
        ctl.step(0.0, [np.nan, 0.0], [0.0, 0.0])
    with pytest.raises(ValidationError, match="shape"):
        ctl.step(0.0, [0.0, 0.0, 0.0], [0.0, 0.0])
    ctl.step(1.0, [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValidationError, match="backwards"):
        ctl.step(0.5, [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValidationError, match="unknown key"):
        one_step_settings({"forgeting": 0.99})
    with pytest.raises(ValidationError, match="forgetting"):
        one_step_settings({"forgetting": 1.5})
    with pytest.raises(ValidationError, match="'u' block"):
        one_step_settings({"regressors": ["x", "bias"]})
    with pytest.raises(ValidationError, match="finite range or a finite rate"):
        OneStepController(NOMINAL, Actuators([-np.inf, 0], [np.inf, 1]), u0=[0, 0])
    assert one_step_settings({"dead_band": 0.001, "adapt": False}) == OneStepSettings(dead_band=0.001, adapt=False)


def test_move_penalty_at_the_error_slopes_matches_highs():
    """The move penalty as a real trade-off, not a tie-break: ``eps_j`` drawn around each input's
    error slope ``sum_i w_i |G_ij|`` (0.1x to 3x), so the optimum is often to hold an input or to
    move one alone; the closed form against HiGHS on its own formulation."""
    rng = np.random.default_rng(2290)
    out = np.zeros(2)
    held = 0
    for _ in range(300):
        G, h, w, band, up, _, lo, hi = _random_problem(rng, 0)
        slope = (w[:, None] * np.abs(G)).sum(axis=0)
        eps = slope * rng.uniform(0.1, 3.0, size=2)
        f = lp2_box(G, h, w, band, up, eps, lo, hi, out)
        _, f_star = _oracle_lp(G, h, w, band, up, eps, lo, hi)
        assert np.all(out >= lo) and np.all(out <= hi)
        assert f == pytest.approx(_cost(G, h, w, band, up, eps, out), rel=1e-12, abs=1e-12)
        assert f_star - 1e-7 * (1.0 + abs(f_star)) <= f <= f_star + 1e-9 * (1.0 + abs(f_star))
        held += int(np.any(out == up))
    assert held > 30  # the regime the test is for: the penalty holds an input at many draws


@pytest.mark.parametrize("window", [0, 12])
def test_compiled_replay_takes_the_closed_loop_path(window):
    """The compiled replay of a run (the compute figure of the deploy study) steps the same law: replayed
    through a fresh controller's arrays, its last command is the closed loop's last command, and the
    controller it was given is left unstepped (with a rejection window: the replay's preview too)."""
    ref = _reference()
    settings = OneStepSettings(adapt=True, regressors=("x", "u", "sin", "bias"), min_samples=6,
                               rejection_window=window)
    u0 = np.array([0.0, 0.5])
    ctl = OneStepController(NOMINAL, ACT, settings, span=SPAN, u0=u0)
    run = simulate_sampled([Plant(TRUE, NOMINAL)], [ctl], ref, actuators=ACT).runs[0]
    fresh = OneStepController(NOMINAL, ACT, settings, span=SPAN, u0=u0)
    before = fresh._F.copy()
    sec = fresh.compiled_step_seconds(run.t, run.x, ref.x_ref, run.u, repeats=2)
    assert 0.0 < sec < 1.0
    np.testing.assert_array_equal(fresh._F, before)
    from adaptive_ies.control.one_step import _I_OFF, _OUT, _replay

    F, iv = fresh._F.copy(), fresh._iv.copy()
    assert _replay(run.t, run.x, ref.x_ref, run.u, F, iv) == ref.t.size
    at = int(iv[_I_OFF + _OUT])
    np.testing.assert_allclose(F[at, :2], run.u[-1], atol=1e-12)  # the command: its field's row
    with pytest.raises(ValidationError, match="shapes|got"):
        fresh.compiled_step_seconds(run.t, run.x[:-1], ref.x_ref, run.u)


def _travel_bound(ref, settings):
    """``b us + c sum_k |u_ff,k - u_ff,k-1|`` after each sample, ``u_ff`` the nominal model's inverse of
    the reference by scipy's ZOH (the budget's guarantee, from its definition)."""
    Ad, Bd, c = _disc(NOMINAL)
    N = ref.t.size
    uff = np.array([np.linalg.solve(Bd, ref.x_ref[min(k + 1, N - 1)] - Ad @ ref.x_ref[k] - c) for k in range(N)])
    acc = np.vstack([np.zeros((1, 2)), np.cumsum(np.abs(np.diff(uff, axis=0)), axis=0)])
    return settings.budget_size * (ACT.upper - ACT.lower) + settings.travel_budget * acc


@pytest.mark.parametrize("budget,lag", [(1.5, 0), (0.5, 4)])
def test_travel_budget_matches_oracle_and_holds(budget, lag):
    """The travel budget against the oracle loop's token bucket; the travel recomputed from the applied
    inputs (from ``u0``) stays within ``b us + c TV(u_ff)`` at every sample, and the budget binds
    (the run without it travels more, so the test is not of a slack constraint)."""
    ref = _reference()
    base = OneStepSettings(regressors=("x", "u", "sin", "bias"), smoothing=1e-3, min_samples=6,
                           rejection_window=9 if lag else 0, rejection_lag=lag)
    settings = OneStepSettings(**{**base.__dict__, "travel_budget": budget, "budget_size": 0.02})
    u0 = np.array([0.0, 0.5])
    ctls = [OneStepController(NOMINAL, ACT, s, span=SPAN, u0=u0) for s in (settings, base)]
    res = simulate_sampled([Plant(TRUE, NOMINAL)] * 2, ctls, ref, actuators=ACT)
    U = _oracle_loop(ref, settings, u0)
    np.testing.assert_allclose(res.runs[0].u, U, atol=2e-6)
    spent = np.cumsum(np.abs(np.diff(np.vstack([u0, res.runs[0].u]), axis=0)), axis=0)
    assert np.all(spent <= _travel_bound(ref, settings) + 1e-9)
    free = np.abs(np.diff(np.vstack([u0, res.runs[1].u]), axis=0)).sum(axis=0)
    assert np.any(free > spent[-1] * 1.05)
    assert np.all(ctls[0].credit >= 0.0)


def test_travel_budget_box_on_highs_path():
    """Three inputs (HiGHS): the second sample's box is the rate limit narrowed to the credit left by the
    first move plus the accrual, against the oracle programme on that box."""
    A = -0.2 * np.eye(2)
    B = np.array([[1.0, 0.2, -0.3], [0.1, 0.7, 0.4]])
    model = LinearModel(A, B, np.zeros(2))
    act = Actuators([-1, -1, -1], [1, 1, 1], rate=[0.5, 0.5, 0.5])
    s = OneStepSettings(adapt=False, smoothing=1e-3, travel_budget=2.0, budget_size=0.05)
    ctl = OneStepController(model, act, s, u0=np.zeros(3))
    Ad, BD, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 3))), 1.0, method="zoh")
    R = np.array([[0.0, 0.0], [0.4, 0.3], [0.45, 0.2]])
    x = np.array([0.1, -0.2])
    u1 = ctl.step(0.0, x, R[:2])
    cap = 0.05 * 2.0
    want1, _ = _oracle_lp(BD, R[1] - Ad @ x, np.ones(2), np.zeros(2), np.zeros(3), np.full(3, 1e-3 / 2),
                          np.full(3, -cap), np.full(3, cap))
    np.testing.assert_allclose(u1, want1, atol=1e-7)
    pinv = np.linalg.pinv(BD)
    uff0, uff1 = pinv @ (R[1] - Ad @ R[0]), pinv @ (R[2] - Ad @ R[1])
    credit = np.minimum(cap - np.abs(u1), cap) + 2.0 * np.abs(uff1 - uff0)
    np.testing.assert_allclose(ctl.credit, cap - np.abs(u1), atol=1e-12)
    x2 = Ad @ x + BD @ u1
    u2 = ctl.step(1.0, x2, R[1:3])
    st = np.minimum(0.5, credit)
    want2, _ = _oracle_lp(BD, R[2] - Ad @ x2, np.ones(2), np.zeros(2), u1, np.full(3, 1e-3 / 2),
                          np.maximum(-1, u1 - st), np.minimum(1, u1 + st))
    np.testing.assert_allclose(u2, want2, atol=1e-7)
    assert np.all(np.abs(u2 - u1) <= credit + 1e-12)
