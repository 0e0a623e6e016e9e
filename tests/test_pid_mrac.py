"""MRAC wrapping the PID: the augmented reference system against python-control's ``feedback``, the
wrapped loop without adaptation against a hand-written LSODA of plant + PID, the sampled loop with
the GHX actuators against a hand-written sample-and-hold loop, and the adaptive gain over the PID
under the paper's model error."""

from dataclasses import replace

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from adaptive_ies.control.mrac import MRACSettings
from adaptive_ies.control.pid import PIDSettings, ghx_pid_settings
from adaptive_ies.control.pid_mrac import pid_wrapped
from adaptive_ies.exceptions import DesignError, ValidationError
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.models.linear import LinearModel, ghx_model
from adaptive_ies.models.plant import Plant, perturb
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.simulation.simulate import simulate

#: A stable PI for the swapped pairing (valve -> Q_ghx, pump -> m_dot_bypass), docs/mpc.md.
SWAPPED = ghx_pid_settings(pairing=(1, 0), kp=(0.0247, 9.06), ki=(2.22e-4, 0.071))
#: The adaptive law around the GHX PID (docs/mpc.md): the PID's slow reference model needs a large Gamma.
LAW = MRACSettings(gamma=100.0, crm=-0.05, initial="nominal")


def _feedback_poles(model, st, pairing):
    """python-control: one SISO PID per input (derivative filtered), e = r - y, y = x[pairing]."""
    s = control.tf("s")
    m = model.n_inputs
    kp, ki, kd = (np.broadcast_to(np.asarray(getattr(st, k), float), (m,)) for k in ("kp", "ki", "kd"))
    parts = [control.ss(control.tf(kp[i], 1) + ki[i] / s + kd[i] * s / (st.tau * s + 1)) if ki[i] or kd[i]
             else control.ss([], [], [], kp[i]) for i in range(m)]
    P = control.ss(model.A, model.B, np.eye(model.n_states)[list(pairing)], 0)
    return control.feedback(control.series(control.append(*parts), P), np.eye(m)).poles()


def _sorted(a):
    return np.sort_complex(np.asarray(a, complex))


@pytest.mark.parametrize("settings, pairing", [
    (ghx_pid_settings(), (0, 1)),
    (ghx_pid_settings(kd=(-40.0, 0.4), tau=5.0), (0, 1)),
    (SWAPPED, (1, 0)),
    (ghx_pid_settings(ki=(-0.0411, 0.0)), (0, 1)),  # a P-only loop: its integrator is dropped
])
def test_wrapped_reference_model_poles_equal_python_control_feedback(settings, pairing):
    nom = ghx_model()
    w = pid_wrapped(Plant(perturb(nom, 1.5), nom), settings, LAW)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(w.reference_model.A_m)),
                               _sorted(_feedback_poles(nom, settings, pairing)), rtol=1e-8, atol=1e-12)
    # matching: the perturbed plant's rows can reach A_m, and the PID's own rows need nothing
    th = w.controller.theta_ideal
    bs = w.controller.block_slices
    A, B = w.plant.model.A, w.plant.model.B
    np.testing.assert_allclose(A + B @ th[:, bs["x"]], w.reference_model.A_m, atol=1e-12)
    np.testing.assert_allclose(A[2:], w.reference_model.A_m[2:], atol=0)  # known exactly: no uncertainty there


def test_reference_poles_on_a_random_three_state_plant_with_a_derivative():
    rng = np.random.default_rng(3)
    st = PIDSettings(kp=[0.8, -0.3], ki=[0.2, 0.1], kd=[0.05, 0.0], pairing=(2, 0), tau=0.5)
    while True:  # the first seeded plant this PID stabilises (the reference model must be Hurwitz)
        model = LinearModel(rng.normal(size=(3, 3)) - 2 * np.eye(3), rng.normal(size=(3, 2)), rng.normal(size=3))
        if _feedback_poles(model, st, (2, 0)).real.max() < 0:
            break
    w = pid_wrapped(Plant.nominal_plant(model), st)
    assert w.n_augmented == 3 + 2 + 1
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(w.reference_model.A_m)),
                               _sorted(_feedback_poles(model, st, (2, 0))), rtol=1e-8, atol=1e-12)


def _smooth_reference(T=900.0):
    """A reachable-looking GHX reference (no data needed): the steady state of u_ref plus slow waves."""
    nom = ghx_model()
    t = np.arange(0.0, T + 1.0, 1.0)
    u_ref = np.column_stack([0.45 + 0.1 * np.sin(t / 150.0), 0.5 + 0.08 * np.cos(t / 210.0)])
    x_ss = -np.linalg.solve(nom.A, nom.B @ u_ref.T + nom.D[:, None]).T
    x_ref = x_ss + np.column_stack([0.05 * np.sin(t / 90.0), 8.0 * np.sin(t / 120.0)])
    return ReferenceTrajectory(t, x_ref, u_ref)


