"""The clairvoyant bound (``optimal``, issue 22 item 1) against independent formulations.

Oracles: hand calculations on a scalar integrator (magnitude and rate limits), and on random small
two-state plants a second linear program written independently of the package: the states
eliminated (dense prediction matrices from one matrix exponential of ``[[A, B, D], [0, 0, 0]]``,
not :func:`~adaptive_ies.control.discrete.zoh`), the absolute errors as an epigraph instead of the
package's split into positive and negative parts, and HiGHS's interior-point method instead of its
simplex.
For the matched nonlinearity: LSODA from each sample of the programme's trajectory (multiple
shooting).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from scipy.optimize import linprog

from adaptive_ies.control.optimal import tracking_bound, weighted_mae
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.actuators import Actuators
from adaptive_ies.models.basis import named_basis
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.models.linear import LinearModel, ghx_model
from adaptive_ies.models.plant import Plant, perturb
from adaptive_ies.studies.optimal import optimal_bound


def _ref(t, x):
    t = np.asarray(t, float)
    x = np.asarray(x, float).reshape(t.size, -1)
    return ReferenceTrajectory(t, x, np.zeros((t.size, 1 if x.shape[1] == 1 else 2)))


def test_integrator_magnitude_limit_by_hand():
    # x' = u, |u| <= 1, x0 = 0, reference 0, 2, 4, 4: errors at least 1, 2, 1 (u = 1, 1, 1 reaches them)
    model = LinearModel(A=[[0.0]], B=[[1.0]], D=[0.0])
    b = tracking_bound(model, _ref([0, 1, 2, 3], [0, 2, 4, 4]), Actuators([-1.0], [1.0]))
    assert b.wmae == pytest.approx((1 + 2 + 1) / 4 / 4, abs=1e-9)  # sum |e| / N / span
    np.testing.assert_allclose(b.mae, [1.0], atol=1e-9)
    np.testing.assert_allclose(b.u[:3, 0], [1.0, 1.0, 1.0], atol=1e-9)


def test_integrator_rate_limit_by_hand():
    # x' = u, |u| <= 10, |du| <= 1 per s; reference 0, 0, 3: x1 = u0, x2 = u0 + u1 <= 2 u0 + 1, so the
    # cost is |u0| + max(0, 2 - 2 u0). Free first input (the sampled loop's convention): least 1 at u0 = 1
    model = LinearModel(A=[[0.0]], B=[[1.0]], D=[0.0])
    act = Actuators([-10.0], [10.0], rate=[1.0])
    ref = _ref([0, 1, 2], [0, 0, 3])
    b = tracking_bound(model, ref, act)
    assert b.wmae == pytest.approx(1 / 3 / 3, abs=1e-9)  # sum |e| / N / span
    np.testing.assert_allclose(b.u[:2, 0], [1.0, 2.0], atol=1e-9)
    # from u_prev = -1 the first input is at most 0: least 2, at u0 = 0, u1 = 1
    b = tracking_bound(model, ref, act, u_prev=[-1.0])
    assert b.wmae == pytest.approx(2 / 3 / 3, abs=1e-9)
    np.testing.assert_allclose(b.u[:2, 0], [0.0, 1.0], atol=1e-9)


def _independent_lp(A, B, D, t, xr, lower, upper, rate, travel=None):
    """The same optimum, condensed: the inputs and an epigraph of the errors, dense, interior point; with
    ``travel``, an epigraph of the moves ``|u_k - u_(k-1)|`` and their sum per input at most the budget."""
    n, m = B.shape
    N = t.size
    K = N - 1
    dt = t[1] - t[0]
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n], M[:n, n:n + m], M[:n, -1] = A * dt, B * dt, D * dt
    F = expm(M)
    Ad, Bd, cd = F[:n, :n], F[:n, n:n + m], F[:n, -1]
    # x_k = Ad^k x0 + sum_{j<k} Ad^(k-1-j) (Bd u_j + cd)
    P = np.zeros((K * n, K * m))
    free = np.zeros(K * n)
    powers = [np.eye(n)]
    for _ in range(K):
        powers.append(Ad @ powers[-1])
    for k in range(1, N):
        free[(k - 1) * n:k * n] = powers[k] @ xr[0] + sum(powers[k - 1 - j] @ cd for j in range(k))
        for j in range(k):
            P[(k - 1) * n:k * n, j * m:(j + 1) * m] = powers[k - 1 - j] @ Bd
    span = np.ptp(xr, axis=0)
    # variables [u (K m), p (K n)], the epigraph -p <= P u + free - xr <= p
    I = np.eye(K * n)
    c = np.r_[np.zeros(K * m), np.tile(1.0 / span, K) / N]
    Dm = (np.eye(K) - np.eye(K, k=-1))[1:]
    R = np.hstack([np.kron(Dm, np.eye(m)), np.zeros(((K - 1) * m, K * n))])
    A_ub = np.vstack([np.hstack([P, -I]), np.hstack([-P, -I]), R, -R])
    b_ub = np.r_[xr[1:].ravel() - free, free - xr[1:].ravel(), np.tile(rate * dt, 2 * (K - 1))]
    bounds = [(lo, hi) for lo, hi in zip(np.tile(lower, K), np.tile(upper, K))] + [(0, None)] * (K * n)
    A_eq = b_eq = None
    if travel is not None:  # variables [u, p, v ((K - 1) m)]: -v <= R u <= v, sum_k v_kj <= travel_j
        nv = (K - 1) * m
        Rm = np.kron(Dm, np.eye(m))
        A_ub = np.vstack([np.hstack([A_ub, np.zeros((A_ub.shape[0], nv))]),
                          np.hstack([Rm, np.zeros((nv, K * n)), -np.eye(nv)]),
                          np.hstack([-Rm, np.zeros((nv, K * n)), -np.eye(nv)]),
                          np.hstack([np.zeros((m, K * m + K * n)), np.tile(np.eye(m), K - 1)])])
        b_ub = np.r_[b_ub, np.zeros(2 * nv), travel]
        c = np.r_[c, np.zeros(nv)]
        bounds = bounds + [(0, None)] * nv
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs-ipm")
    assert res.status == 0
    return res.fun


def _wandering_task(rng, period=(2, 5)):
    """A perturbed GHX, 25 samples, and a reference it cannot follow everywhere: the nominal response to
    inputs that wander past the limits (``period``: their time scales' range [s])."""
    model = perturb(ghx_model(), 1.0 + rng.uniform(0.2, 1.0))
    T = 25
    t = np.arange(T, dtype=float)
    u = np.column_stack([0.5 + 0.6 * np.sin(t / rng.uniform(*period)), 0.5 + 0.3 * np.cos(t / rng.uniform(*period))])
    nom = ghx_model()
    x = np.empty((T, 2))
    x[0] = [0.4 + 0.1 * rng.standard_normal(), 150.0 + 20 * rng.standard_normal()]
    for k in range(T - 1):
        x[k + 1] = x[k] + nom.A @ x[k] + nom.B @ u[k] + nom.D
    lower, upper, rate = np.array([0.0, 0.15]), np.array([1.0, 0.85]), np.array([0.3, 0.05])
    return model, t, x, ReferenceTrajectory(t, x, u), Actuators(lower, upper, rate=rate), (lower, upper, rate)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lp_equals_an_independent_condensed_formulation(seed):
    model, t, x, ref, act, (lower, upper, rate) = _wandering_task(np.random.default_rng(seed))
    b = tracking_bound(model, ref, act)
    want = _independent_lp(model.A, model.B, model.D, t, x, lower, upper, rate)
    assert want > 1e-3  # the limits bind: the test is not about a trivially feasible task
    assert b.wmae == pytest.approx(want, rel=1e-6, abs=1e-9)
    # the solution is what it claims: within the limits, and its trajectory is the exact ZOH response
    assert np.all(b.u >= lower - 1e-9) and np.all(b.u <= upper + 1e-9)
    assert np.all(np.abs(np.diff(b.u, axis=0)) <= rate + 1e-9)
    y = _zoh_lsoda(model, t, b.u, x[0])
    np.testing.assert_allclose(b.x, y, rtol=1e-7, atol=1e-6)
    assert weighted_mae(np.mean(np.abs(y - x), axis=0), np.ptp(x, axis=0)) == pytest.approx(want, rel=1e-5, abs=1e-8)


def _zoh_lsoda(model, t, u, x0, nonlinear=None):
    """Integrate interval by interval with LSODA, each input held over its interval."""
    out = [np.asarray(x0, float)]
    for k in range(t.size - 1):
        f = (lambda s, z, k=k: model.A @ z + model.B @ u[k] + model.D
             + (0.0 if nonlinear is None else nonlinear(z)))
        sol = solve_ivp(f, (t[k], t[k + 1]), out[-1], method="LSODA", rtol=1e-11, atol=1e-11)
        out.append(sol.y[:, -1])
    return np.array(out)


def _matched_task(periods=(4, 6)):
    """The mu = 1.5 GHX with the matched ``0.1 sin(x)``, 30 samples of the nominal response to two
    sinusoidal inputs (``periods``' time scales [s]), and the GHX actuators."""
    nom = ghx_model()
    model = perturb(nom, 1.5)
    theta = 0.1 * np.eye(2)
    plant = Plant(model, nom, theta_nl=theta, basis=named_basis("sin", 2))
    T = 30
    t = np.arange(T, dtype=float)
    u = np.column_stack([0.5 + 0.3 * np.sin(t / periods[0]), 0.5 + 0.2 * np.cos(t / periods[1])])
    x = np.empty((T, 2))
    x[0] = [0.4, 150.0]
    for k in range(T - 1):
        x[k + 1] = x[k] + nom.A @ x[k] + nom.B @ u[k] + nom.D
    ref = ReferenceTrajectory(t, x, u)
    return plant, model, nom, theta, t, x, u, ref, Actuators([0.0, 0.15], [1.0, 0.85], rate=[0.6, 0.1])


def test_matched_nonlinearity_scp_follows_the_plant_and_is_cached(tmp_path):
    plant, model, nom, theta, t, x, u, ref, act = _matched_task()
    T = t.size
    rec, xs, us = optimal_bound(plant, ref, act, cache=tmp_path)
    assert rec["method"] == "scp" and not rec["cached"] and 1 <= len(rec["iterations"]) <= 4
    # multiple shooting, checked by LSODA: from each x_k with u_k held, the plant reaches x_{k+1}
    # to within the stated residual (a share of each state's span)
    span = np.ptp(x, axis=0)
    f = lambda s, z, k: model.A @ z + model.B @ us[k] + model.D + nom.B @ theta @ np.sin(z)  # noqa: E731
    worst = 0.0
    for k in range(T - 1):
        sol = solve_ivp(f, (t[k], t[k + 1]), xs[k], args=(k,), method="LSODA", rtol=1e-11, atol=1e-11)
        worst = max(worst, float(np.max(np.abs(sol.y[:, -1] - xs[k + 1]) / span)))
    assert worst <= rec["residual"] + 1e-7 and rec["residual"] <= 1e-4
    assert rec["wmae"] == pytest.approx(weighted_mae(np.mean(np.abs(xs - x), axis=0), span), rel=1e-9)
    assert np.all(us >= [0.0, 0.15]) and np.all(us <= [1.0, 0.85])
    assert np.all(np.abs(np.diff(us, axis=0)) <= [0.6 + 1e-9, 0.1 + 1e-9])
    # the linear plant's bound with the nonlinearity ignored is a different task: the SCP must not return it
    lin = tracking_bound(model, ref, act)
    assert rec["wmae"] != pytest.approx(lin.wmae, rel=1e-6)
    # the cache returns the same bound without computing; a changed reference is another key
    again, xs2, _ = optimal_bound(plant, ref, act, cache=tmp_path)
    assert again["cached"] and again["wmae"] == rec["wmae"] and np.array_equal(xs, xs2)
    ref2 = ReferenceTrajectory(t, x + [0.0, 1.0], u)
    assert not optimal_bound(plant, ref2, act, cache=tmp_path)[0]["cached"]


def test_bad_input_is_refused_with_a_clear_error():
    model = ghx_model()
    t = np.arange(5, dtype=float)
    ref = ReferenceTrajectory(t, np.column_stack([0.1 * t, 100 + t]), np.full((5, 2), 0.5))
    with pytest.raises(ValidationError, match="lag"):
        tracking_bound(model, ref, Actuators([0, 0.15], [1, 0.85], tau=[2.0, 0.0]))
    plant = Plant(model, model, theta_nl=0.1 * np.eye(2))
    with pytest.raises(ValidationError, match="nonlinearity"):
        tracking_bound(plant, ref, Actuators([0, 0.15], [1, 0.85]))
    flat = ReferenceTrajectory(t, np.column_stack([np.full(5, 0.3), 100 + t]), np.full((5, 2), 0.5))
    with pytest.raises(ValidationError, match="span"):
        tracking_bound(model, flat, Actuators([0, 0.15], [1, 0.85]))
    with pytest.raises(ValidationError, match="disturbance"):
        tracking_bound(model, ref, Actuators([0, 0.15], [1, 0.85]), disturbance=np.zeros((3, 2)))


def test_optimal_bound_and_the_deploy_mpc_refuse_bad_input():
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.studies.deploy import mpc_settings

    model = ghx_model()
    t = np.arange(5, dtype=float)
    ref = ReferenceTrajectory(t, np.column_stack([0.1 * t, 100 + t]), np.full((5, 2), 0.5))
    act = Actuators([0, 0.15], [1, 0.85])
    with pytest.raises(ValidationError, match="Plant"):
        optimal_bound(model, ref, act, cache=False)
    with pytest.raises(ValidationError, match="max_iterations"):
        optimal_bound(Plant.nominal_plant(model), ref, act, cache=False, max_iterations=0)
    with pytest.raises(ValidationError, match="x0"):
        optimal_bound(Plant.nominal_plant(model), ref, act, cache=False, x0=[np.nan, 1.0])
    with pytest.raises(ValidationError, match="span"):
        mpc_settings(ghx_actuators(), [1.0, 0.0])
    with pytest.raises(ValidationError, match="finite magnitude"):
        mpc_settings(Actuators([-np.inf, 0.15], [1, 0.85]), [1.0, 300.0])


@pytest.mark.parametrize("seed", [0, 1])
def test_travel_budget_equals_an_independent_formulation(seed):
    """``travel``: the bound with each input's travel at most a budget, against the condensed LP with an
    epigraph of the moves; the budget binds (the bound rises) and the solution keeps it."""
    model, t, x, ref, act, (lower, upper, rate) = _wandering_task(np.random.default_rng(10 + seed), (1, 3))
    free = tracking_bound(model, ref, act)
    budget = 0.4 * np.sum(np.abs(np.diff(free.u, axis=0)), axis=0)
    b = tracking_bound(model, ref, act, travel=budget)
    want = _independent_lp(model.A, model.B, model.D, t, x, lower, upper, rate, travel=budget)
    assert b.wmae == pytest.approx(want, rel=1e-6, abs=1e-9)
    assert b.wmae > free.wmae * (1 + 1e-3)
    assert np.all(np.sum(np.abs(np.diff(b.u, axis=0)), axis=0) <= budget * (1 + 1e-7) + 1e-9)
    # an infinite budget is none
    assert tracking_bound(model, ref, act, travel=[np.inf, np.inf]).wmae == pytest.approx(free.wmae, rel=1e-9, abs=1e-12)
    with pytest.raises(ValidationError, match="travel"):
        tracking_bound(model, ref, act, travel=[-1.0, 1.0])


def test_travel_budget_in_the_scp_and_its_cache_key(tmp_path):
    """``optimal_bound``'s travel: the sequential programme keeps the budget on the plant's own
    trajectory (multiple shooting), and a budgeted bound is its own cache entry beside the plain one."""
    plant, *_, ref, act = _matched_task((2, 3))
    free, _, uf = optimal_bound(plant, ref, act, cache=tmp_path)
    budget = 0.3 * np.sum(np.abs(np.diff(uf, axis=0)), axis=0)
    rec, _, ub = optimal_bound(plant, ref, act, cache=tmp_path, travel=budget)
    assert not rec["cached"] and rec["travel_budget"] == pytest.approx(budget.tolist())
    assert np.all(np.sum(np.abs(np.diff(ub, axis=0)), axis=0) <= budget * (1 + 1e-7) + 1e-9)
    assert rec["wmae"] > free["wmae"] * (1 + 1e-3) and rec["residual"] <= 1e-4
    assert optimal_bound(plant, ref, act, cache=tmp_path)[0]["cached"]  # the plain entry is still there
    assert optimal_bound(plant, ref, act, cache=tmp_path, travel=budget)[0]["cached"]
