"""The MPC baseline against independent oracles: python-control's discrete LQR, the reference itself
(exact and offset-free tracking), and the actuator limits it must never break."""

import control
import numpy as np
import pytest

from adaptive_ies.control.mpc import MPCController, MPCSettings
from adaptive_ies.control.zoh_loop import simulate_zoh
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.linear import LinearModel, ghx_model
from adaptive_ies.models.plant import perturb

TIGHT = {"eps_abs": 1e-11, "eps_rel": 1e-11, "max_iter": 200000, "polishing": True}
GHX_LIMITS = {"lower": [0.0, 0.15], "upper": [1.0, 0.85], "rate": [0.02, 0.01]}


def _dlqr(model, Ts, Q, R):
    """python-control: its own ZOH discretisation and its own discrete Riccati solver."""
    sysd = control.c2d(control.ss(model.A, model.B, np.eye(model.n_states), 0), Ts, method="zoh")
    K, _, _ = control.dlqr(sysd.A, sysd.B, Q, R)
    return K


@pytest.mark.parametrize("offset_free", [False, True])
def test_unconstrained_long_horizon_mpc_equals_dlqr_small_case(offset_free):
    # damped oscillator, one input; (x_ref, u_ref) = ([1, 0], 2) is an equilibrium of dx/dt = A x + B u
    model = LinearModel([[0.0, 1.0], [-2.0, -0.5]], [[0.0], [1.0]])
    Ts, Q, R = 0.1, np.diag([1.0, 0.1]), np.array([[0.5]])
    mpc = MPCController(model, MPCSettings(sample_time=Ts, horizon=400, Q=Q, R=R, terminal="stage",
                                           offset_free=offset_free, solver=TIGHT))
    K = _dlqr(model, Ts, Q, R)
    x_ref, u_ref = np.array([1.0, 0.0]), np.array([2.0])
    x = np.array([0.3, -0.4])
    u = mpc.step(0.0, x, x_ref, u_ref)
    assert mpc.last_status == "solved"
    np.testing.assert_allclose(u, -K @ (x - x_ref) + u_ref, rtol=0, atol=1e-6)


def test_ghx_mpc_with_riccati_terminal_weight_equals_dlqr_at_n60():
    m = ghx_model()
    K = _dlqr(m, 1.0, 10 * np.eye(2), 1000 * np.eye(2))
    # an equilibrium of the continuous model is one of its ZOH discretisation
    x_ref = np.array([0.35, 120.0])
    u_ref = np.linalg.solve(m.B, -(m.A @ x_ref + m.D))
    rng = np.random.default_rng(7)
    for _ in range(3):
        mpc = MPCController(m, MPCSettings(horizon=60, offset_free=False, solver=TIGHT))  # fresh: no rate memory
        x = x_ref + rng.normal(0, [0.05, 10.0])
        u = mpc.step(0.0, x, x_ref, u_ref)
        np.testing.assert_allclose(u, -K @ (x - x_ref) + u_ref, rtol=0, atol=1e-6)


def _step_reference(T):
    t = np.arange(T, dtype=float)
    xr = np.where(t[:, None] < T / 2, [0.2, 60.0], [0.6, 260.0])
    return t, xr


def test_magnitude_and_rate_limits_are_never_violated_on_the_perturbed_ghx():
    m = ghx_model()
    t, xr = _step_reference(600)
    ur = np.tile([0.4, 0.5], (t.size, 1))
    u0 = np.array([0.4, 0.5])
    mpc = MPCController(m, MPCSettings(**GHX_LIMITS), u0=u0)
    run = simulate_zoh(mpc, perturb(m, 1.5), t, xr, ur, xr[0], disturbance=[0.0, 0.5])
    lo, hi, rate = (np.array(GHX_LIMITS[k]) for k in ("lower", "upper", "rate"))
    assert np.all(run.u >= lo) and np.all(run.u <= hi)
    du = np.abs(np.diff(np.vstack([u0, run.u]), axis=0))
    assert np.all(du <= rate * 1.0 + 1e-12)
    # the limits were really active, else this proves nothing
    assert np.any(np.isclose(run.u, lo) | np.isclose(run.u, hi))
    assert np.any(np.isclose(du, rate))
    assert run.counts["solved"] + run.counts["inaccurate"] == t.size - 1
    # OSQP's own time per solve, one per solve, each inside its step's wall time (the solver is part of it)
    solve, step = mpc.solve_times, mpc.step_times
    assert solve.size == t.size - 1  # every solve above, none missed
    assert np.all(solve > 0) and np.median(solve) < np.median(step)


