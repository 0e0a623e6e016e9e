"""The adaptive MPC (control/mpc_adaptive.py): recursive least squares and the first move.

Oracles, written here: numpy's ``lstsq`` on the same data, weighted and with the prior as extra rows;
the zero-order hold from scipy's ``cont2discrete``, the plant integrated by scipy's ``solve_ivp``, the
Riccati terminal weight from scipy, and the MPC's quadratic programme in condensed form solved by
scipy's SLSQP (no OSQP, no code of the package).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_discrete_are
from scipy.optimize import minimize
from scipy.signal import cont2discrete

from adaptive_ies.control.mpc import MPCSettings
from adaptive_ies.control.mpc_adaptive import AdaptiveMPC, RecursiveLeastSquares, RLSSettings, rls_settings
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.basis import named_basis
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.sampled import simulate_sampled


@pytest.mark.parametrize("forgetting", [1.0, 0.97])
def test_rls_equals_weighted_least_squares(forgetting):
    rng = np.random.default_rng(3)
    q, p, T, p0 = 5, 2, 60, 10.0
    Xi = rng.normal(size=(T, q))
    Y = Xi @ rng.normal(size=(q, p)) + 0.1 * rng.normal(size=(T, p))
    rls = RecursiveLeastSquares(q, p, forgetting, p0)
    for xi, y in zip(Xi, Y):
        rls.update(xi, y)
    # sum_i lam^(T-1-i) ||y_i - Theta xi_i||^2 + lam^T / p0 ||Theta||^2 as one stacked least-squares problem
    w = np.sqrt(forgetting ** (T - 1 - np.arange(T)))
    rows = np.vstack([w[:, None] * Xi, np.sqrt(forgetting ** T / p0) * np.eye(q)])
    rhs = np.vstack([w[:, None] * Y, np.zeros((q, p))])
    theta = np.linalg.lstsq(rows, rhs, rcond=None)[0].T
    np.testing.assert_allclose(rls.theta, theta, rtol=1e-8, atol=1e-10)
    assert rls.count == T


A = np.array([[-0.2, 1.0], [0.0, -0.5]])
B = np.array([[0.0], [1.0]])
D = np.array([0.05, 0.1])
NOMINAL = LinearModel(A, B, D)
TRUE_A = np.array([[-0.2, 1.0], [-0.1, -0.8]])
TRUE_B = np.array([[0.0], [0.7]])
THETA_NL = np.array([[0.3, -0.2]])  # the matched nonlinearity B theta sin(x)
LIMITS = {"lower": [-1.0], "upper": [1.0], "rate": [0.3]}


def _true_rhs(x, u):
    return TRUE_A @ x + TRUE_B @ u + D + B @ (THETA_NL @ np.sin(x))


def test_first_move_equals_an_independent_qp():
    N, Q, R = 6, np.diag([4.0, 1.0]), np.array([[0.5]])
    settings = MPCSettings(sample_time=1.0, horizon=N, Q=Q, R=R, **LIMITS,
                           solver={"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True})
    basis = named_basis("sin", 2)
    xs, us, p0 = np.array([2.0, 1.0]), np.array([2.0]), 100.0
    # push_rtol = 0: the QP holds the model learned up to this sample, as the oracle's does
    mpc = AdaptiveMPC(NOMINAL, settings, RLSSettings(min_samples=5, initial_covariance=p0, push_rtol=0.0), basis=basis,
                      x_scale=xs, u_scale=us, u0=[0.0])
    # run it on the true plant (with the matched nonlinearity) on an exciting reference
    t = np.arange(30, dtype=float)
    x_ref = np.column_stack([1.0 + 0.8 * np.sin(t / 3.0), 0.3 * np.cos(t / 4.0)])
    u_ref = np.column_stack([0.2 * np.sin(t / 5.0)])
    plant = Plant(LinearModel(TRUE_A, TRUE_B, D), NOMINAL, theta_nl=THETA_NL, basis=basis)
    run = simulate_sampled([plant], [mpc], ReferenceTrajectory(t, x_ref, u_ref), x0=[0.5, 0.0]).runs[0]
    # one more sample by hand: the plant over the last second by scipy, then the move to compare
    u_last = run.u[-1]
    x_now = solve_ivp(lambda _t, z: _true_rhs(z, u_last), (0.0, 1.0), run.x[-1], method="LSODA",
                      rtol=1e-11, atol=1e-12).y[:, -1]
    xr, ur = np.array([1.6, -0.4]), np.array([0.9])
    u_mpc = mpc.step(30.0, x_now, xr, ur, u_applied=u_last)

    # the same estimate by least squares: the nominal model's one-step error in input units
    Ad, BD, *_ = cont2discrete((A, np.column_stack([B, D]), np.eye(2), np.zeros((2, 2))), 1.0, method="zoh")
    Bd, c0 = BD[:, :1], BD[:, 1]
    X = np.vstack([run.x, x_now])
    U = np.vstack([run.u, u_last])
    xi = np.column_stack([X[:-1] / xs, U[:-1] / us, np.sin(X[:-1]), np.ones(len(X) - 1)])
    e = (X[1:] - X[:-1] @ Ad.T - U[:-1] @ Bd.T - c0) @ np.linalg.pinv(Bd).T
    rows = np.vstack([xi, np.eye(xi.shape[1]) / np.sqrt(p0)])
    th = np.linalg.lstsq(rows, np.vstack([e, np.zeros((xi.shape[1], 1))]), rcond=None)[0].T
    np.testing.assert_allclose(mpc.theta, th, rtol=1e-6, atol=1e-9)
    Ad_l = Ad + Bd @ (th[:, 0:2] / xs)
    Bd_l = Bd @ (np.eye(1) + th[:, 2:3] / us)
    c = c0 + Bd @ (th[:, 3:5] @ np.sin(x_now) + th[:, 5])
    u_s = ur + np.linalg.pinv(Bd_l) @ (xr - Ad_l @ xr - Bd_l @ ur - c)  # the model's input to hold xr
    Qf = solve_discrete_are(Ad, Bd, Q, R)

    def cost(v):
        x, J = x_now.copy(), 0.0
        for k in range(N):
            J += (v[k] - u_s[0]) ** 2 * R[0, 0]
            x = Ad_l @ x + Bd_l[:, 0] * v[k] + c
            J += (x - xr) @ (Q if k < N - 1 else Qf) @ (x - xr)
        return J

    rate = [{"type": "ineq", "fun": lambda v: 0.3 - np.diff(np.r_[u_last, v])},
            {"type": "ineq", "fun": lambda v: 0.3 + np.diff(np.r_[u_last, v])}]
    best = minimize(cost, np.clip(np.full(N, u_last[0]), -1, 1), method="SLSQP", bounds=[(-1.0, 1.0)] * N,
                    constraints=rate, options={"ftol": 1e-14, "maxiter": 1000})
    assert best.success
    assert u_mpc[0] == pytest.approx(best.x[0], abs=1e-5)
    # the learned model moved the move: the nominal model's QP would choose another one
    assert mpc.model_updates > 0


def test_settings_refused_with_clear_errors():
    assert rls_settings({"forgetting": 0.99, "regressors": ["basis", "bias"]}) == RLSSettings(
        forgetting=0.99, regressors=("basis", "bias"))
    bad = [({"forget": 1}, "mpc_adaptive.forget: unknown key; allowed keys: regressors"),
           ({"forgetting": 1.5}, "forgetting: must lie in (0, 1]"),
           ({"regressors": ["x", "y"]}, "regressors: give one or more distinct blocks of x, u, basis, bias"),
           ({"regressors": "x"}, "mpc_adaptive.regressors: expected a list of x, u, basis, bias"),
           ({"min_samples": 0}, "min_samples: a whole number of samples >= 1"),
           ({"initial_covariance": -1.0}, "initial_covariance"),
           ({"min_input_gain": True}, "mpc_adaptive.min_input_gain: expected a number"),
           ({"push_rtol": -1e-3}, "push_rtol")]
    for table, words in bad:
        with pytest.raises(ValidationError) as info:
            rls_settings(table)
        assert words in str(info.value), (table, str(info.value))
    with pytest.raises(ValidationError, match="give basis="):
        AdaptiveMPC(NOMINAL, MPCSettings(horizon=3))
    with pytest.raises(ValidationError, match="offset_free=True"):
        AdaptiveMPC(NOMINAL, MPCSettings(horizon=3, offset_free=False), RLSSettings(regressors=("bias",)))
