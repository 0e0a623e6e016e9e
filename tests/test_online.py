"""The online controller: equivalence with the sampled batch, an independent oracle, faults."""

from __future__ import annotations

import math
from dataclasses import replace
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from oracle import GHX_A, GHX_B, GHX_D, ghx_perturbed, lqr_gain, lyapunov, paper_initial, zoh_lqr_through_actuators

from adaptive_ies.models.data import load_teds_csv
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.online.controller import FaultSettings, OnlineController
from adaptive_ies.online.sampled import PlantStepper, simulate_sampled
from adaptive_ies.simulation.simulate import simulate
from adaptive_ies.studies.study import CASES, StudyPreset, ghx_case

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds"


def teds_reference(n_samples: int | None = None):
    path = DATA / "experiment_ghx_formatted.csv"
    if not path.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"TEDS data missing at {path} (CI must provide ../shared/data/teds)")
        pytest.skip(f"TEDS data not found at {path}; it comes from aims-umich/TEDS_DT_AL (see shared/data/teds/README.md)")
    ref = load_teds_csv(path).reference()
    return ref if n_samples is None else ref.truncate(n_samples)


PAPER = StudyPreset("paper")
FAST = StudyPreset("fast", gamma=10.0, q_lyap=1e-6)


@pytest.mark.parametrize("case", CASES)
def test_online_loop_reproduces_sampled_batch_on_ghx(case):
    ref = teds_reference(1500)
    study = ghx_case(case, 1.5, FAST, controllers=("mrac", "mrac_explicit_d"))
    names = list(study.controllers)
    batch = simulate_sampled([study.plants[k] for k in names], [study.controllers[k] for k in names], ref)
    for i, name in enumerate(names):
        ctl = OnlineController(study.controllers[name])
        stepper = PlantStepper([study.plants[name]])
        x = ref.x_ref[0].copy()
        xs, us = [], []
        for k, tk in enumerate(ref.t):
            u = ctl.step(tk, x, ref.x_ref[k], ref.u_ref[k])
            xs.append(x)
            us.append(u)
            if k + 1 < ref.n_samples:
                x = stepper.advance(tk, ref.t[k + 1], x[None], u[None])[0]
        run = batch.runs[i]
        for mine, theirs in ((np.array(xs), run.x), (np.array(us), run.u)):
            scale = np.max(np.abs(theirs), axis=0)
            assert np.max(np.abs(mine - theirs) / scale) <= 1e-9
        assert np.max(np.abs(ctl.theta - run.theta[-1])) <= 1e-9 * np.max(np.abs(run.theta[-1]))


def _oracle_sampled(case, ref, preset=FAST, mu=1.5):
    """The sampled-data definition of ``mrac_explicit_d`` on the GHX study's ``case``, written out from
    the spec with scipy alone (nothing from the package's design): the LQR by scipy's Riccati
    solver, ``P_l`` by its Lyapunov solver, Theta(0) by the paper's Table 2, the perturbed plant of
    spec section 4; x_r by LSODA with r linear over the sample, Theta by the trapezoid of the
    sampled error and regressor (docs/online.md), the plant by LSODA with the input held."""
    Ap, Bp, Dp = ghx_perturbed(mu)
    theta_lr = np.zeros((2, 2)) if case == "no_disturbance" else np.eye(2)
    K = lqr_gain(GHX_A, GHX_B, preset.Q, preset.R)
    A_m = GHX_A - GHX_B @ K  # the reference system: the nominal model under the LQR (B_m = B_r, d_m = D_r)
    G = preset.gamma * GHX_B.T @ lyapunov(A_m, preset.q_lyap)
    theta = paper_initial(GHX_B, Bp, GHX_D, Dp, K, theta_lr, explicit_d=True)
    x = ref.x_ref[0].copy()
    xr = x.copy()
    prev = None
    xs = []
    for k, tk in enumerate(ref.t):
        r = K @ ref.x_ref[k] + ref.u_ref[k]
        if prev is not None:
            dt = tk - prev["t"]
            f = lambda s, y: A_m @ y + GHX_B @ (prev["r"] + (s / dt) * (r - prev["r"])) + GHX_D  # noqa: E731
            xr = solve_ivp(f, (0, dt), xr, method="LSODA", rtol=1e-12, atol=1e-12).y[:, -1]
        xi = np.concatenate([r, np.sin(x), x, [1.0]])
        e = x - xr
        if prev is not None:
            a = math.exp(-preset.sigma * dt)
            theta = a * theta - (dt / 2) * (a * np.outer(G @ prev["e"], prev["xi"]) + np.outer(G @ e, xi))
        u = theta @ xi
        xs.append(x)
        prev = {"t": tk, "r": r, "e": e, "xi": xi}
        if k + 1 < ref.n_samples:
            g = lambda s, y: Ap @ y + Bp @ u + Dp + GHX_B @ (theta_lr @ np.sin(y))  # noqa: E731
            x = solve_ivp(g, (tk, ref.t[k + 1]), x, method="LSODA", rtol=1e-11, atol=1e-11).y[:, -1]
    return np.array(xs)


