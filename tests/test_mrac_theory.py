"""Properties the theory of spec section 6 guarantees, checked on simulated trajectories."""

import numpy as np
import pytest
from oracle import lqr_gain, lyapunov

from adaptive_ies.exceptions import SimulationDivergedError
from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.control.mrac import MRACSettings, lqr_controller, mrac_controller
from adaptive_ies.models.plant import Plant
from adaptive_ies.simulation.simulate import simulate


def _matched_plant():
    """A 2-state, 2-input plant with symmetric positive-definite Lambda and matched A error."""
    Ar = np.array([[0.0, 1.0], [-1.0, -0.5]])
    Br = np.array([[0.0, 0.3], [1.0, 0.2]])
    Lam = np.array([[0.7, 0.1], [0.1, 0.8]])  # symmetric, positive definite, norm < 1
    A = Ar + Br @ np.array([[0.8, -0.4], [0.3, 0.5]])
    nominal = LinearModel(Ar, Br, np.zeros(2))
    return Plant(LinearModel(A, Br @ Lam, np.zeros(2)), nominal), Lam


def test_lyapunov_function_non_increasing_and_error_decays():
    plant, Lam = _matched_plant()
    tracker = LQRTracker(plant.nominal, 1.0, 1.0)
    gamma = 5.0
    settings = MRACSettings(gamma=gamma, q_lyap=1.0, sigma=0.0, use_basis=False, explicit_d=False)
    ctl = mrac_controller(plant, settings, tracker=tracker)
    t = np.linspace(0.0, 400.0, 4001)
    # persistently exciting command: several frequencies in the feed-forward
    u_ref = np.column_stack([np.sin(0.5 * t) + np.sin(1.3 * t), np.cos(0.7 * t) + 0.5 * np.sin(2.1 * t)])
    x_ref = np.zeros((t.size, 2))
    res = simulate(plant, ctl, t=t, x_ref=x_ref, u_ref=u_ref)
    e = res.x - res.x_r
    # the ideal gains by the matching conditions (B Theta_r = B_r, A + B Theta_x = A_r - B_r K) and P_l
    # by scipy's Riccati and Lyapunov solvers, not the package's design; the adapted blocks are r and x
    Ar, Br, A, B = plant.nominal.A, plant.nominal.B, plant.model.A, plant.model.B
    K = lqr_gain(Ar, Br, 1.0, 1.0)
    ideal = np.hstack([np.linalg.solve(B, Br), np.linalg.solve(B, Ar - Br @ K - A)])
    cols = np.r_[0:2, 4:6]  # [r (2), phi (2, unused), x (2), bias]
    np.testing.assert_array_equal(np.flatnonzero(ctl.adapt_mask), cols)
    tilde = res.theta[:, :, cols] - ideal
    # V = e^T P e + tr(Theta~^T Lambda Gamma^-1 Theta~)  (spec section 6), computed here from the trajectory
    V = np.einsum("ti,ij,tj->t", e, lyapunov(Ar - Br @ K, 1.0), e) + np.einsum("tij,ik,tkj->t", tilde, Lam / gamma, tilde)
    assert V[0] > 0
    assert np.all(np.diff(V) <= 1e-7 * V[0])
    assert V[-1] < 0.5 * V[0]
    early = np.abs(e[: t.size // 10]).max()
    late = np.abs(e[-t.size // 10:]).max()
    assert late < 0.05 * early


def _scalar_with_constant_disturbance(sigma):
    nominal = LinearModel([[-1.0]], [[1.0]], [0.0])
    plant = Plant(LinearModel([[-1.0]], [[1.0]], [1.0]), nominal)  # d = 1, unknown to the nominal model
    tracker = LQRTracker(nominal, 1.0, 1.0)
    settings = MRACSettings(gamma=10.0, q_lyap=1.0, sigma=sigma, use_basis=False, explicit_d=False, initial="nominal")
    ctl = mrac_controller(plant, settings, tracker=tracker)
    t = np.linspace(0.0, 8000.0, 801)
    res = simulate(plant, ctl, t=t, x_ref=np.zeros((t.size, 1)), u_ref=np.zeros((t.size, 1)))
    x_col = ctl.block_slices["x"].start
    return t, res.theta[:, 0, x_col]


def test_constant_disturbance_drifts_without_sigma_and_stays_bounded_with_it():
    t, th0 = _scalar_with_constant_disturbance(0.0)
    k1, k8 = np.searchsorted(t, 1000.0), t.size - 1
    # without leakage theta_x keeps falling (like -t^(1/3)): no sign of settling
    assert np.all(np.diff(th0[k1:]) < 0)
    assert abs(th0[k8]) > 1.6 * abs(th0[k1])
    t, th1 = _scalar_with_constant_disturbance(0.1)
    # with sigma-modification it settles: the second half moves by less than 1 % of its size
    half = t.size // 2
    assert np.ptp(th1[half:]) < 0.01 * np.abs(th1[half:]).max()
    assert np.abs(th1).max() < abs(th0[k8])


def test_unstable_loop_raises_dedicated_error_not_nan():
    nominal = LinearModel([[-1.0]], [[1.0]])
    plant = Plant(LinearModel([[5.0]], [[1.0]]), nominal)  # far from the model: LQR cannot hold it
    tracker = LQRTracker(nominal, 1.0, 1.0)
    t = np.linspace(0.0, 500.0, 501)
    with pytest.raises(SimulationDivergedError, match="diverged at t = ") as exc:
        simulate(plant, lqr_controller(tracker), t=t, x_ref=np.ones((t.size, 1)), u_ref=np.zeros((t.size, 1)))
    assert 0.0 < exc.value.time < 500.0
    assert "unstable" in str(exc.value)
