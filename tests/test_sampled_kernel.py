"""The compiled sampled-data loop against the per-step Python loop, and measurement noise against an oracle."""

from __future__ import annotations

import numpy as np
import pytest

from oracle import lqr_gain, zoh_lqr_through_actuators

from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.control.mrac import l1_controller, lqr_controller, mrac_controller
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.data import synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.controller import FaultSettings
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.online.supervisor import SupervisorSettings
from adaptive_ies.studies.deploy import l1_settings, mrac_cl_settings, protected_settings
from adaptive_ies.studies.study import ghx_case, load_preset

TOL = 1e-12


@pytest.fixture(scope="module")
def ref():
    return synthetic_experiment().reference().truncate(900)


@pytest.fixture(scope="module")
def case():
    return ghx_case("no_disturbance", 1.5, load_preset("tuned"))


def _batch(case):
    """Plants and controllers of several kinds: LQR, MRAC (explicit D), the protected MRAC, on two plants."""
    p1 = case.plants["mrac_explicit_d"]
    p2 = case.plants["lqr"] if "lqr" in case.plants else p1
    ctrls = [case.controllers["mrac_explicit_d"], lqr_controller(case.tracker, p1.basis),
             mrac_controller(p1, protected_settings(), tracker=case.tracker, name="mrac_protected"),
             mrac_controller(p2, protected_settings(), tracker=case.tracker, name="mrac_protected")]
    return [p1, p1, p1, p2], ctrls


def _assert_same(a, b):
    """Two BatchResults equal to TOL (relative to each signal's size) in every recorded quantity."""
    np.testing.assert_array_equal(a.diverged, b.diverged)
    np.testing.assert_array_equal(a.divergence_time, b.divergence_time)
    assert a.causes == b.causes
    for ra, rb in zip(a.runs, b.runs):
        for name in ("x", "x_r", "u", "theta"):
            va, vb = getattr(ra, name), getattr(rb, name)
            assert va.shape == vb.shape, name
            scale = max(1.0, float(np.max(np.abs(vb))))
            assert np.max(np.abs(va - vb), initial=0.0) <= TOL * scale, name
        for name in ("mae", "itae"):
            np.testing.assert_allclose(getattr(ra.metrics, name), getattr(rb.metrics, name), rtol=TOL, atol=0)
        np.testing.assert_allclose(ra.metrics.ce_l1, rb.metrics.ce_l1, rtol=TOL, atol=0)
        assert set(ra.extra) == set(rb.extra)
        for key, v in rb.extra.items():
            if isinstance(v, np.ndarray):
                np.testing.assert_allclose(ra.extra[key], v, rtol=TOL, atol=TOL, err_msg=key)
            else:
                assert ra.extra[key] == v, key


def test_compiled_loop_equals_the_per_step_loop_with_actuators_faults_supervisor_and_noise(ref, case):
    plants, ctrls = _batch(case)
    # a tight safe set so that some runs trip within the horizon, bounds and a rate limit so that
    # the fault ride-through acts on the noisy measurements, and per-run noise
    sup = SupervisorSettings(max_theta=0.05)  # the adaptive runs leave it, the LQR (run 1) cannot
    lo = ref.x_ref.min(axis=0) - 0.02 * np.ptp(ref.x_ref, axis=0)
    faults = FaultSettings(lower=lo, rate_limit=(0.05, 0.01))
    scale = np.array([0.0, 0.0, 1.0, 1.0])[:, None, None] * 0.03 * np.ptp(ref.x_ref, axis=0)  # two runs noise-free
    noise = np.random.default_rng(5).normal(0.0, 1.0, (len(plants), ref.n_samples, 2)) * scale
    kw = dict(actuators=ghx_actuators(), supervisor=sup, faults=faults, measurement_noise=noise)
    fast = simulate_sampled(plants, ctrls, ref, engine="compiled", **kw)
    slow = simulate_sampled(plants, ctrls, ref, engine="python", **kw)
    _assert_same(fast, slow)
    events = [r.extra["supervisor"]["events"] for r in slow.runs]
    assert any(events) and not all(events)  # both branches of the supervisor ran
    assert any(r.extra["faults"]["out_of_range"] for r in slow.runs)
    assert all(np.any(r.extra["u_cmd"] != r.u) for r in slow.runs)  # the actuators limited some command


def test_compiled_loop_equals_the_per_step_loop_for_a_frozen_run_and_shared_noise(ref, case):
    plants, ctrls = _batch(case)
    # a bound the first run's state crosses late: that run is frozen from then on
    noise = np.random.default_rng(1).normal(0.0, 0.01, (ref.n_samples, 2))
    kw = dict(measurement_noise=noise, actuators=ghx_actuators())
    free = simulate_sampled(plants[:1], ctrls[:1], ref, engine="python", **kw)
    kw["divergence_bound"] = 0.999 * float(np.max(np.abs(free.runs[0].x)))
    fast = simulate_sampled(plants, ctrls, ref, engine="compiled", **kw)
    slow = simulate_sampled(plants, ctrls, ref, engine="python", **kw)
    assert slow.diverged.any()
    _assert_same(fast, slow)
    no_keep = simulate_sampled(plants, ctrls, ref, engine="compiled", keep_trajectories=False, **kw)
    for a, b in zip(no_keep.metrics, slow.metrics):
        np.testing.assert_allclose(a.mae, b.mae, rtol=TOL, atol=0)