@pytest.mark.parametrize("case", CASES)
def test_sampled_loop_matches_independent_oracle(case):
    ref = teds_reference(120)
    study = ghx_case(case, 1.5, FAST, controllers=("mrac_explicit_d",))
    plant, design = study.plants["mrac_explicit_d"], study.controllers["mrac_explicit_d"]
    run = simulate_sampled([plant], [design], ref, max_step=0.05).runs[0]
    want = _oracle_sampled(case, ref)
    assert np.max(np.abs(run.x - want) / np.max(np.abs(want), axis=0)) < 1e-6


@pytest.mark.parametrize("case, bound", [("no_disturbance", 9e-4), ("matched_disturbance", 1.6e-3)])
def test_sampled_is_close_to_continuous_at_1s_on_ghx(case, bound):
    """docs/online.md: with the paper preset the 1 s loop is within 9e-4 (1.6e-3 with the matched
    disturbance) of the continuous one, relative to the state's largest magnitude."""
    ref = teds_reference(1200)
    study = ghx_case(case, 1.5, PAPER, controllers=("mrac",))
    plant, design = study.plants["mrac"], study.controllers["mrac"]
    cont = simulate(plant, design, ref)
    samp = simulate_sampled([plant], [design], ref).runs[0]
    rel = np.max(np.abs(samp.x - cont.x), axis=0) / np.max(np.abs(cont.x), axis=0)
    assert np.all(rel < bound)


def _resampled(ref, k):
    """``ref`` at ``k`` samples a second, linear between the 1 s samples (as both simulators read it)."""
    t = np.arange((ref.n_samples - 1) * k + 1) / k + ref.t[0]

    def lin(v):
        return None if v is None else np.column_stack([np.interp(t, ref.t, v[:, j]) for j in range(v.shape[1])])

    return replace(ref, t=t, x_ref=lin(ref.x_ref), u_ref=lin(ref.u_ref), w=lin(ref.w))


def test_sampled_converges_to_continuous_as_the_period_shrinks():
    """docs/online.md: with Gamma = 10 the adaptive loop is too fast for 1 s samples (it tracks far
    worse than the continuous loop), and the sampled loop converges to the continuous one as the
    period shrinks, to 0.5 % of the state range at 1/16 s, at first order (the trapezoid on a
    sampled error and a held input)."""
    ref = teds_reference(1200)
    study = ghx_case("no_disturbance", 1.5, FAST, controllers=("mrac",))
    plant, design = study.plants["mrac"], study.controllers["mrac"]
    cont = simulate(plant, design, ref)
    err = {}
    for k in (1, 16, 32):
        x = simulate_sampled([plant], [design], _resampled(ref, k)).runs[0].x[::k]
        err[k] = np.max(np.max(np.abs(x - cont.x), axis=0) / np.ptp(cont.x, axis=0))
    assert err[1] > 0.3  # "far worse" at 1 s
    assert err[16] <= 5e-3
    assert 1.6 <= err[16] / err[32] <= 2.6  # halving the period halves the error


# ---------------------------------------------------------------- faults

def _ghx_online(faults=FaultSettings()):
    study = ghx_case("no_disturbance", 1.5, FAST, controllers=("mrac",))
    return study, OnlineController(study.controllers["mrac"], faults)


def _drive(ctl, stepper, ref, faults_at=(), kind="nan"):
    x = ref.x_ref[0].copy()
    out = []
    for k, tk in enumerate(ref.t):
        meas = x
        if k in faults_at:
            meas = {"nan": np.array([np.nan, x[1]]), "none": None, "big": x + 1e6}[kind]
        theta_before = ctl.theta.copy()
        u = ctl.step(tk, meas, ref.x_ref[k], ref.u_ref[k])
        out.append((k, u.copy(), theta_before, ctl.theta.copy(), ctl.mode))
        if k + 1 < ref.n_samples:
            x = stepper.advance(tk, ref.t[k + 1], x[None], u[None])[0]
    return out


