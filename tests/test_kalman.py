"""The steady-state Kalman filter (issue 22, item 4) against python-control and the filter's theory."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.linalg import expm

from adaptive_ies.control.kalman import SteadyStateKalman
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.estimated import Estimated
from adaptive_ies.online.sampled import simulate_sampled

Q_STD, R_STD = np.array([2e-4, 0.05]), np.array([0.004, 1.5])


def _discrete(m, dt=1.0):
    n = m.n_states
    M = expm(np.block([[m.A, np.column_stack([m.B, m.D])], [np.zeros((3, n + 3))]]) * dt)
    return M[:n, :n], M[:n, n:n + 2], M[:n, n + 2]


def test_gain_and_covariance_equal_python_control_dlqe():
    m = ghx_model()
    kf = SteadyStateKalman(m, 1.0, Q_STD, R_STD)
    Ad, Bd, dd = _discrete(m)
    np.testing.assert_allclose(kf.Ad, Ad, rtol=1e-10)
    np.testing.assert_allclose(kf.dd, dd, rtol=1e-9)
    L, P, _ = control.dlqe(Ad, np.eye(2), np.eye(2), np.diag(Q_STD ** 2), np.diag(R_STD ** 2))
    np.testing.assert_allclose(kf.P, P, rtol=1e-7)
    np.testing.assert_allclose(Ad @ kf.K, L, rtol=1e-7, atol=1e-12)  # dlqe's is the predictor's gain


def test_estimate_error_has_the_filters_a_posteriori_covariance():
    """On the model itself with white process and measurement noise, the estimate's error covariance
    is ``P - P (P + R)^-1 P`` (the filter's theory, written here), and smaller than the measurement's."""
    m = ghx_model()
    kf = SteadyStateKalman(m, 1.0, Q_STD, R_STD)
    Ad, Bd, dd = _discrete(m)
    rng = np.random.default_rng(4)
    T = 60000
    x = np.linalg.solve(np.eye(2) - Ad, Bd @ [0.5, 0.5] + dd)
    errs = []
    for k in range(T):
        u = np.array([0.5 + 0.2 * np.sin(k / 300), 0.5])
        y = x + R_STD * rng.standard_normal(2)
        xh = kf.update(y, None if k == 0 else u_prev)
        if k > 1000:
            errs.append(xh - x)
        x = Ad @ x + Bd @ u + dd + Q_STD * rng.standard_normal(2)
        u_prev = u
    P = kf.P
    post = P - P @ np.linalg.solve(P + np.diag(R_STD ** 2), P)
    cov = np.cov(np.array(errs).T)
    np.testing.assert_allclose(np.diag(cov), np.diag(post), rtol=0.08)
    assert np.all(np.diag(cov) < R_STD ** 2)


def test_estimated_controller_in_the_sampled_loop_equals_a_hand_written_filter_loop():
    """``Estimated`` through simulate_sampled against the exact ZOH loop with the filter written here
    from python-control's Riccati solution (the controller sees the estimate, the plant is noise-free)."""
    m = ghx_model()
    t = np.arange(200.0)
    Ad, Bd, dd = _discrete(m)
    ur = np.column_stack([0.5 + 0.1 * np.sin(t / 40), 0.5 + 0.05 * np.cos(t / 60)])
    xr = np.column_stack([0.4 + 0.05 * np.sin(t / 30), 100 + 10 * np.cos(t / 50)])
    noise = np.random.default_rng(5).standard_normal((t.size, 2)) * R_STD
    G = np.array([[1.0, 0.004], [0.5, 0.004]])

    class Feedback:
        def step(self, t, x, x_ref, u_ref):
            return u_ref - G @ (x - x_ref)

    est = Estimated(Feedback(), SteadyStateKalman(m, 1.0, 0.1 * R_STD, R_STD))
    run = simulate_sampled([Plant.nominal_plant(m)], [est], ReferenceTrajectory(t, xr, ur), measurement_noise=noise).runs[0]
    assert run.controller.endswith("+kalman")
    _, P, _ = control.dlqe(Ad, np.eye(2), np.eye(2), np.diag((0.1 * R_STD) ** 2), np.diag(R_STD ** 2))
    K = P @ np.linalg.inv(P + np.diag(R_STD ** 2))
    x, xh, u = xr[0].copy(), None, None
    for k in range(t.size):
        y = x + noise[k]
        xh = y if xh is None else (Ad @ xh + Bd @ u + dd) + K @ (y - (Ad @ xh + Bd @ u + dd))
        u = ur[k] - G @ (xh - xr[k])
        np.testing.assert_allclose(run.x[k], x, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(run.u[k], u, rtol=1e-8, atol=1e-9)
        x = Ad @ x + Bd @ u + dd


@pytest.mark.parametrize("q, r, words", [([0.1, 0.1], [0.0, 1.0], "measurement_std > 0"),
                                          ([-1.0, 0.1], [1.0, 1.0], "process_std must be >= 0")])
def test_bad_noise_levels_are_refused(q, r, words):
    with pytest.raises(ValidationError, match=words):
        SteadyStateKalman(ghx_model(), 1.0, q, r)