def test_compiled_loop_equals_the_per_step_loop_for_the_added_laws(ref, case):
    plant = case.plants["mrac_explicit_d"]
    ctrls = [mrac_controller(plant, mrac_cl_settings(), tracker=case.tracker, name="mrac_cl"),
             l1_controller(plant, l1_settings(), tracker=case.tracker, name="l1")]
    short = ref.truncate(300)
    kw = dict(actuators=ghx_actuators())
    fast = simulate_sampled([plant] * 2, ctrls, short, engine="compiled", **kw)
    slow = simulate_sampled([plant] * 2, ctrls, short, engine="python", **kw)
    _assert_same(fast, slow)
    assert "stack_rank" in slow.runs[0].extra and "l1_xhat" in slow.runs[1].extra


def test_auto_picks_the_compiled_loop_only_for_controllers():
    class Fixed:
        """A controller with its own step(): the per-step loop runs it."""

        def step(self, t, x, x_ref, u_ref):
            return np.asarray(u_ref, float)

    nom = ghx_model()
    ref = synthetic_experiment().reference().truncate(50)
    plant = Plant.nominal_plant(nom)
    res = simulate_sampled([plant], [Fixed()], ref)  # auto: the per-step loop, no error
    np.testing.assert_array_equal(res.runs[0].u, ref.u_ref)
    with pytest.raises(ValidationError, match="compiled loop"):
        simulate_sampled([plant], [Fixed()], ref, engine="compiled")
    with pytest.raises(ValidationError, match="engine"):
        simulate_sampled([plant], [lqr_controller(LQRTracker(nom))], ref, engine="fast")


@pytest.mark.parametrize("engine", ["compiled", "python"])
def test_measurement_noise_reaches_the_controller_only(engine):
    # LQR on the nominal GHX at 1 s through the actuators, the controller fed x + noise: written out
    # with scipy's matrix exponential for the plant and the LQR law by hand
    nom = ghx_model()
    act = ghx_actuators()
    ref = synthetic_experiment().reference().truncate(400)
    noise = np.random.default_rng(3).normal(0.0, 1.0, (ref.n_samples, 2)) * np.array([0.01, 2.0])
    got = simulate_sampled([Plant.nominal_plant(nom)], [lqr_controller(LQRTracker(nom))], ref, actuators=act,
                           measurement_noise=noise, engine=engine).runs[0]
    xs, us = zoh_lqr_through_actuators(nom.A, nom.B, nom.D, lqr_gain(nom.A, nom.B), ref.t, ref.x_ref, ref.u_ref,
                                       act.lower, act.upper, act.rate, noise)
    np.testing.assert_allclose(got.u, us, rtol=1e-8, atol=1e-9)
    rel = np.max(np.abs(got.x - xs), axis=0) / np.max(np.abs(xs), axis=0)
    assert np.all(rel < 1e-7), rel
    # the metrics are the true state's, not the measurement's
    np.testing.assert_allclose(got.metrics.mae, np.abs(xs - ref.x_ref).mean(axis=0), rtol=1e-7)
    clean = simulate_sampled([Plant.nominal_plant(nom)], [lqr_controller(LQRTracker(nom))], ref, actuators=act,
                             engine=engine).runs[0]
    assert np.max(np.abs(clean.u - got.u)) > 1e-3


@pytest.mark.parametrize("noise, match", [(np.zeros((3, 2)), "shape"), (np.full((50, 2), np.nan), "non-finite"),
                                          ("loud", "numbers")])
def test_bad_measurement_noise_is_refused(noise, match):
    nom = ghx_model()
    ref = synthetic_experiment().reference().truncate(50)
    with pytest.raises(ValidationError, match=match):
        simulate_sampled([Plant.nominal_plant(nom)], [lqr_controller(LQRTracker(nom))], ref, measurement_noise=noise)


def test_compiled_loop_equals_the_per_step_loop_with_measured_exogenous_inputs():
    from adaptive_ies.control.mrac import MRACSettings
    from adaptive_ies.models.linear import LinearModel

    nom = ghx_model()
    E = nom.B @ np.array([[0.02, -0.01], [0.03, 0.05]])
    with_w = LinearModel(nom.A, nom.B, nom.D, E=E, exogenous=("T_pump_in", "T_heater_out"))
    ref = synthetic_experiment().reference().truncate(300)
    w = np.column_stack([20 + 5 * np.sin(ref.t / 50), 60 + 10 * np.cos(ref.t / 80)])
    plant = Plant.nominal_plant(with_w)
    tracker = LQRTracker(with_w)
    ctrls = [lqr_controller(tracker), mrac_controller(plant, MRACSettings(gamma=10.0, q_lyap=1e-6), tracker=tracker)]
    kw = dict(w=w, actuators=ghx_actuators())
    _assert_same(simulate_sampled([plant] * 2, ctrls, ref, engine="compiled", **kw),
                 simulate_sampled([plant] * 2, ctrls, ref, engine="python", **kw))


def test_compiled_loop_equals_the_per_step_loop_on_a_nonlinear_plant(ref, case):
    """A matched nonlinearity: the plant keeps the DOPRI5 in both paths (a linear plant beside it takes the exact step)."""
    lin = case.plants["mrac_explicit_d"]
    nl = Plant(lin.model, lin.nominal, theta_nl=0.3 * np.eye(2), basis=lin.basis, name="matched")
    assert nl.has_nonlinearity and not lin.has_nonlinearity
    ctrl = case.controllers["mrac_explicit_d"]
    kw = dict(actuators=ghx_actuators())
    fast = simulate_sampled([nl, lin], [ctrl, ctrl], ref, engine="compiled", **kw)
    slow = simulate_sampled([nl, lin], [ctrl, ctrl], ref, engine="python", **kw)
    _assert_same(fast, slow)
    assert not np.array_equal(fast.runs[0].x, fast.runs[1].x)
