"""Property-based tests (hypothesis) on random stable plants with matched uncertainty."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.control.mrac import MRACSettings, mrac_controller
from adaptive_ies.models.plant import Plant
from adaptive_ies.simulation.simulate import simulate

from oracle import lqr_gain, lyapunov, oracle_run

FAST = settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


@st.composite
def matched_plants(draw):
    """A random Hurwitz nominal (A_r, B_r) with n in 1..5, m in 1..n, and a matched true plant."""
    n = draw(st.integers(1, 5))
    m = draw(st.integers(1, n))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    Ar = M - (np.max(np.linalg.eigvals(M).real) + rng.uniform(0.5, 2.0)) * np.eye(n)
    Br = rng.normal(size=(n, m))
    Br[:m, :m] += 2.0 * np.eye(m)  # well-conditioned columns
    lam = np.diag(rng.uniform(0.6, 1.0, m))  # Lambda SPD, ||Lambda|| <= 1 (Assumption 2)
    dA = Br @ rng.normal(scale=0.3, size=(m, n))  # matched model error
    true = LinearModel(Ar + dA, Br @ lam, np.zeros(n))
    nominal = LinearModel(Ar, Br, np.zeros(n))
    theta = rng.normal(scale=0.2, size=(m, n))
    return nominal, true, theta, rng


def _design(nominal, true, theta, sigma=0.0, disturbance=None):
    plant = Plant(true, nominal, theta_nl=theta, disturbance=disturbance)
    tracker = LQRTracker(nominal, 1.0, 1.0)
    ctl = mrac_controller(plant, MRACSettings(gamma=2.0, q_lyap=1.0, sigma=sigma, initial="nominal"), tracker=tracker)
    return plant, tracker, ctl


@FAST
@given(matched_plants())
def test_lyapunov_non_increasing_and_error_decays(case):
    nominal, true, theta, rng = case
    n = nominal.n_states
    plant, tracker, ctl = _design(nominal, true, theta)
    t = np.linspace(0.0, 30.0, 301)
    x0 = rng.uniform(-1, 1, n)
    res = simulate(plant, ctl, t=t, x_ref=np.zeros(n), u_ref=np.zeros(plant.n_inputs), x0=x0)
    # V = e^T P e + tr(Theta~^T Lambda Gamma^-1 Theta~) with the ideal Theta over the adapting blocks
    # the ideal gains by the matching conditions and P_l by scipy, not the package's design:
    # B Theta_r = B_r, A + B Theta_x = A_r - B_r K, Theta_phi = -Lambda^-1 theta over [r, phi, x]
    lam = np.linalg.solve(nominal.B.T @ nominal.B, nominal.B.T @ true.B)
    K = lqr_gain(nominal.A, nominal.B, 1.0, 1.0)
    Bp = np.linalg.pinv(true.B)
    ideal = np.hstack([Bp @ nominal.B, -np.linalg.solve(lam, theta), Bp @ (nominal.A - nominal.B @ K - true.A)])
    P_l = lyapunov(nominal.A - nominal.B @ K, 1.0)
    m = nominal.n_inputs
    e = res.x - res.x_r
    V = []
    gamma_inv = np.eye(m) / 2.0  # Gamma = 2 I
    for k in range(t.size):
        tt = res.theta[k][:, :ideal.shape[1]] - ideal  # the bias column (not adapted) is last
        V.append(e[k] @ P_l @ e[k] + np.trace(tt.T @ lam @ gamma_inv @ tt))
    V = np.array(V)
    assert np.all(np.diff(V) <= 1e-6 * max(1.0, V[0]))
    err = np.linalg.norm(e, axis=1)
    assert err[-1] <= max(1e-3, 0.5 * np.max(err))


@FAST
@given(matched_plants())
def test_sigma_keeps_estimates_bounded_under_disturbance(case):
    nominal, true, theta, rng = case
    n, m = nominal.n_states, nominal.n_inputs
    amp = rng.uniform(0.1, 1.0, m)
    plant, tracker, ctl = _design(nominal, true, theta, sigma=0.5, disturbance=lambda tt: amp * np.sign(np.sin(0.7 * tt)))
    t = np.linspace(0.0, 60.0, 601)
    res = simulate(plant, ctl, t=t, x_ref=np.zeros(n), u_ref=np.zeros(m), x0=np.ones(n))
    norms = np.linalg.norm(res.theta.reshape(t.size, -1), axis=1)
    assert np.all(np.isfinite(norms))
    # after the transient the estimates stop growing: the second half stays within the first's envelope
    half = t.size // 2
    assert norms[half:].max() <= 1.5 * norms[:half].max() + 1.0


@FAST
@given(matched_plants())
def test_simulator_agrees_with_stiff_reference_solver(case):
    nominal, true, theta, rng = case
    n, m = nominal.n_states, nominal.n_inputs
    plant, tracker, ctl = _design(nominal, true, theta)
    t = np.linspace(0.0, 10.0, 101)
    x_ref = np.column_stack([np.sin(t / (j + 1)) for j in range(n)])
    u_ref = np.zeros((t.size, m))
    res = simulate(plant, ctl, t=t, x_ref=x_ref, u_ref=u_ref)
    # the design from scipy (Riccati, Lyapunov); the oracle's default Theta(0) is the nominal [I, 0, -K]
    K = lqr_gain(nominal.A, nominal.B, 1.0, 1.0)
    _, xo, xro, uo, _ = oracle_run(true.A, true.B, true.D, nominal.A, nominal.B, nominal.D, K, t, x_ref, u_ref,
                                   theta_lr=theta, gamma=2.0, P_l=lyapunov(nominal.A - nominal.B @ K, 1.0))
    scale = max(1.0, np.max(np.abs(xo)))
    assert np.max(np.abs(res.x - xo)) <= 1e-5 * scale