@pytest.mark.parametrize("kind,name", [("nan", "nonfinite"), ("none", "missing"), ("big", "out_of_range")])
def test_fault_freezes_adaptation_and_holds_input(kind, name):
    ref = teds_reference(200)
    study, ctl = _ghx_online(FaultSettings(lower=[-100, -1000], upper=[100, 5000]))
    stepper = PlantStepper([study.plants["mrac"]])
    bad = set(range(50, 60))
    rows = _drive(ctl, stepper, ref, bad, kind)
    for k, u, th0, th1, mode in rows:
        if k in bad or k == 60:  # the fault and the first interval after it do not adapt
            np.testing.assert_array_equal(th0, th1)
        if k in bad:
            np.testing.assert_array_equal(u, rows[49][1])
            assert mode == "fault"
    assert ctl.faults[name] == 10 and sum(ctl.faults.values()) == 10
    assert np.all(np.isfinite(ctl.theta))
    assert not np.array_equal(rows[61][2], rows[61][3])  # adaptation resumed


def test_nominal_fallback_uses_lqr_on_last_good_measurement():
    ref = teds_reference(100)
    study, ctl = _ghx_online(FaultSettings(fallback="nominal"))
    x_good = ref.x_ref[0] + np.array([0.01, 1.0])
    ctl.step(0.0, x_good, ref.x_ref[0], ref.u_ref[0])
    u = ctl.step(1.0, None, ref.x_ref[1], ref.u_ref[1])
    K = lqr_gain(GHX_A, GHX_B, FAST.Q, FAST.R)  # scipy's Riccati solution, not the study's tracker
    np.testing.assert_allclose(u, -K @ (x_good - ref.x_ref[1]) + ref.u_ref[1], rtol=1e-9)


def test_recovery_is_rate_limited():
    ref = teds_reference(300)
    rate = 0.02
    study, ctl = _ghx_online(FaultSettings(fallback="hold", rate_limit=rate))
    stepper = PlantStepper([study.plants["mrac"]])
    bad = set(range(100, 160))
    rows = _drive(ctl, stepper, ref, bad, "nan")
    jumps = [np.max(np.abs(rows[k][1] - rows[k - 1][1])) for k in range(100, 300)]
    # while faulted (samples 100..159) and at the resumption (160) the input moves by at most rate * dt
    assert max(jumps[:61]) <= rate * 1.0 + 1e-15
    # then the gap to the adaptive command closes and control is adaptive again
    assert ctl.mode == "ok"


def test_stale_and_backwards_time():
    _, ctl = _ghx_online(FaultSettings(max_age=5.0))
    xr, ur = np.array([0.5, 20.0]), np.array([0.5, 0.7])
    ctl.step(0.0, xr, xr, ur, t_meas=0.0)
    ctl.step(1.0, xr, xr, ur, t_meas=0.0)  # not newer than the last accepted one
    ctl.step(10.0, xr, xr, ur, t_meas=2.0)  # 8 s old
    ctl.step(11.0, xr, xr, ur, t_meas=11.5)  # from the future
    assert ctl.faults["stale"] == 3
    with pytest.raises(ValidationError, match="backwards"):
        ctl.step(5.0, xr, xr, ur)
    with pytest.raises(ValidationError, match="x_ref"):
        ctl.step(12.0, xr, [np.nan, 1.0], ur)
    with pytest.raises(ValidationError, match="entries"):
        ctl.step(12.0, [1.0, 2.0, 3.0], xr, ur)


def test_any_vector_form_gives_the_same_input_and_compiles_nothing_new():
    """Lists, tuples, strided and read-only arrays take the checked path; float64 vectors go
    straight to the kernel, which checks their sizes. Every form gives the same input, bit for bit,
    with the step's one compiled signature."""
    from adaptive_ies.online.kernel import step_packed

    xr, ur = np.array([0.5, 20.0]), np.array([0.5, 0.7])
    xs = [np.array([0.5, 20.0]) + np.array([0.01, 1.0]) * k for k in range(6)]
    forms = [lambda v: v, lambda v: list(v), lambda v: tuple(float(a) for a in v),
             lambda v: np.repeat(np.asarray(v, dtype=float), 2)[::2], _readonly]
    ref_ctl, outs = _ghx_online(FaultSettings())[1], []
    for k, x in enumerate(xs):
        outs.append(ref_ctl.step(float(k), x, xr, ur))
    for form in forms:
        ctl = _ghx_online(FaultSettings())[1]
        for k, x in enumerate(xs):
            np.testing.assert_array_equal(ctl.step(float(k), form(x), form(xr), form(ur)), outs[k])
    assert len(step_packed.signatures) == 1
    with pytest.raises(ValidationError, match="u_ref: expected 2 entries"):
        ctl.step(10.0, xr, xr, np.zeros(3))
    with pytest.raises(ValidationError, match="x: expected 2 entries"):
        ctl.step(10.0, np.zeros(1), xr, ur)
    assert ctl.steps == len(xs)  # the refused calls changed nothing


