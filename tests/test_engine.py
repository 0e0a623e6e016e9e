"""The compiled driver against LSODA (tests/oracle.py) and against the same driver interpreted.

Every metric must agree to a relative 1e-6 with the oracle, on batches that mix LQR and MRAC runs,
both study cases, sigma-modification and stiff settings (Gamma * Q_lyap = 1e-3, where steps shrink
a lot). The interpreted driver evaluates references at the exact stage times in Python, so it
checks that the compiled per-interval coefficients are right.
"""

import numpy as np
import pytest
from oracle import lqr_gain, lyapunov, oracle_metrics, oracle_run, paper_initial, random_matched_case, smooth_signals

from adaptive_ies.models.basis import expression_basis
from adaptive_ies.models.data import synthetic_experiment
from adaptive_ies.exceptions import SimulationDivergedError, ValidationError
from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.models.linear import LinearModel, ghx_model
from adaptive_ies.control.mrac import MRACSettings, lqr_controller, mrac_controller
from adaptive_ies.models.plant import Plant, perturb
from adaptive_ies.simulation.integrate import SolverOptions
from adaptive_ies.simulation.simulate import simulate, simulate_batch
from adaptive_ies.studies.study import CASES, StudyPreset, ghx_case

REL = 1e-6


def _study_batch(presets):
    plants, ctrls = [], []
    for preset in presets:
        for case in CASES:
            sc = ghx_case(case, 1.5, preset)
            for name, c in sc.controllers.items():
                plants.append(sc.plants[name])
                ctrls.append(c)
    return plants, ctrls


def _assert_same_metrics(a, b):
    for ma, mb in zip(a.metrics, b.metrics):
        np.testing.assert_allclose(ma.mae, mb.mae, rtol=REL)
        np.testing.assert_allclose(ma.itae, mb.itae, rtol=REL)
        assert ma.ce_l1 == pytest.approx(mb.ce_l1, rel=REL)
        assert ma.ce_l2 == pytest.approx(mb.ce_l2, rel=REL)


def test_compiled_equals_interpreted_on_a_mixed_batch_with_stiff_gains():
    ref = synthetic_experiment().reference().truncate(400)
    presets = [StudyPreset("mild", gamma=10.0, q_lyap=1e-6),          # Gamma*Q_lyap = 1e-5
               StudyPreset("stiff", gamma=1000.0, q_lyap=1e-6),       # 1e-3
               StudyPreset("leaky", gamma=100.0, q_lyap=1e-6, sigma=1e-3)]
    plants, ctrls = _study_batch(presets)
    fast = simulate_batch(plants, ctrls, ref, engine="numba", keep_trajectories=False)
    slow = simulate_batch(plants, ctrls, ref, engine="python", keep_trajectories=False)
    assert not fast.diverged.any() and not slow.diverged.any()
    _assert_same_metrics(fast, slow)


def test_numba_matches_lsoda_oracle_on_the_real_experiment(teds_reference):
    ref = teds_reference.truncate(1500)
    sc = ghx_case("matched_disturbance", 1.5, StudyPreset("t", gamma=10.0, q_lyap=1e-6))
    plant, ctl = sc.plants["mrac_explicit_d"], sc.controllers["mrac_explicit_d"]
    res = simulate(plant, ctl, ref, engine="numba")
    nom, pert = sc.nominal, sc.perturbed
    K = lqr_gain(nom.A, nom.B)  # the paper's Q = 10 I, R = 1000 I
    theta0 = paper_initial(nom.B, pert.B, nom.D, pert.D, K, plant.theta_nl, explicit_d=True)
    t, x, _, u, th = oracle_run(pert.A, pert.B, pert.D, nom.A, nom.B, nom.D, K, ref.t, ref.x_ref,
                                ref.u_ref, theta_lr=plant.theta_nl, gamma=10.0, P_l=lyapunov(nom.A - nom.B @ K, 1e-6),
                                theta0=theta0, explicit_d=True)
    mae, itae, ce = oracle_metrics(t, x, ref.x_ref, u)
    np.testing.assert_allclose(res.metrics.mae, mae, rtol=REL)
    np.testing.assert_allclose(res.metrics.itae, itae, rtol=REL)
    assert res.metrics.ce_l1 == pytest.approx(ce, rel=REL)
    np.testing.assert_allclose(res.theta[-1], th[-1], rtol=1e-6, atol=1e-9)


