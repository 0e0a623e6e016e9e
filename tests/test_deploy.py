"""The deployment study (``adaptive-ies deploy``) and the sampled loop's step() controllers.

Oracles: MAE computed by hand from the kept trajectories; the actuator limits themselves; the exact
zero-order-hold stepping of :func:`~adaptive_ies.control.zoh_loop.simulate_zoh` (matrix
exponentials, no integrator) for the MPC and the PID run through ``simulate_sampled``.
"""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_ies.cli import main
from adaptive_ies.control.mpc import MPCController, MPCSettings
from adaptive_ies.control.pid import PIDController, ghx_pid_settings
from adaptive_ies.control.zoh_loop import simulate_zoh
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.data import ReferenceTrajectory, synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import Plant, perturb
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.studies.deploy import (
    CASES,
    CONTROLLERS,
    MPC_CONTROLLERS,
    RATES,
    REFERENCES,
    run_deploy,
)

PER_INPUT = {"travel", "time_at_limit", "peak_rate", "hf_share"}
PER_RUN = {"inputs", "mae", "nmae", "ce_l1", "u_min", "u_max", "diverged", "cpu_s", "feasible_fraction"}


@pytest.fixture(scope="module")
def short():
    return run_deploy(synthetic_experiment(), n_samples=80, multipliers=(1.0, 1.5), tuning=True)


def test_metrics_structure(short):
    doc = short.metrics
    assert set(doc["cases"]) == set(CASES)
    names = ghx_actuators().names
    for case in CASES:
        assert set(doc["cases"][case]) == set(REFERENCES)
        for ref in REFERENCES:
            assert set(doc["cases"][case][ref]) == set(RATES)
            for rate in RATES:
                ctrls = doc["cases"][case][ref][rate]["controllers"]
                want = set(CONTROLLERS) if rate == "1s" else set(CONTROLLERS) - set(MPC_CONTROLLERS)
                assert set(ctrls) == want  # the MPCs run at the 1 s rate only
                for c in ctrls.values():
                    assert PER_RUN <= set(c)
                    assert set(c["inputs"]) == set(names)
                    assert all(set(v) == PER_INPUT for v in c["inputs"].values())
                    assert len(c["mae"]) == len(c["nmae"]) == 2 and 0.0 <= c["feasible_fraction"] <= 1.0
    keys = {"case", "reference", "rate", "multiplier", "controller", "nmae", "travel", "feasible_fraction", "diverged"}
    assert doc["sweep"] and all(keys <= set(r) for r in doc["sweep"])
    assert {r["multiplier"] for r in doc["sweep"]} == {1.0, 1.5}
    assert {"feasible_points", "all_points", "mpc_nominal", "runtime"} <= set(doc["targets"])
    assert doc["pareto"] and all(set(p["cases"]) == set(CASES) for p in doc["pareto"])


def test_nmae_divisor_is_the_clipped_lqr_perturbed(short):
    doc = short.metrics
    checked = 0
    for (case, ref, rate, mu, name), run in short.runs.items():
        if mu != 1.5 or name not in ("mrac_protected", "mrac", "mpc_oracle"):
            continue
        base = short.runs[(case, ref, rate, mu, "lqr_perturbed")]
        mae = np.mean(np.abs(run.x - run.target), axis=0)  # by hand, at the samples
        mae_base = np.mean(np.abs(base.x - base.target), axis=0)
        rec = doc["cases"][case][ref][rate]["controllers"][name]
        np.testing.assert_allclose(rec["mae"], mae, rtol=1e-9)
        np.testing.assert_allclose(rec["nmae"], mae / mae_base, rtol=1e-9)
        # the divisor is the clipped LQR's, so lqr_perturbed itself is 1 and lqr_nominal is not
        assert doc["cases"][case][ref][rate]["controllers"]["lqr_perturbed"]["nmae"] == [1.0, 1.0]
        checked += 1
    assert checked >= 8
    # where the divisor is (numerically) zero, nmae is null: mu = 1 on the feasible reference
    zero = [r for r in doc["sweep"] if r["reference"] == "feasible" and r["multiplier"] == 1.0
            and r["case"] == "no_disturbance" and r["controller"] == "mrac_protected"]
    assert zero and all(r["nmae"] == [None, None] for r in zero)


def test_clipped_inputs_never_leave_the_limits(short):
    act = ghx_actuators()
    for (_, _, rate, _, _), run in short.runs.items():
        assert np.all(run.u >= act.lower - 1e-12) and np.all(run.u <= act.upper + 1e-12)
        if rate == "1s":  # the whole actuator model: the rate limit holds too
            assert np.all(np.abs(np.diff(run.u, axis=0)) <= act.rate * np.diff(run.t)[:, None] + 1e-12)
    for r in short.metrics["cases"].values():
        for block in (b for ref in r.values() for b in ref.values()):
            for c in block["controllers"].values():
                assert np.all(np.array(c["u_min"]) >= act.lower - 1e-12)
                assert np.all(np.array(c["u_max"]) <= act.upper + 1e-12)