def _readonly(v):
    out = np.array(v, dtype=float)
    out.flags.writeable = False
    return out


def test_irregular_sampling_matches_exact_reference_model():
    # LQR only (no adaptation): x_r must be the exact solution with r linear between calls
    study = ghx_case("no_disturbance", 1.5, PAPER, controllers=("lqr_perturbed",))
    design = study.controllers["lqr_perturbed"]
    ctl = OnlineController(design, rtol=1e-12)  # the reference model's integration, tighter than the default 1e-8
    rm = design.reference
    times = [0.0, 0.3, 1.7, 1.71, 4.0]
    xref = np.array([[0.5, 20.0], [0.52, 21.0], [0.55, 25.0], [0.55, 25.1], [0.6, 30.0]])
    uref = np.array([[0.5, 0.7]] * 5)
    xr = xref[0].copy()
    ctl.step(times[0], xref[0], xref[0], uref[0])
    for k in range(1, 5):
        dt = times[k] - times[k - 1]
        r0, r1 = rm.K_r @ xref[k - 1] + uref[k - 1], rm.K_r @ xref[k] + uref[k]
        # Van Loan form written independently: w = [x_r; r(s); dr; 1], r(s) ramps from r0 by dr/dt
        n, m = 2, 2
        M = np.zeros((n + 2 * m + 1, n + 2 * m + 1))
        M[:n, :n], M[:n, n:n + m], M[:n, -1] = rm.A_m, rm.B_m, rm.d_m
        M[n:n + m, n + m:n + 2 * m] = np.eye(m) / dt
        w = expm(M * dt) @ np.concatenate([xr, r0, r1 - r0, [1.0]])
        xr = w[:n]
        ctl.step(times[k], xref[k], xref[k], uref[k])
        np.testing.assert_allclose(ctl.x_r, xr, rtol=1e-10)


# ---------------------------------------------------------------- engines

def _drive_mixed(ctl, stepper, ref, rng):
    """A loop with every fault kind and irregular timestamps; returns inputs and estimates per call."""
    x = ref.x_ref[0].copy()
    rows = []
    for k, tk in enumerate(ref.t):
        meas, tm = x, float(tk)
        roll = rng.random()
        if roll < 0.05:
            meas = None
        elif roll < 0.10:
            meas = np.array([x[0], np.inf])
        elif roll < 0.15:
            meas = x + 1e6
        elif roll < 0.20:
            tm = float(tk) - 50.0  # stale
        u = ctl.step(tk, meas, ref.x_ref[k], ref.u_ref[k], t_meas=tm)
        rows.append(np.concatenate([u, ctl.theta.ravel(), ctl.x_r, [len(ctl.mode)]]))
        if k + 1 < ref.n_samples:
            x = stepper.advance(tk, ref.t[k + 1], x[None], u[None])[0]
    return np.array(rows)


@pytest.mark.parametrize("fallback", ["hold", "nominal"])
def test_features_evaluated_in_python_equal_the_compiled_ones(fallback):
    # "sin(x0)*1" is not a feature the kernel compiles: phi(x) is evaluated in Python and passed in;
    # under faults, holds and fallbacks it must give the compiled sin basis's numbers
    from dataclasses import replace

    from adaptive_ies.models.basis import expression_basis

    ref = teds_reference(400)
    study = ghx_case("matched_disturbance", 1.5, FAST, controllers=("mrac",))
    design = study.controllers["mrac"]
    designs = [design, replace(design, basis=expression_basis(["sin(x0)*1", "sin(x1)*1"], 2))]
    faults = FaultSettings(lower=[-100, -1000], upper=[100, 5000], max_age=10.0, fallback=fallback, rate_limit=0.05)
    runs = []
    for design in designs:
        ctl = OnlineController(design, faults)
        runs.append(_drive_mixed(ctl, PlantStepper([study.plants["mrac"]]), ref, np.random.default_rng(7)))
        assert sum(ctl.faults.values()) > 40
    compiled, python = runs
    np.testing.assert_allclose(python, compiled, rtol=1e-12, atol=1e-12 * np.max(np.abs(compiled)))