def test_constant_model_error_leaves_no_steady_offset():
    m = ghx_model()
    plant = perturb(m, 1.2)  # A, B and D of the Q_ghx row all wrong
    T = 4000
    t = np.arange(T, dtype=float)
    x_ref = np.array([0.35, 150.0])
    u_ref = np.linalg.solve(m.B, -(m.A @ x_ref + m.D))  # what the nominal model says is needed
    wide = {"lower": [-5.0, -5.0], "upper": [5.0, 5.0], "rate": [0.05, 0.05]}
    runs = {}
    for offset_free in (True, False):
        mpc = MPCController(m, MPCSettings(offset_free=offset_free, **wide), u0=u_ref)
        runs[offset_free] = simulate_zoh(mpc, plant, t, x_ref, u_ref, [0.3, 120.0], disturbance=[1e-4, 0.3])
    err_free = np.abs(runs[True].x[-1] - x_ref)
    err_plain = np.abs(runs[False].x[-1] - x_ref)
    assert np.all(err_free <= 1e-4 * np.array([1.0, 100.0]))
    assert np.all(err_plain >= 100 * err_free)  # the plain tracker keeps an offset: the check is sensitive
    # the input is settled, so the zero error is a steady state, not a crossing
    assert np.abs(runs[True].u[-1] - runs[True].u[-50]).max() < 1e-5


def test_exact_model_with_preview_follows_a_moving_reference_exactly():
    m = ghx_model()
    t = np.arange(400, dtype=float)
    u = np.column_stack([0.4 + 0.1 * np.sin(t / 40), 0.5 + 0.1 * np.cos(t / 55)])
    # a reference the model can follow: the model's own response to u
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda s, x: m.A @ x + m.B @ np.array([np.interp(s, t, u[:, 0]), np.interp(s, t, u[:, 1])])
                    + m.D, (0, t[-1]), [0.3, 100.0], t_eval=t, rtol=1e-11, atol=1e-12, method="LSODA")
    xr = sol.y.T
    mpc = MPCController(m, MPCSettings(solver=TIGHT))
    run = simulate_zoh(mpc, m, t, xr, u, xr[0])
    assert np.abs(run.x[:-1] - xr[:-1]).max(axis=0) @ [1.0, 0.01] < 1e-5


def test_forced_failed_solve_is_counted_and_the_shifted_last_plan_is_used():
    m = ghx_model()
    x_ref = np.array([0.35, 150.0])
    u_ref = np.array([0.4, 0.5])
    mpc = MPCController(m, MPCSettings(**GHX_LIMITS), u0=u_ref)
    x = np.array([0.3, 120.0])
    for k in range(5):
        u4 = mpc.step(float(k), x, x_ref, u_ref)
    plan = mpc.plan
    assert mpc.counts["failed"] == 0
    mpc.solver.update_settings(max_iter=1)  # no termination check can pass in one iteration
    u5 = mpc.step(5.0, x, x_ref, u_ref)
    u6 = mpc.step(6.0, x, x_ref, u_ref)
    assert mpc.counts["failed"] == 2 and mpc.counts["fallback"] == 2
    assert mpc.last_status.startswith("failed")
    # plan[1], then plan[2], each held within one rate step of the input before it (the solver meets
    # the plan's own rate rows only to its tolerance)
    rate = np.array(GHX_LIMITS["rate"])
    np.testing.assert_allclose(u5, np.clip(plan[1], u4 - rate, u4 + rate), rtol=0, atol=1e-12)
    np.testing.assert_allclose(u6, np.clip(plan[2], u5 - rate, u5 + rate), rtol=0, atol=1e-12)
    assert np.abs(u5 - plan[1]).max() < 1e-3 and np.abs(u6 - plan[2]).max() < 1e-3
    mpc.solver.update_settings(max_iter=4000)
    mpc.step(7.0, x, x_ref, u_ref)
    assert mpc.last_status == "solved"


def test_infeasible_solve_is_counted_and_the_rate_limit_still_holds():
    m = ghx_model()
    mpc = MPCController(m, MPCSettings(**GHX_LIMITS), u0=[0.4, 0.5])
    x, x_ref, u_ref = np.array([0.3, 120.0]), np.array([0.35, 150.0]), np.array([0.4, 0.5])
    mpc.step(0.0, x, x_ref, u_ref)
    # the actuator reports a position far above its range: no input within one rate step is in range
    stuck = np.array([1.5, 1.2])
    u = mpc.step(1.0, x, x_ref, u_ref, u_applied=stuck)
    assert mpc.counts["infeasible"] == 1 and mpc.last_status.startswith("infeasible")
    np.testing.assert_allclose(u, stuck - np.array(GHX_LIMITS["rate"]), rtol=0, atol=1e-12)  # back at full rate