def test_three_state_plant_with_cos_basis_matches_lsoda():
    A, B, D, Ar, Br, Dr, theta_nl = random_matched_case(np.random.default_rng(7), lam=0.8 * np.eye(2))
    nominal = LinearModel(Ar, Br, Dr)
    from adaptive_ies.models.basis import named_basis

    cos = named_basis("cos", 3)
    plant = Plant(LinearModel(A, B, D), nominal, theta_nl=theta_nl, basis=cos)
    tracker = LQRTracker(nominal, 1.0, 1.0)
    t = np.linspace(0.0, 40.0, 161)
    x_ref, u_ref = smooth_signals(t)
    ctl = mrac_controller(plant, MRACSettings(gamma=2.0, q_lyap=1.0, sigma=0.01, explicit_d=True, basis=cos),
                          tracker=tracker)
    res = simulate(plant, ctl, t=t, x_ref=x_ref, u_ref=u_ref, engine="numba")
    K = lqr_gain(Ar, Br, 1.0, 1.0)
    to, xo, _, uo, _ = oracle_run(A, B, D, Ar, Br, Dr, K, t, x_ref, u_ref, theta_lr=theta_nl, gamma=2.0,
                                  P_l=lyapunov(Ar - Br @ K, 1.0), sigma=0.01,
                                  theta0=paper_initial(Br, B, Dr, D, K, theta_nl, explicit_d=True), explicit_d=True,
                                  basis=np.cos)
    mae, itae, ce = oracle_metrics(to, xo, x_ref, uo)
    np.testing.assert_allclose(res.metrics.mae, mae, rtol=REL)
    np.testing.assert_allclose(res.metrics.itae, itae, rtol=REL)
    assert res.metrics.ce_l1 == pytest.approx(ce, rel=REL)


def test_a_threaded_batch_equals_its_runs_one_by_one():
    # batches run over threads, a single run in the calling thread: the same numbers either way
    ref = synthetic_experiment().reference().truncate(300)
    plants, ctrls = _study_batch([StudyPreset("mild", gamma=10.0, q_lyap=1e-6),
                                  StudyPreset("stiff", gamma=1000.0, q_lyap=1e-6)])
    batch = simulate_batch(plants, ctrls, ref, engine="numba", keep_trajectories=True)
    assert not batch.diverged.any()
    for i in (0, 3, 7, len(plants) - 1):
        one = simulate_batch([plants[i]], [ctrls[i]], ref, engine="numba", keep_trajectories=True)
        np.testing.assert_array_equal(one.runs[0].theta, batch.runs[i].theta)
        np.testing.assert_array_equal(one.metrics[0].mae, batch.metrics[i].mae)


def test_kept_trajectories_equal_the_interpreted_driver():
    ref = synthetic_experiment().reference().truncate(300)
    plants, ctrls = _study_batch([StudyPreset("t", gamma=10.0, q_lyap=1e-6)])
    fast = simulate_batch(plants, ctrls, ref, engine="numba", keep_trajectories=True)
    slow = simulate_batch(plants, ctrls, ref, engine="python", keep_trajectories=True)
    for a, b in zip(fast.runs, slow.runs):
        for field in ("x", "x_r", "target", "u", "theta"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=1e-6, atol=1e-8)


def test_streamed_metrics_equal_metrics_of_the_kept_trajectories():
    ref = synthetic_experiment().reference().truncate(300)
    plants, ctrls = _study_batch([StudyPreset("t", gamma=10.0, q_lyap=1e-6)])
    res = simulate_batch(plants, ctrls, ref, engine="numba", keep_trajectories=True)
    for run, m in zip(res.runs, res.metrics):
        mae, itae, ce = oracle_metrics(run.t, run.x, run.target, run.u)
        np.testing.assert_allclose(m.mae, mae, rtol=1e-12)
        np.testing.assert_allclose(m.itae, itae, rtol=1e-12)
        assert m.ce_l1 == pytest.approx(ce, rel=1e-12)