def _linear_task(T: int = 150):
    m = ghx_model()
    t = np.arange(T, dtype=float)
    u = np.column_stack([0.5 + 0.15 * np.sin(t / 25.0), 0.5 + 0.1 * np.cos(t / 40.0)])
    x = np.empty((T, 2))
    x[0] = [0.4, 100.0]
    for k in range(T - 1):  # a reachable reference: the model's own response, Euler at 1 s
        x[k + 1] = x[k] + m.A @ x[k] + m.B @ u[k] + m.D
    return m, t, x, u


def test_mpc_through_simulate_sampled_matches_exact_zoh_stepping():
    m, t, xr, ur = _linear_task()
    plant_model = perturb(m, 1.2)
    limits = {"lower": [0.0, 0.15], "upper": [1.0, 0.85], "rate": [0.02, 0.01]}
    settings = MPCSettings(horizon=20, **limits)
    a = MPCController(m, settings, u0=ur[0])
    b = MPCController(m, settings, u0=ur[0])
    zoh = simulate_zoh(a, plant_model, t, xr, ur, xr[0] + [0.05, -3.0])
    res = simulate_sampled([Plant.nominal_plant(plant_model)], [b], ReferenceTrajectory(t, xr, ur),
                           x0=xr[0] + [0.05, -3.0])
    run = res.runs[0]
    assert not res.diverged[0] and run.controller == "MPCController"
    # the limits are active (else the test would not exercise them), and both loops agree
    at_rate = np.isclose(np.abs(np.diff(run.u, axis=0)), limits["rate"], rtol=1e-6)
    at_bound = np.isclose(run.u, limits["lower"], atol=1e-9) | np.isclose(run.u, limits["upper"], atol=1e-9)
    assert at_rate.any() or at_bound.any()
    np.testing.assert_allclose(run.u[:-1], zoh.u, atol=1e-6)
    np.testing.assert_allclose(run.x, zoh.x, rtol=1e-7, atol=1e-7)
    assert run.extra["counts"]["solved"] + run.extra["counts"]["inaccurate"] == t.size


def test_pid_through_simulate_sampled_matches_exact_zoh_stepping():
    m, t, xr, ur = _linear_task(120)
    pid_a, pid_b = PIDController(m, ghx_pid_settings()), PIDController(m, ghx_pid_settings())
    zoh = simulate_zoh(pid_a, m, t, xr, ur, xr[0])
    run = simulate_sampled([Plant.nominal_plant(m)], [pid_b], ReferenceTrajectory(t, xr, ur)).runs[0]
    np.testing.assert_allclose(run.u[:-1], zoh.u, atol=1e-8)
    np.testing.assert_allclose(run.x, zoh.x, rtol=1e-8, atol=1e-8)


def test_simulate_sampled_refuses_an_object_without_step():
    from adaptive_ies.exceptions import ValidationError

    m, t, xr, ur = _linear_task(10)
    with pytest.raises(ValidationError, match="step"):
        simulate_sampled([Plant.nominal_plant(m)], [object()], ReferenceTrajectory(t, xr, ur))


@pytest.mark.parametrize("argv", [["--data", "no-such-file.csv"], ["--n-samples", "1"], ["--preset", "nope"]])
def test_cli_bad_input_one_line(tmp_path, capsys, argv):
    rc = main(["deploy", *argv, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and err.startswith("adaptive-ies: error:") and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_protected_law_with_its_supervisor_stays_bounded_at_one_second_with_faults():
    # issue 11's reliability target, on the embedded data (the real-data run is in the closing note):
    # at 1 s, with 20 % injected faults, the tuned MRAC diverges (issue 11's measurement) while
    # mrac_protected stays inside the divergence envelope, with ideal inputs and behind the GHX
    # actuators (then within their limits)
    from adaptive_ies.cli.replay import replay

    exp = synthetic_experiment()
    bare = replay(exp, controller="mrac", substeps=1, fault_rate=0.2)
    assert bare["diverged"]
    assert not replay(exp, controller="mrac_protected", substeps=1, fault_rate=0.2)["diverged"]
    prot = replay(exp, controller="mrac_protected", substeps=1, fault_rate=0.2, actuators="ghx")
    assert not prot["diverged"]
    assert prot["samples_run"] == exp.n_samples and prot["actuators_applied"] == "ghx"
    act = ghx_actuators()
    u = prot["trajectory"]["u"]
    assert np.all(u >= act.lower - 1e-12) and np.all(u <= act.upper + 1e-12)
    assert sum(prot["faults_injected"].values()) > 0.15 * exp.n_samples
