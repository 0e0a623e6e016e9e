"""Perturbed batches built as arrays (adaptive_ies.simulation.perturbed) against one Plant and one
controller object per run: the same arrays bit for bit, the same Monte Carlo results at both rates,
and a few draws simulated alone with simulate() / simulate_sampled() and, for the design, scipy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla

from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.control.mrac import MRACSettings, lqr_controller
from adaptive_ies.exceptions import DesignError, ValidationError
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.basis import named_basis
from adaptive_ies.models.data import synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.controller import OnlineController
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.online.supervisor import supervisor_slots
from adaptive_ies.simulation.loop import build_loop
from adaptive_ies.online.perturbed import perturbed_online, perturbed_plant_arrays
from adaptive_ies.simulation.perturbed import Design, designs_of, perturbed_loop, perturbed_plants
from adaptive_ies.simulation.signals import as_signal
from adaptive_ies.simulation.simulate import simulate
from adaptive_ies.studies import montecarlo as mc
from adaptive_ies.studies.study import StudyPreset

PRESET = StudyPreset("test", gamma=10.0, q_lyap=1e-6)
NOM = ghx_model()


@pytest.fixture(scope="module")
def short_ref():
    return synthetic_experiment().reference().truncate(160)


def _objects(values, targets, matched, preset=PRESET):
    """One Plant and one controller per run, as the Monte Carlo built them before (the reference)."""
    plants, ctrls = mc._draw_objects(NOM, targets, values, preset, matched)
    return (plants, ctrls, LQRTracker(NOM, preset.Q, preset.R), named_basis("sin", 2),
            np.eye(2) if matched else np.zeros((2, 2)))


def _draws(kind, size=40, seed=3):
    unc = mc.box_uncertainty(NOM) if kind == "box" else mc.gaussian_uncertainty(NOM)
    return unc.sample(np.random.default_rng(seed), size), [mc.parse_coefficient(c, NOM) for c in unc.coefficients]


def _bits(a):
    a = np.ascontiguousarray(a)
    return a.shape, a.dtype, a.tobytes()


@pytest.mark.parametrize("kind", ["box", "gaussian"])
@pytest.mark.parametrize("matched", [False, True])
def test_the_loop_built_as_arrays_equals_build_loop_over_objects_bit_for_bit(short_ref, kind, matched):
    values, targets = _draws(kind)
    plants, ctrls, tracker, basis, theta_nl = _objects(values, targets, matched)
    xs = as_signal("x_ref", short_ref.x_ref, short_ref.t, 2)
    us = as_signal("u_ref", short_ref.u_ref, short_ref.t, 2)
    old = build_loop(plants, ctrls, xs, us)
    new = perturbed_loop(perturbed_plants(NOM, targets, values, theta_nl=theta_nl, basis=basis),
                         designs_of(mc.MC_CONTROLLERS, PRESET, basis), tracker, xs, us)
    compared = 0
    for f in dataclasses.fields(old):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if isinstance(a, np.ndarray):
            assert _bits(a) == _bits(b), f.name
            compared += 1
    assert compared >= 20 and old.law_sizes == new.law_sizes == {}
    assert old.basis.names == new.basis.names and old.plant_basis.names == new.plant_basis.names


@pytest.mark.parametrize("matched", [False, True])
def test_the_online_buffers_built_as_arrays_equal_one_online_controller_per_run(matched):
    values, targets = _draws("box", size=12)
    plants, ctrls, tracker, basis, theta_nl = _objects(values, targets, matched)
    pp = perturbed_plants(NOM, targets, values, theta_nl=theta_nl, basis=basis)
    got = perturbed_online(pp, designs_of(mc.MC_CONTROLLERS, PRESET, basis), tracker)
    onl = [OnlineController(c) for c in ctrls]
    for i, o in enumerate(onl):
        assert _bits(got["B"][i, :o._B.size]) == _bits(o._B) and not got["B"][i, o._B.size:].any()
        assert _bits(got["J"][i, :o._J.size]) == _bits(o._J)
        assert _bits(got["theta_nom"][i, :o._theta_nominal.size]) == _bits(o._theta_nominal)
        assert np.array_equal(got["adapted"][i, :o._adapted.size], o._adapted)
        assert np.array_equal(got["at"][i], supervisor_slots(o))
    arrays = perturbed_plant_arrays(pp, len(mc.MC_CONTROLLERS))
    from adaptive_ies.online.sampled import PlantStepper
    from adaptive_ies.online.sampled_kernel import plant_arrays

    want = plant_arrays(PlantStepper(plants))
    for key in ("A", "B", "E", "D", "BrTh", "F", "I", "W"):
        assert _bits(arrays[key]) == _bits(want[key]), key


def test_theta0_of_the_paper_rule_against_its_formula_with_scipy():
    """Theta(0) per draw from Table 2 written out here: Lambda_0 = 0.8 B_r^-1 B, theta_r = Lambda_0^-1,
    theta_x = -K (K from scipy's Riccati solution), theta_1 = -0.75 Lambda_0^-1 B_r^-1 (D - D_r)."""
    values, targets = _draws("box", size=5)
    pp = perturbed_plants(NOM, targets, values)
    basis = named_basis("sin", 2)
    tracker = LQRTracker(NOM, PRESET.Q, PRESET.R)
    loop = perturbed_loop(pp, [Design("mrac_explicit_d", MRACSettings(gamma=10.0, q_lyap=1e-6, explicit_d=True,
                                                                        basis=basis))], tracker,
                          as_signal("x_ref", np.zeros((2, 2)), np.array([0.0, 1.0]), 2),
                          as_signal("u_ref", np.zeros((2, 2)), np.array([0.0, 1.0]), 2))
    P = sla.solve_continuous_are(NOM.A, NOM.B, 10.0 * np.eye(2), 1000.0 * np.eye(2))
    K = NOM.B.T @ P / 1000.0
    Br_inv = np.linalg.inv(NOM.B)
    for i in range(5):
        lam0_inv = np.linalg.inv(0.8 * Br_inv @ pp.B[i])
        theta = loop.z0[i, 4:].reshape(2, 7)
        np.testing.assert_allclose(theta[:, :2], lam0_inv, rtol=1e-12)
        np.testing.assert_allclose(theta[:, 2:4], 0.0)
        np.testing.assert_allclose(theta[:, 4:6], -K, rtol=1e-9)
        np.testing.assert_allclose(theta[:, 6], -0.75 * lam0_inv @ Br_inv @ (pp.D[i] - NOM.D), rtol=1e-12)
        # the plant: the nominal with the draw's four entries written in
        for (mat, idx), v in zip(targets, values[i]):
            assert getattr(pp, mat)[(i, *idx)] == v
        # the adaptation gain G = Gamma B_r^T P_l with P_l from scipy's Lyapunov solver
        P_l = sla.solve_continuous_lyapunov((NOM.A - NOM.B @ K).T, -1e-6 * np.eye(2))
        np.testing.assert_allclose(loop.G[i], 10.0 * NOM.B.T @ P_l, rtol=1e-7)


@pytest.mark.parametrize("rate", ["continuous", "1s"])
@pytest.mark.parametrize("matched", [False, True])
def test_montecarlo_chunks_built_as_arrays_equal_the_per_run_objects(short_ref, rate, matched):
    values, targets = _draws("box", size=7, seed=11)
    task = {"nominal": NOM, "reference": short_ref, "preset": PRESET, "engine": "numba" if rate == "continuous" else "auto",
            "matched_disturbance": matched, "targets": targets, "rate": rate,
            "actuators": ghx_actuators() if rate == "1s" else None, "values": values, "index": np.arange(7)}
    new, old = mc._chunk(task), mc._chunk({**task, "build": "objects"})
    assert set(new) == set(old)
    for key in old:
        assert _bits(new[key]) == _bits(old[key]), key


def test_a_few_draws_of_the_study_simulated_alone(short_ref):
    """Draws 0 and 3 of a 1s and a continuous study, each run alone with simulate_sampled() / simulate()."""
    unc = mc.box_uncertainty(NOM)
    values = unc.sample(np.random.default_rng(5), 4)
    targets = [mc.parse_coefficient(c, NOM) for c in unc.coefficients]
    for rate in ("continuous", "1s"):
        res = mc.run_montecarlo(short_ref, unc, mc.MonteCarloSettings(samples=4, seed=5, preset=PRESET, chunk_size=3,
                                                                      rate=rate), workers=1)
        np.testing.assert_array_equal(res.values, values)
        plants, ctrls, *_ = _objects(values, targets, False)
        tracker = LQRTracker(NOM, PRESET.Q, PRESET.R)
        base_plant, base_ctl = Plant.nominal_plant(NOM), lqr_controller(tracker, named_basis("sin", 2))
        for i in (0, 3):
            for c in range(3):
                run = 3 * i + c
                if rate == "1s":
                    one = simulate_sampled([plants[run]], [ctrls[run]], short_ref, actuators=ghx_actuators(),
                                           keep_trajectories=False).metrics[0]
                    base = simulate_sampled([base_plant], [base_ctl], short_ref, actuators=ghx_actuators(),
                                            keep_trajectories=False).metrics[0]
                else:
                    one = simulate(plants[run], ctrls[run], short_ref).metrics
                    base = simulate(base_plant, base_ctl, short_ref).metrics
                np.testing.assert_allclose(res.nmae[i, c], one.mae / base.mae, rtol=1e-12)
                np.testing.assert_allclose(res.nce[i, c], one.ce_l1 / base.ce_l1, rtol=1e-12)


def test_bad_batches_are_refused_clearly():
    values, targets = _draws("box", size=3)
    with pytest.raises(ValidationError, match="shape"):
        perturbed_plants(NOM, targets, values[:, :2])
    with pytest.raises(ValidationError, match="non-finite"):
        perturbed_plants(NOM, targets, np.where(values == values[1, 1], np.nan, values))
    singular = values.copy()
    singular[1, 1:3] = 0.0  # B[1,0] = B[1,1] = 0: the plant's second row of B vanishes
    pp = perturbed_plants(NOM, targets, singular)
    basis = named_basis("sin", 2)
    xs = as_signal("x_ref", np.zeros((2, 2)), np.array([0.0, 1.0]), 2)
    with pytest.raises(DesignError, match="draw 1"):
        perturbed_loop(pp, designs_of(["mrac"], PRESET, basis), LQRTracker(NOM, 10.0, 1000.0), xs, xs)
    with pytest.raises(ValidationError, match="one by one"):
        perturbed_loop(perturbed_plants(NOM, targets, values),
                       [Design("mrac", MRACSettings(gamma=1.0, leak_to="initial", sigma=1e-3, basis=basis))],
                       LQRTracker(NOM, 10.0, 1000.0), xs, xs)


def test_the_sampled_loop_gives_every_run_the_same_bits_in_one_block_or_three(short_ref):
    """run_arrays split over threads (its own work vectors per block) against one block, and the
    applied inputs recorded alone against the full record."""
    from adaptive_ies.online.sampled_kernel import run_arrays
    from adaptive_ies.simulation.metrics import MetricAccumulator

    values, targets = _draws("box", size=5, seed=8)
    pp = perturbed_plants(NOM, targets, values, basis=named_basis("sin", 2))
    designs = designs_of(mc.MC_CONTROLLERS, PRESET, pp.basis)
    tracker = LQRTracker(NOM, PRESET.Q, PRESET.R)
    pl = perturbed_plant_arrays(pp, 3)
    t, xr, ur = short_ref.t, np.ascontiguousarray(short_ref.x_ref), np.ascontiguousarray(short_ref.u_ref)
    got = []
    for threads, keep in ((1, True), (3, True), (3, "u")):
        ctl = perturbed_online(pp, designs, tracker)
        acc = MetricAccumulator(15, 2)
        out = run_arrays(ctl, pl, t, xr, ur, None, np.tile(xr[0], (15, 1)), None, ghx_actuators(), acc, keep, 1e8,
                         threads=threads)
        got.append((ctl["B"], out["U"], acc.abs_sum.copy(), acc.ce1.copy(), out["diverged"]))
    for other in got[1:]:
        for a, b in zip(got[0], other):
            assert _bits(a) == _bits(b)
    assert got[0][1].shape == (15, t.size, 2) and np.ptp(got[0][1]) > 0