def _unstable_loop():
    nominal = LinearModel([[-1.0]], [[1.0]], [0.0])
    plant = Plant(LinearModel([[30.0]], [[1.0]], [0.0]), nominal)
    return plant, lqr_controller(LQRTracker(nominal, 1.0, 1.0))


def test_divergence_is_flagged_by_both_engines_and_raised_for_one_run():
    plant, ctl = _unstable_loop()
    t = np.arange(0.0, 50.0, 1.0)
    kw = dict(t=t, x_ref=np.ones((t.size, 1)), u_ref=np.zeros((t.size, 1)), keep_trajectories=False)
    for eng in ("numba", "python"):
        res = simulate_batch([plant], [ctl], engine=eng, **kw)
        assert res.diverged[0] and 0.0 < res.divergence_time[0] < 50.0
        assert "unstable" in res.causes[0]
        assert np.all(np.isfinite(res.metrics[0].mae))
    with pytest.raises(SimulationDivergedError, match="diverged at t ="):
        simulate(plant, ctl, t=t, x_ref=np.ones((t.size, 1)), u_ref=np.zeros((t.size, 1)), engine="numba")


def test_auto_falls_back_and_explicit_numba_explains_what_it_cannot_do():
    nom = ghx_model()
    basis = expression_basis(["sin(x0)*x1", "x1"], 2)
    plant = Plant(perturb(nom, 1.2), nom, basis=basis)
    ctl = lqr_controller(LQRTracker(nom), basis)
    ref = synthetic_experiment().reference().truncate(50)
    res = simulate_batch([plant], [ctl], ref, engine="auto", keep_trajectories=False)
    assert not res.diverged[0]
    with pytest.raises(ValidationError, match="basis"):
        simulate_batch([plant], [ctl], ref, engine="numba")
    with pytest.raises(ValidationError, match="engine must be one of"):
        simulate_batch([plant], [ctl], ref, engine="gpu")


def test_the_former_numpy_engine_name_runs_the_interpreted_driver():
    sc = ghx_case("no_disturbance", 1.5, StudyPreset("t", gamma=10.0, q_lyap=1e-6), controllers=("mrac",))
    ref = synthetic_experiment().reference().truncate(60)
    a = simulate(sc.plants["mrac"], sc.controllers["mrac"], ref, engine="numpy")
    b = simulate(sc.plants["mrac"], sc.controllers["mrac"], ref, engine="python")
    np.testing.assert_array_equal(a.x, b.x)


def test_matched_exogenous_input_is_cancelled_by_the_lqr_feed_forward():
    # dx/dt = A x + B u + E w + D with E = B M (matched): u = ... - B^+ E w cancels E w exactly,
    # so tracking equals the same loop without w; without the feed-forward it would not
    nom = ghx_model()
    E = nom.B @ np.array([[0.02, -0.01], [0.03, 0.05]])
    with_w = LinearModel(nom.A, nom.B, nom.D, E=E, exogenous=("T_pump_in", "T_heater_out"))
    ref = synthetic_experiment().reference().truncate(400)
    w = np.column_stack([20 + 5 * np.sin(ref.t / 50), 60 + 10 * np.cos(ref.t / 80)])
    base = simulate(Plant.nominal_plant(nom), lqr_controller(LQRTracker(nom)), ref)
    ff = simulate(Plant.nominal_plant(with_w), lqr_controller(LQRTracker(with_w)), ref, w=w)
    np.testing.assert_allclose(ff.x, base.x, rtol=1e-9, atol=1e-9)
    no_ff = simulate(Plant(with_w, nom.with_matrices(E=np.zeros((2, 2)), exogenous=("a", "b"))),
                     lqr_controller(LQRTracker(nom.with_matrices(E=np.zeros((2, 2)), exogenous=("a", "b")))), ref, w=w)
    assert np.max(np.abs(no_ff.x - base.x)) > 1e-2