def _pid_oracle(model, st, ref, x0, t_eval):
    """LSODA of plant + continuous PID, written from the PID's definition (docs/mpc.md)."""
    n, m = model.n_states, model.n_inputs
    pair = np.array(st.pairing)
    kp, ki, kd = (np.broadcast_to(np.asarray(getattr(st, k), float), (m,)) for k in ("kp", "ki", "kd"))
    tab = np.hstack([ref.x_ref, ref.u_ref])

    def refs(tt):
        row = np.array([np.interp(tt, ref.t, tab[:, c]) for c in range(tab.shape[1])])
        return row[:n], row[n:]

    def law(tt, y):
        x, z, v = y[:n], y[n:n + m], y[n + m:]
        xr, ur = refs(tt)
        return ur + kp * (xr[pair] - x[pair]) + ki * z - kd * (x[pair] - v) / st.tau

    def rhs(tt, y):
        x, v = y[:n], y[n + m:]
        xr, _ = refs(tt)
        return np.concatenate([model.A @ x + model.B @ law(tt, y) + model.D, xr[pair] - x[pair],
                               (x[pair] - v) / st.tau])

    y0 = np.concatenate([x0, np.zeros(m), x0[pair]])
    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, method="LSODA", t_eval=t_eval, rtol=1e-10, atol=1e-10,
                    max_step=5.0)
    return sol.y.T, np.array([law(tt, y) for tt, y in zip(sol.t, sol.y.T)])


@pytest.mark.parametrize("settings", [ghx_pid_settings(), ghx_pid_settings(kd=(-40.0, 0.4), tau=5.0), SWAPPED])
def test_wrapped_loop_without_model_error_equals_plant_plus_pid(settings):
    nom = ghx_model()
    ref = _smooth_reference()
    y, u = _pid_oracle(nom, settings, ref, ref.x_ref[0], ref.t)
    ki = np.asarray(settings.ki, float)
    # with no model error the error stays zero and the MRAC's gains stay put (to the integrator's
    # rounding, which Gamma = 100 amplifies: hence the looser bound with the law)
    for law, tol in ((None, 1.0), (LAW, 300.0)):
        w = pid_wrapped(Plant.nominal_plant(nom), settings, law)
        res = simulate(w.plant, w.controller, w.reference(ref))
        np.testing.assert_allclose(res.x[:, 0], y[:, 0], atol=1e-8 * tol)   # kg/s
        np.testing.assert_allclose(res.x[:, 1], y[:, 1], atol=1e-6 * tol)   # kW
        np.testing.assert_allclose(res.u, u, atol=1e-7 * tol)
        np.testing.assert_allclose(res.x[:, 2:4], y[:, 2:4] * ki, atol=1e-8 * tol)  # the integral terms ki z
        np.testing.assert_allclose(res.theta[-1], w.controller.theta0, atol=1e-9 * tol)


def _hand_sampled(model, st, ref, act, Ts=1.0):
    """Sample-and-hold: the PID's continuous integrator with the plant, the command through the rate
    limit and then the magnitude limits at each sample, held to the next (written out here)."""
    n, m = model.n_states, model.n_inputs
    pair = np.array(st.pairing)
    kp, ki = np.asarray(st.kp, float), np.asarray(st.ki, float)
    y = np.concatenate([ref.x_ref[0], np.zeros(m)])
    X, U = [], []
    u_prev = None
    for k, tk in enumerate(ref.t):
        x, z = y[:n], y[n:]
        u_cmd = ref.u_ref[k] + kp * (ref.x_ref[k, pair] - x[pair]) + ki * z
        if u_prev is None:
            u = np.clip(u_cmd, act.lower, act.upper)
        else:
            u = np.clip(u_prev + np.clip(u_cmd - u_prev, -act.rate * Ts, act.rate * Ts), act.lower, act.upper)
        X.append(y.copy())
        U.append(u)
        u_prev = u
        if k + 1 < ref.t.size:
            xr0, xr1 = ref.x_ref[k], ref.x_ref[k + 1]

            def rhs(tt, yy, u=u, xr0=xr0, xr1=xr1, tk=tk):
                xr = xr0 + (xr1 - xr0) * (tt - tk) / Ts
                return np.concatenate([model.A @ yy[:n] + model.B @ u + model.D, xr[pair] - yy[:n][pair]])

            y = solve_ivp(rhs, (tk, ref.t[k + 1]), y, method="LSODA", rtol=1e-11, atol=1e-11).y[:, -1]
    return np.array(X), np.array(U)