def test_unknown_engine_is_refused():
    study = ghx_case("no_disturbance", 1.5, FAST, controllers=("mrac",))
    with pytest.raises(ValidationError, match="engine must be one of"):
        OnlineController(study.controllers["mrac"], engine="fortran")


def test_matched_exogenous_input_online_is_cancelled_and_checkpointed(tmp_path):
    # E = B M (matched): with w constant over the intervals, the held feed-forward -B^+ E w cancels E w
    # exactly in the sampled loop; a checkpoint carries the last w, so a restored controller continues
    # bitwise with a varying w
    from adaptive_ies.control.lqr import LQRTracker
    from adaptive_ies.control.mrac import lqr_controller
    from adaptive_ies.models.linear import LinearModel, ghx_model
    from adaptive_ies.models.plant import Plant
    from adaptive_ies.online.checkpoint import load_checkpoint, save_checkpoint

    nom = ghx_model()
    E = nom.B @ np.array([[0.02, -0.01], [0.03, 0.05]])
    with_w = LinearModel(nom.A, nom.B, nom.D, E=E, exogenous=("T_pump_in", "T_heater_out"))
    ref = teds_reference(300)
    w_const = np.tile([20.0, 60.0], (ref.t.size, 1))
    w = np.column_stack([20 + 5 * np.sin(ref.t / 50), 60 + 10 * np.cos(ref.t / 80)])
    base = simulate_sampled([Plant.nominal_plant(nom)], [lqr_controller(LQRTracker(nom))], ref)
    design = lqr_controller(LQRTracker(with_w))
    got = simulate_sampled([Plant.nominal_plant(with_w)], [design], ref, w=w_const)
    np.testing.assert_allclose(got.runs[0].x, base.runs[0].x, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValidationError, match="exogenous"):
        simulate_sampled([Plant.nominal_plant(with_w)], [design], ref)

    stepper = PlantStepper([Plant.nominal_plant(with_w)])

    def run(ctl, x, k0, k1):
        us = []
        for k in range(k0, k1):
            u = ctl.step(ref.t[k], x, ref.x_ref[k], ref.u_ref[k], w=w[k])
            us.append(u)
            x = stepper.advance(ref.t[k], ref.t[k + 1], x[None], u[None], w[k], w[k + 1])[0]
        return x, np.array(us)

    full = OnlineController(design)
    _, u_full = run(full, ref.x_ref[0].copy(), 0, 200)
    first = OnlineController(design)
    x_mid, u_a = run(first, ref.x_ref[0].copy(), 0, 120)
    resumed = load_checkpoint(save_checkpoint(tmp_path / "w.json", first), design)
    _, u_b = run(resumed, x_mid, 120, 200)
    assert np.vstack([u_a, u_b]).tobytes() == u_full.tobytes()


def test_sampled_loop_with_actuators_matches_an_independent_zoh_oracle():
    # LQR on the nominal GHX at 1 s through the GHX actuators (valve [0, 1], pump [0.15, 0.85] kg/s,
    # rate limits): written out with scipy's matrix exponential and a hand-written rate limit and clip
    from adaptive_ies.control.lqr import LQRTracker
    from adaptive_ies.control.mrac import lqr_controller
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.models.linear import ghx_model
    from adaptive_ies.models.plant import Plant

    nom = ghx_model()
    act = ghx_actuators()
    ref = teds_reference(600)
    design = lqr_controller(LQRTracker(nom))
    got = simulate_sampled([Plant.nominal_plant(nom)], [design], ref, actuators=act).runs[0]
    # the oracle takes spec section 2's matrices and scipy's LQR, not ghx_model's or the tracker's
    xs, us = zoh_lqr_through_actuators(GHX_A, GHX_B, GHX_D, lqr_gain(GHX_A, GHX_B), ref.t, ref.x_ref, ref.u_ref,
                                       act.lower, act.upper, act.rate)
    np.testing.assert_allclose(got.u, us, rtol=1e-8, atol=1e-10)
    rel = np.max(np.abs(got.x - xs), axis=0) / np.max(np.abs(xs), axis=0)
    assert np.all(rel < 1e-7), rel
    assert np.all(got.u >= act.lower - 1e-15) and np.all(got.u <= act.upper + 1e-15)
    assert np.any(got.u == act.lower) or np.any(got.u == act.upper)  # a limit is active
    assert np.all(np.abs(np.diff(got.u, axis=0)) <= act.rate * 1.0 + 1e-12)
    assert np.max(np.abs(got.extra["u_cmd"] - got.u)) > 1e-3  # the command left the range