def test_mrac_learns_an_error_in_the_exogenous_input_matrix():
    # plant E = 3 x the nominal's: the LQR's feed-forward -B_r^+ E_r w leaves (E - E_r) w in the loop;
    # MRAC's block with regressor w learns it (ideal Theta_w* = B^+ (E_m - E)) and tracks better
    nominal = LinearModel([[-0.5]], [[1.0]], [0.0], E=[[1.0]], exogenous=("w0",))
    plant = Plant(nominal.with_matrices(E=np.array([[3.0]])), nominal)
    tracker = LQRTracker(nominal, 1.0, 1.0)
    t = np.linspace(0.0, 400.0, 4001)
    w = np.column_stack([np.sin(0.7 * t) + 0.5 * np.sin(0.13 * t)])
    x_ref = np.column_stack([np.sin(0.05 * t)])
    u_ref = np.zeros((t.size, 1))
    lqr = simulate(plant, lqr_controller(tracker), t=t, x_ref=x_ref, u_ref=u_ref, w=w)
    ctl = mrac_controller(plant, MRACSettings(gamma=5.0, q_lyap=1.0, initial="nominal", use_basis=False),
                          tracker=tracker)
    res = simulate(plant, ctl, t=t, x_ref=x_ref, u_ref=u_ref, w=w)
    assert res.metrics.mae[0] < 0.3 * lqr.metrics.mae[0]
    col = ctl.block_slices["w"].start
    ideal = ctl.theta_ideal[0, col]
    assert ideal == pytest.approx(-3.0)  # B^+ (E_m - E) with E_m = 0 (B_r square)
    start, end = abs(ctl.theta0[0, col] - ideal), abs(res.theta[-1][0, col] - ideal)
    assert end < 0.2 * start


def test_clipped_inputs_match_the_saturated_mrac_oracle():
    # the scalar case of issue 11 (a_p = b_p = 1, a_m = -1, |u| <= 10, r = 5 sin(0.5 t) sampled and
    # interpolated linearly, as the simulator reads it), unprotected, with the reference model starting
    # at the plant's state: the loop with u = clip(Theta xi)
    from oracle_constraints import mrac_saturated_oracle

    from adaptive_ies.control.mrac import ReferenceModel
    from adaptive_ies.models.actuators import Actuators
    from adaptive_ies.models.basis import named_basis

    nominal = LinearModel([[1.0]], [[1.0]], [0.0])
    plant = Plant(nominal, nominal, basis=named_basis("none", 1))
    rm = ReferenceModel.given([[-1.0]], [[1.0]])
    settings = MRACSettings(gamma=0.1, q_lyap=2.0, use_basis=False, basis=named_basis("none", 1),
                            initial={"r": [[1.1]], "x": [[-2.2]]})
    ctl = mrac_controller(plant, settings, reference=rm)
    t = np.linspace(0.0, 40.0, 2001)
    r = 5.0 * np.sin(0.5 * t)
    act = Actuators(lower=[-10.0], upper=[10.0], rate=[np.inf], tau=[0.0])
    x0 = np.array([-9.0])
    # the clip is a kink in the right-hand side: tight tolerances make both solvers resolve it
    tight = SolverOptions(rtol=1e-11, atol=1e-12)
    res = simulate(plant, ctl, t=t, u_ref=r[:, None], x0=x0, actuators=act, solver=tight)
    want = mrac_saturated_oracle([[1.0]], [[1.0]], [0.0], [[1.0]], [[-1.0]], [[1.0]], [0.0], [[1.0]], t,
                                 lambda tt: [np.interp(tt, t, r)], x0, x0, [[1.1, -2.2]], lower=-10.0,
                                 upper=10.0, gamma=0.1)
    assert np.max(np.abs(res.u)) <= 10.0 and np.any(np.abs(res.u) == 10.0)  # the limit is active
    np.testing.assert_allclose(res.x, want["x"], rtol=1e-6, atol=1e-6 * np.max(np.abs(want["x"])))
    np.testing.assert_allclose(res.u[:, 0], want["u"][:, 0], rtol=1e-6, atol=1e-6 * 10)
    np.testing.assert_allclose(res.theta[:, 0, :2], want["theta"][:, 0, :2], rtol=1e-6, atol=1e-6)
    # the same clipped loop in the interpreted driver
    py = simulate(plant, ctl, t=t, u_ref=r[:, None], x0=x0, actuators=act, engine="python", solver=tight)
    np.testing.assert_allclose(py.x, res.x, rtol=1e-7, atol=1e-9)
