"""The simulator against scipy's LSODA at rtol=1e-10, atol=1e-12 on independently written equations.

The oracle (tests/oracle.py) is a plain re-implementation of spec section 4. Every metric must
agree to a relative 1e-6.
"""

import numpy as np
import pytest
from oracle import lqr_gain, lyapunov, oracle_metrics, oracle_run, paper_initial, random_matched_case, smooth_signals

from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.models.linear import LinearModel, ghx_model
from adaptive_ies.control.mrac import MRACSettings, lqr_controller, mrac_controller
from adaptive_ies.models.plant import Plant, perturb
from adaptive_ies.simulation.simulate import simulate
from adaptive_ies.studies.study import CASES, StudyPreset, ghx_case, run_cases

REL = 1e-6


def _assert_metrics_close(m, mae, itae, ce):
    np.testing.assert_allclose(m.mae, mae, rtol=REL)
    np.testing.assert_allclose(m.itae, itae, rtol=REL)
    assert m.ce_l1 == pytest.approx(ce, rel=REL)


@pytest.mark.parametrize("case", CASES)
def test_ghx_study_every_mae_matches_lsoda(teds_reference, case):
    ref = teds_reference
    preset = StudyPreset("test", gamma=10.0, q_lyap=1e-6, sigma=0.0)
    sc = ghx_case(case, 1.5, preset)
    idx, res = run_cases([sc], ref)
    nom, pert = sc.nominal, sc.perturbed
    K = lqr_gain(nom.A, nom.B)  # the paper's Q = 10 I, R = 1000 I
    np.testing.assert_allclose(sc.tracker.K, K, rtol=1e-9)
    theta_lr = sc.plants["mrac"].theta_nl
    P_l = lyapunov(nom.A - nom.B @ K, 1e-6)
    for _, name, i in idx:
        if name == "lqr_nominal":
            if case != CASES[0]:
                continue  # same run in both cases
            A, B, D, tl = nom.A, nom.B, nom.D, np.zeros((2, 2))
        else:
            A, B, D, tl = pert.A, pert.B, pert.D, theta_lr
        kw = {}
        if name.startswith("mrac"):
            explicit = name == "mrac_explicit_d"
            theta0 = paper_initial(nom.B, pert.B, nom.D, pert.D, K, theta_lr, explicit_d=explicit)
            np.testing.assert_allclose(sc.controllers[name].theta0[:, :theta0.shape[1]], theta0, rtol=1e-9, atol=1e-15)
            kw = dict(gamma=10.0, P_l=P_l, theta0=theta0, explicit_d=explicit)
        t, x, _, u, _ = oracle_run(A, B, D, nom.A, nom.B, nom.D, K, ref.t, ref.x_ref, ref.u_ref, theta_lr=tl, **kw)
        mae, itae, ce = oracle_metrics(t, x, ref.x_ref, u)
        assert not res.diverged[i]
        _assert_metrics_close(res.metrics[i], mae, itae, ce)


def test_random_stable_three_state_two_input_plant_matches_lsoda():
    A, B, D, Ar, Br, Dr, theta_nl = random_matched_case(np.random.default_rng(12345))
    nominal = LinearModel(Ar, Br, Dr)
    plant = Plant(LinearModel(A, B, D), nominal, theta_nl=theta_nl)
    tracker = LQRTracker(nominal, 1.0, 1.0)
    t = np.linspace(0.0, 60.0, 241)
    x_ref, u_ref = smooth_signals(t)
    settings = MRACSettings(gamma=2.0, q_lyap=1.0, sigma=0.01, explicit_d=True)
    ctl = mrac_controller(plant, settings, tracker=tracker)
    res = simulate(plant, ctl, t=t, x_ref=x_ref, u_ref=u_ref)
    K = lqr_gain(Ar, Br, 1.0, 1.0)
    theta0 = paper_initial(Br, B, Dr, D, K, theta_nl, explicit_d=True)
    to, xo, _, uo, tho = oracle_run(A, B, D, Ar, Br, Dr, K, t, x_ref, u_ref, theta_lr=theta_nl, gamma=2.0,
                                    P_l=lyapunov(Ar - Br @ K, 1.0), sigma=0.01, theta0=theta0, explicit_d=True)
    _assert_metrics_close(res.metrics, *oracle_metrics(to, xo, x_ref, uo))
    np.testing.assert_allclose(res.theta[-1], tho[-1], rtol=1e-6, atol=1e-9)
    # and the LQR-alone path of the same plant
    res_lqr = simulate(plant, lqr_controller(tracker), t=t, x_ref=x_ref, u_ref=u_ref)
    to, xo, _, uo, _ = oracle_run(A, B, D, Ar, Br, Dr, K, t, x_ref, u_ref, theta_lr=theta_nl)
    _assert_metrics_close(res_lqr.metrics, *oracle_metrics(to, xo, x_ref, uo))


def test_scipy_methods_agree_with_default_solver():
    nom = ghx_model()
    plant = Plant(perturb(nom, 1.5), nom)
    tracker = LQRTracker(nom)
    t = np.arange(0.0, 400.0, 1.0)
    x_ref = np.column_stack([0.5 + 0.2 * np.sin(t / 50), 100 + 50 * np.sin(t / 80)])
    u_ref = np.column_stack([0.5 + 0.5 * np.sign(np.sin(t / 60)), 0.65 + 0.0 * t])
    ctl = mrac_controller(plant, MRACSettings(gamma=10.0, q_lyap=1e-6, explicit_d=True), tracker=tracker)
    from adaptive_ies.simulation.integrate import SolverOptions

    a = simulate(plant, ctl, t=t, x_ref=x_ref, u_ref=u_ref)
    b = simulate(plant, ctl, t=t, x_ref=x_ref, u_ref=u_ref, solver=SolverOptions("Radau", rtol=1e-10, atol=1e-12))
    np.testing.assert_allclose(a.metrics.mae, b.metrics.mae, rtol=REL)
    assert a.metrics.ce_l1 == pytest.approx(b.metrics.ce_l1, rel=REL)


def test_stiff_adaptive_loop_still_matches_lsoda(teds_reference):
    """Gamma * Q_lyap = 0.1: the loop oscillates fast and a 1 s fixed step would blow up."""
    ref = teds_reference.truncate(300)
    gamma = 1e5
    sc = ghx_case("matched_disturbance", 1.5, StudyPreset("stiff", gamma=gamma, q_lyap=1e-6),
                  controllers=("mrac_explicit_d",))
    plant, ctl = sc.plants["mrac_explicit_d"], sc.controllers["mrac_explicit_d"]
    res = simulate(plant, ctl, ref)
    nom, pert = sc.nominal, sc.perturbed
    K = lqr_gain(nom.A, nom.B)
    theta0 = paper_initial(nom.B, pert.B, nom.D, pert.D, K, plant.theta_nl, explicit_d=True)
    t, x, _, u, _ = oracle_run(pert.A, pert.B, pert.D, nom.A, nom.B, nom.D, K, ref.t, ref.x_ref, ref.u_ref,
                               theta_lr=plant.theta_nl, gamma=gamma, P_l=lyapunov(nom.A - nom.B @ K, 1e-6),
                               theta0=theta0, explicit_d=True)
    _assert_metrics_close(res.metrics, *oracle_metrics(t, x, ref.x_ref, u))