def test_sampled_wrapped_pid_at_1s_with_ghx_actuators_equals_a_hand_written_loop():
    nom = ghx_model()
    ref = _smooth_reference(600.0)
    # push the reference so that the valve meets its rate limit and the pump its range
    ref = ReferenceTrajectory(ref.t, ref.x_ref + np.column_stack([0.2 * (ref.t > 200), 0 * ref.t]), ref.u_ref)
    act = ghx_actuators(rate=(0.01, 0.002))  # slower than the defaults, so that a rate limit acts
    X, U = _hand_sampled(nom, ghx_pid_settings(), ref, act)
    w = pid_wrapped(Plant.nominal_plant(nom), ghx_pid_settings())
    res = simulate_sampled([w.plant], [w.controller], w.reference(ref), actuators=act).runs[0]
    assert np.any(np.isclose(U, act.upper) | np.isclose(U, act.lower))  # a limit was met
    assert np.any(np.isclose(np.abs(np.diff(U, axis=0)), act.rate, rtol=1e-9))  # and a rate limit
    np.testing.assert_allclose(res.u, U, atol=1e-8)
    np.testing.assert_allclose(res.x[:, :2], X[:, :2], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(res.x[:, 2:], X[:, 2:] * np.asarray(ghx_pid_settings().ki), atol=1e-8)


def _mae(x, x_ref):
    return np.abs(np.asarray(x)[:, :2] - x_ref).mean(axis=0)


def test_mrac_around_the_pid_tracks_better_than_the_pid_under_the_paper_model_error(teds_reference):
    nom = ghx_model()
    plant = Plant(perturb(nom, 1.5), nom)
    ref = teds_reference
    runs = {}
    for law in (None, LAW):
        w = pid_wrapped(plant, ghx_pid_settings(), law)
        runs[law is None] = simulate(w.plant, w.controller, w.reference(ref))
    pid, mrac = _mae(runs[True].x, ref.x_ref), _mae(runs[False].x, ref.x_ref)
    assert np.all(mrac < 0.85 * pid), (mrac, pid)
    # and the inputs stay in the PID's own range (no high-gain excursions)
    assert np.all(np.abs(runs[False].u).max(axis=0) < 1.0 * np.abs(runs[True].u).max(axis=0) + 0.2)


def test_sampled_wrapped_loops_at_1s_with_the_ghx_actuators_on_the_feasible_reference(teds_reference):
    from adaptive_ies.studies.references import feasible_reference

    nom = ghx_model()
    act = ghx_actuators()
    ref = feasible_reference(teds_reference, nom, act)

    def run(plant, st, law):
        w = pid_wrapped(plant, st, law)
        res = simulate_sampled([w.plant], [w.controller], w.reference(ref), actuators=act)
        assert not res.diverged[0]
        r = res.runs[0]
        assert np.all((r.u >= act.lower - 1e-12) & (r.u <= act.upper + 1e-12))
        assert np.all(np.abs(np.diff(r.u, axis=0)) <= act.rate + 1e-9)
        return _mae(r.x, ref.x_ref)

    # no model error: the sampled MRAC (a Gamma the 1 s sampling tolerates) stays on the reference
    mae = run(Plant.nominal_plant(nom), ghx_pid_settings(), replace(LAW, gamma=1.0))
    assert np.all(mae < [1e-3, 0.05]), mae
    # mu = 1.5 under the limits: the default pairing (RGA -1.61) loses the loop once an actuator
    # saturates (no anti-windup in the wrapped integrators); the swapped pairing (+2.61) keeps it
    plant = Plant(perturb(nom, 1.5), nom)
    default, swapped = run(plant, ghx_pid_settings(), None), run(plant, SWAPPED, None)
    assert default[1] > 100.0 and swapped[1] < 30.0, (default, swapped)


def test_default_pairing_loses_integrity_and_the_swapped_one_keeps_it():
    """RGA -1.61: with one loop open (an actuator saturated or in manual) the default pairing's other
    loop is unstable; the swapped pairing (+2.61) stays stable (python-control's poles)."""
    nom = ghx_model()
    for st, pairing, unstable in ((ghx_pid_settings(), (0, 1), True), (SWAPPED, (1, 0), False)):
        worst = []
        for off in (0, 1):
            kp, ki = np.array(st.kp, float), np.array(st.ki, float)
            kp[off] = ki[off] = 0.0
            poles = _feedback_poles(nom, replace(st, kp=tuple(kp), ki=tuple(ki)), pairing)
            worst.append(poles.real.max())
        assert (max(worst) > 1e-4) == unstable, worst


def test_bad_input():
    nom = ghx_model()
    with pytest.raises(ValidationError, match="must be a Plant"):
        pid_wrapped(nom, ghx_pid_settings())
    with pytest.raises(DesignError, match="unstable"):
        pid_wrapped(Plant.nominal_plant(nom), ghx_pid_settings(kp=(6.94, 0.113)))
    w = pid_wrapped(Plant.nominal_plant(nom), ghx_pid_settings())
    with pytest.raises(ValidationError, match="2 columns"):
        w.reference(ReferenceTrajectory(np.arange(3.0), np.zeros((3, 4)), np.zeros((3, 2))))