def test_missing_measurement_uses_the_prediction_and_is_counted():
    m = ghx_model()
    mpc = MPCController(m, MPCSettings(**GHX_LIMITS), u0=[0.4, 0.5])
    x_ref, u_ref = np.array([0.35, 150.0]), np.array([0.4, 0.5])
    mpc.step(0.0, [0.3, 120.0], x_ref, u_ref)
    d = mpc.disturbance
    u = mpc.step(1.0, None, x_ref, u_ref)
    u2 = mpc.step(2.0, [np.nan, 1.0], x_ref, u_ref)
    assert mpc.counts["missing"] == 2 and mpc.counts["solved"] == 3
    np.testing.assert_array_equal(mpc.disturbance, d)  # frozen while blind
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(u2))


@pytest.mark.parametrize("kwargs, match", [
    ({"horizon": 0}, "horizon"),
    ({"horizon": 2.5}, "horizon"),
    ({"sample_time": 0.0}, "sample_time"),
    ({"lower": [0.0, 1.0], "upper": [1.0, 0.5]}, "lower limit must be below"),
    ({"lower": [0.0, 0.0, 0.0]}, "lower: expected 2 numbers"),
    ({"rate": [0.1, -1.0]}, "rate limit must be > 0"),
    ({"disturbance_gain": 1.5}, "disturbance_gain"),
    ({"R": [1.0, 0.0]}, "positive definite"),
    ({"Q": [[1.0, 2.0], [0.0, 1.0]]}, "symmetric"),
    ({"terminal": "lqr"}, "terminal"),
    ({"state_scale": [1.0, -1.0]}, "state_scale"),
    ({"solver": {"no_such_setting": 1}}, "OSQP refused"),
])
def test_bad_settings_raise_validation_error(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        MPCController(ghx_model(), MPCSettings(**kwargs))


def test_bad_step_input_raises_validation_error():
    mpc = MPCController(ghx_model(), MPCSettings(horizon=10))
    x, xr, ur = [0.3, 120.0], [0.35, 150.0], [0.4, 0.5]
    with pytest.raises(ValidationError, match="model must be a LinearModel"):
        MPCController(np.eye(2), MPCSettings())
    with pytest.raises(ValidationError, match=r"x_ref must have shape \(2,\)"):
        mpc.step(0.0, x, [1.0, 2.0, 3.0], ur)
    with pytest.raises(ValidationError, match="u_ref contains a non-finite"):
        mpc.step(0.0, x, xr, [np.inf, 0.5])
    with pytest.raises(ValidationError, match="x must have 2 entries"):
        mpc.step(0.0, [1.0], xr, ur)
    mpc.step(1.0, x, xr, ur)
    with pytest.raises(ValidationError, match="time went backwards"):
        mpc.step(0.5, x, xr, ur)
    with pytest.raises(ValidationError, match="time must be a number"):
        mpc.step("soon", x, xr, ur)


def test_measured_exogenous_inputs_enter_the_prediction():
    # GHX with a measured inlet-temperature-like input w acting on Q_ghx; the MPC sees its preview
    base = ghx_model()
    m = LinearModel(base.A, base.B, base.D, E=[[0.0], [0.8]], exogenous=["T_in"])
    t = np.arange(300, dtype=float)
    w = (5.0 * np.sin(t / 30.0))[:, None]
    x_ref = np.array([0.35, 150.0])
    u_ref = np.linalg.solve(m.B, -(m.A @ x_ref + m.D))
    informed = MPCController(m, MPCSettings(solver=TIGHT))
    blind = MPCController(ghx_model(), MPCSettings(solver=TIGHT))  # its observer sees w only as a lagging d
    run_i = simulate_zoh(informed, m, t, x_ref, u_ref, x_ref, w=w)
    run_b = simulate_zoh(blind, m, t, x_ref, u_ref, x_ref, w=w)
    err_i = np.abs(run_i.x[1:] - x_ref).max(axis=0)
    err_b = np.abs(run_b.x[1:] - x_ref).max(axis=0)
    # knowing w and its preview, the model-consistent target cancels it; the blind MPC cannot
    assert err_i[1] < 1e-3 * err_b[1] and err_b[1] > 1.0
    with pytest.raises(ValidationError, match="give w"):
        MPCController(m, MPCSettings()).step(0.0, x_ref, x_ref, u_ref)
