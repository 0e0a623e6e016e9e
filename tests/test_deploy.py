"""The deployment study (``adaptive-ies deploy``) and the sampled loop's step() controllers.

Oracles: MAE computed by hand from the kept trajectories; the actuator limits themselves; the exact
zero-order-hold stepping of :func:`~adaptive_ies.control.zoh_loop.simulate_zoh` (matrix
exponentials, no integrator) for the MPC and the PID run through ``simulate_sampled``; for the
adaptive laws' parameter measures, the ideal gains, the matching input and the plant's uncertainty
written again from the GHX matrices and an LQR gain from scipy's Riccati solver, and the L1 norm of
the design condition by a trapezoid rule over the exact impulse response.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from adaptive_ies.cli import main
from adaptive_ies.control.mpc import MPCController, MPCSettings
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.control.pid import PIDController, ghx_pid_settings
from adaptive_ies.control.zoh_loop import simulate_zoh
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.data import ReferenceTrajectory, synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import Plant, perturb
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.studies.deploy import (
    ADAPTIVE_LAWS,
    CASES,
    CONTROLLERS,
    GOVERNED_ROWS,
    ITEM3_ROWS,
    MPC_ADAPTIVE,
    MPC_CONTROLLERS,
    ONE_STEP_ROWS,
    RATES,
    REFERENCES,
    SAMPLED_ONLY,
    THETA_LR,
    run_deploy,
)

PER_INPUT = {"travel", "time_at_limit", "peak_rate", "hf_share"}
PER_RUN = {"inputs", "mae", "nmae", "ce_l1", "u_min", "u_max", "diverged", "cpu_s", "feasible_fraction"}


@pytest.fixture(scope="module")
def short():
    return run_deploy(synthetic_experiment(), n_samples=80, multipliers=(1.0, 1.5), tuning=True, optimal_cache=False)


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
                want = set(CONTROLLERS) | {"optimal"} if rate == "1s" else set(CONTROLLERS) - set(SAMPLED_ONLY)
                if (ref, rate) == ("feasible", "1s"):  # issue 22 item 3's rows run there, at mu = 1.5 in both cases
                    want |= set(ITEM3_ROWS)
                if (ref, rate) == ("feasible", "1s"):  # the one-step-ahead rows run there at every mu
                    want |= set(ONE_STEP_ROWS)
                assert set(ctrls) == want  # the MPCs and mrac_cl run at the 1 s rate only
                assert set(MPC_CONTROLLERS) <= set(SAMPLED_ONLY)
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


# --------------------------------------------------------------------------------------------
# l1 and mrac_cl (issue 14, item 4)
# --------------------------------------------------------------------------------------------

def _independent_case(case, mu):
    """The perturbed GHX written again from its matrices, the LQR gain from scipy's Riccati solver."""
    from scipy.linalg import solve_continuous_are

    nom = ghx_model()
    A_r, B_r, D_r = nom.A, nom.B, nom.D
    A, B, D = A_r.copy(), B_r.copy(), D_r.copy()
    A[1, 0] /= mu  # the paper's perturbation: A[1,0]/mu, B[1,:]/mu, D[1]*mu
    B[1, :] /= mu
    D[1] *= mu
    P = solve_continuous_are(A_r, B_r, 10.0 * np.eye(2), 1000.0 * np.eye(2))
    K = B_r.T @ P / 1000.0
    theta = THETA_LR * np.eye(2) if case == "matched_disturbance" else np.zeros((2, 2))
    return A_r, B_r, D_r, A, B, D, K, theta


def test_new_laws_have_rows_everywhere_the_issue_asks(short):
    doc = short.metrics
    rows = {(r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"]): r for r in doc["sweep"]}
    for case in CASES:
        for ref in REFERENCES:
            for mu in (1.0, 1.5):
                for rate, names in (("1s", ("l1", "mrac_cl")), ("continuous", ("l1",))):
                    for name in names:
                        if ref == "paper" and rate == "1s" and mu != 1.5:  # the paper sweep at 1 s: mu = 1.5 only
                            assert (case, ref, rate, mu, name) not in rows
                            continue
                        r = rows[(case, ref, rate, mu, name)]
                        assert not r["diverged"] and np.all(np.isfinite(r["mae"]))
                        p = r["parameters"]
                        assert np.isfinite(p["input_mismatch"]["final"])
                        assert ("estimate_distance" in p) == (name == "l1")
                        assert ("stack" in p) == (name == "mrac_cl")
                assert (case, ref, "continuous", mu, "mrac_cl") not in rows  # stiff in continuous time
    # the concurrent law records points: its stack fills on the short run, within its capacity
    st = doc["cases"]["no_disturbance"]["feasible"]["1s"]["controllers"]["mrac_cl"]["parameters"]["stack"]
    assert 0 < st["count"] <= doc["concurrent"]["stack_size"] and 1 <= st["rank"] <= st["q"] == 7


def test_supervisor_applies_to_mrac_cl_and_not_to_l1(short, monkeypatch):
    from adaptive_ies.online.supervisor import SupervisorSettings
    from adaptive_ies.studies import deploy

    # the study's own runs: the supervisor's record is there for mrac_cl at 1 s only
    block = short.metrics["cases"]["no_disturbance"]["paper"]
    assert "supervised" in block["1s"]["controllers"]["mrac_cl"]
    assert "supervised" not in block["1s"]["controllers"]["l1"]
    assert "supervised" not in block["continuous"]["controllers"]["l1"]
    # a supervisor far too tight trips at once: from the trip on mrac_cl holds the nominal gains
    # (its initial estimates) and freezes them, while l1 in its own batch never sees a supervisor
    monkeypatch.setattr(deploy, "PROTECTED_SUPERVISOR", SupervisorSettings(max_error=(1e-6, 1e-4)))
    ref = short.references["paper"]
    act = ghx_actuators()
    ctls = deploy._case_controllers("no_disturbance", 1.5, deploy.load_preset("tuned"), ["mrac_cl", "l1"], act,
                                    act.clip(ref.u_ref[0]))
    for name in ("mrac_cl", "l1"):
        plant, ctl = ctls[name]
        run = deploy._simulate([deploy._Run("no_disturbance", "paper", "1s", 1.5, name, plant, ctl)], ref, act,
                               "1s").runs[0]
        if name == "l1":
            assert "supervisor" not in run.extra
            continue
        events = run.extra["supervisor"]["events"]
        assert events
        k = int(np.searchsorted(run.t, events[0]["t"]))
        np.testing.assert_array_equal(run.theta[k:], np.broadcast_to(ctl.theta0, run.theta[k:].shape))


def test_parameter_traces_equal_an_independent_computation(short):
    from adaptive_ies.studies.deploy_figures import parameter_figure_traces

    checked = set()
    for (case, ref_name, rate, mu, name), tr in short.parameters.items():
        run = short.runs[(case, ref_name, rate, mu, name)]
        ref = short.references[ref_name]
        A_r, B_r, D_r, A, B, D, K, theta = _independent_case(case, mu)
        x, u = run.x, run.u
        r = ref.x_ref @ K.T + ref.u_ref
        # the matching input: A x + B u* + D + B_r theta sin x = (A_r - B_r K) x + B_r r + D_r
        rhs = x @ (A_r - B_r @ K - A).T + r @ B_r.T + D_r - D - np.sin(x) @ (B_r @ theta).T
        u_star = np.linalg.solve(B, rhs.T).T
        if name == "l1":
            u_law = r - x @ K.T + run.extra["l1_filter"]  # the nominal LQR plus the filter's output
            eta = np.linalg.solve(B_r, (x @ (A - A_r).T + u @ (B - B_r).T + D - D_r).T).T + np.sin(x) @ theta.T
            np.testing.assert_allclose(tr["estimate_distance"], np.linalg.norm(run.extra["l1_sigma"] - eta, axis=1),
                                       rtol=1e-8, atol=1e-9)
            np.testing.assert_allclose(tr["uncertainty"], np.linalg.norm(eta, axis=1), rtol=1e-8, atol=1e-9)
        else:
            Bi = np.linalg.inv(B)
            ideal = np.hstack([Bi @ B_r, -Bi @ B_r @ theta, Bi @ (A_r - B_r @ K - A), -Bi @ (D - D_r)[:, None]])
            xi = np.hstack([r, np.sin(x), x, np.ones((x.shape[0], 1))])
            u_law = np.einsum("kaq,kq->ka", run.theta, xi)
            dist = np.sqrt(((run.theta - ideal) ** 2).sum(axis=(1, 2)))
            np.testing.assert_allclose(tr["theta_distance"], dist, rtol=1e-8, atol=1e-9)
        if rate == "1s":  # what the law asked of the actuators, as the loop recorded it
            np.testing.assert_allclose(u_law, run.extra["u_cmd"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tr["input_mismatch"], np.linalg.norm(u_law - u_star, axis=1), rtol=1e-7, atol=1e-8)
        checked.add(name)
    assert checked == set(ADAPTIVE_LAWS)
    # the figure draws these traces; its metrics.json summary is their mean over the last 10 %
    ref_name, rate, mu, fig = parameter_figure_traces(short)
    assert (ref_name, rate) == ("feasible", "1s") and {k[1] for k in fig} == set(ADAPTIVE_LAWS)
    row = next(r for r in short.metrics["sweep"] if (r["case"], r["reference"], r["rate"], r["multiplier"],
                                                     r["controller"]) == ("matched_disturbance", ref_name, rate, mu, "l1"))
    tail = fig[("matched_disturbance", "l1")]["estimate_distance"][-8:]  # 10 % of 80 samples
    assert row["parameters"]["estimate_distance"]["final"] == pytest.approx(tail.mean(), rel=1e-12)


def test_l1_condition_in_the_report_matches_an_impulse_response_integral(short):
    from scipy.linalg import expm

    cond = short.metrics["l1"]["condition"]
    w = 0.3
    assert cond["bandwidth_rad_s"] == [w, w] and short.metrics["l1"]["settings"]["law"] == "piecewise"
    A_r, B_r, _, _, _, _, K, _ = _independent_case("no_disturbance", 1.0)
    A_m = A_r - B_r @ K
    # G = (sI - A_m)^-1 B_m (I - C(s)), C = w/(s + w) per input: states [x, chi]
    Ag = np.block([[A_m, -B_r], [np.zeros((2, 2)), -w * np.eye(2)]])
    Bg = np.vstack([B_r, w * np.eye(2)])
    h, T = 0.02, 6000.0
    E, M = expm(Ag * h), Bg.copy()
    acc = np.zeros((2, 2))
    prev = np.abs(M[:2])
    for _ in range(int(T / h)):
        M = E @ M
        cur = np.abs(M[:2])
        acc += 0.5 * h * (prev + cur)
        prev = cur
    norm = acc.sum(axis=1).max()
    assert cond["norm"] == pytest.approx(norm, rel=2e-3)
    for p in cond["points"]:
        _, _, _, A, B, _, _, theta = _independent_case(p["case"], p["multiplier"])
        th_x = np.linalg.solve(B_r, (A - A_r) - (B - B_r) @ K)
        L = (np.abs(th_x) + np.abs(theta)).sum(axis=1).max()
        assert p["lipschitz"] == pytest.approx(L, rel=1e-9, abs=1e-12)
        assert p["passed"] == (norm * L < 1.0)
    by = {(p["case"], p["multiplier"]): p["passed"] for p in cond["points"]}
    assert by[("no_disturbance", 1.0)] and not by[("no_disturbance", 1.5)]


def test_report_and_parameter_figure_are_written(short, tmp_path):
    from adaptive_ies.studies.deploy_report import write_deploy

    files = write_deploy(short, tmp_path / "out")
    names = {f.name for f in files}
    assert {"metrics.json", "report.md", "deploy_parameters.png"} <= names
    text = (tmp_path / "out" / "report.md").read_text()
    assert "## L1 and concurrent learning against mrac_protected" in text
    assert "| no_disturbance | feasible | 1.5 |" in text and "| mrac_cl |" in text and "L1 design condition" in text
    # no placeholder left unformatted and no Python mapping printed as such
    assert not re.search(r"\{[A-Za-z_]\w*(:[^}]*)?\}|\{'", text), re.findall(r"\{[^}]{0,40}", text)


# --------------------------------------------------------------------------------------------
# the clairvoyant bound's rows, and reports that compute their conclusions (issue 22, issue 21 item 5)
# --------------------------------------------------------------------------------------------

def test_optimal_rows_and_wmae_ratios(short):
    from adaptive_ies.control.optimal import weighted_mae

    doc = short.metrics
    spans = {k: np.asarray(v) for k, v in doc["optimal"]["spans"].items()}
    rows = {(r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"]): r for r in doc["sweep"]}
    opt = {(r["case"], r["reference"], r["multiplier"]): r for r in doc["sweep"] if r["controller"] == "optimal"}
    assert {(c, "feasible", mu) for c in CASES for mu in (1.0, 1.5)} | {(c, "paper", 1.5) for c in CASES} == set(opt)
    for (case, ref, rate, mu, name), r in rows.items():
        # wmae from the per-state MAE by hand, the spans the reference's ranges
        assert r["wmae"] == pytest.approx(float(np.sum(np.asarray(r["mae"]) / spans[ref])), rel=1e-12)
        o = opt.get((case, ref, mu))
        if rate != "1s" or o is None or name == "lqr_nominal" or o["wmae"] <= 1e-6:
            assert r["wmae_ratio"] is None or name == "optimal"
        else:
            assert r["wmae_ratio"] == pytest.approx(r["wmae"] / o["wmae"], rel=1e-12)
            # the linear bound is a lower bound: no controller on the linear plant beats it
            if case == "no_disturbance" and name != "optimal":
                assert r["wmae"] >= o["wmae"] * (1 - 1e-6)
    # the no-disturbance bound replayed through the package's own sampled loop gives the same wmae
    from adaptive_ies.studies.optimal import Replay, optimal_bound
    from adaptive_ies.studies.study import ghx_case

    ref = short.references["feasible"]
    plant = ghx_case("no_disturbance", 1.5, controllers=("lqr_perturbed",)).plants["lqr_perturbed"]
    rec, _, u = optimal_bound(plant, ref, ghx_actuators(), cache=False)
    run = simulate_sampled([plant], [Replay(ref.t, u)], ref, actuators=ghx_actuators()).runs[0]
    w = weighted_mae(np.mean(np.abs(run.x - ref.x_ref), axis=0), np.ptp(ref.x_ref, axis=0))
    assert w == pytest.approx(rec["wmae"], rel=1e-6)
    assert opt[("no_disturbance", "feasible", 1.5)]["wmae"] == pytest.approx(rec["wmae"], rel=1e-9)
    # the MPCs report their step times
    mpc = rows[("no_disturbance", "feasible", "1s", 1.5, "mpc_nominal")]
    assert mpc["step_s"]["count"] == ref.t.size and 0 < mpc["step_s"]["median"] <= mpc["step_s"]["p99"]


def _set(doc, case, ref, rate, mu, name, **values):
    """Overwrite fields of a controller's sweep row (and of its mu = 1.5 block entry, if any)."""
    for r in doc["sweep"]:
        if (r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"]) == (case, ref, rate, mu, name):
            r.update(values)
    if mu == doc["multiplier"]:
        doc["cases"][case][ref][rate]["controllers"][name].update(values)


def test_report_sentences_follow_the_numbers(short):
    import copy

    from adaptive_ies.studies import deploy_report as rep

    doc = copy.deepcopy(short.metrics)
    others = [n for n in doc["cases"]["no_disturbance"]["paper"]["continuous"]["controllers"]
              if n not in ("lqr_nominal", "lqr_perturbed")]
    for n in others:
        _set(doc, "no_disturbance", "paper", "continuous", 1.5, n, nmae=[1.0, 1.0])
    text = rep._paper_comparison(doc)
    assert "(continuous) no controller does better than the clipped LQR by more than 0 %" in text
    _set(doc, "no_disturbance", "paper", "continuous", 1.5, "l1", nmae=[0.125, 0.125])
    text = rep._paper_comparison(doc)
    assert "no controller does better" not in text.split("(1s)")[0]
    assert "(continuous) `l1` does better than the clipped LQR: mean nMAE 0.125, 8.0x smaller error" in text

    # the controller to deploy: the best tracker, unless another tracks within 1.2x at less compute
    names = [r["controller"] for r in doc["sweep"] if (r["case"], r["reference"], r["rate"], r["multiplier"])
             == ("no_disturbance", "feasible", "1s", 1.5) and r["controller"] not in ("optimal", "lqr_nominal")]
    for n in names:
        _set(doc, "no_disturbance", "feasible", "1s", 1.5, n, wmae=1.0, diverged=False)
    _set(doc, "no_disturbance", "feasible", "1s", 1.5, "mrac_cl", wmae=0.1)
    assert rep.deploy_choice(doc, "no_disturbance", 1.5)["controller"] == "mrac_cl"
    line = next(x for x in rep._choice_lines(doc) if x.startswith("- no_disturbance, mu = 1.5:"))
    assert "deploy `mrac_cl`" in line and "It tracks best" in line
    _set(doc, "no_disturbance", "feasible", "1s", 1.5, "mrac_cl", wmae=1.0)
    _set(doc, "no_disturbance", "feasible", "1s", 1.5, "l1", wmae=0.1)
    assert rep.deploy_choice(doc, "no_disturbance", 1.5)["controller"] == "l1"
    # equal tracking: the cheapest per step wins; an MPC made cheapest wins then
    for n in names:
        _set(doc, "no_disturbance", "feasible", "1s", 1.5, n, wmae=0.5)
    _set(doc, "no_disturbance", "feasible", "1s", 1.5, "mpc_nominal", cpu_s=0.0, step_s={"median": 1e-9, "p99": 1e-9},
         solve_s={"median": 1e-9, "p99": 1e-9})
    c = rep.deploy_choice(doc, "no_disturbance", 1.5)
    assert c["controller"] == "mpc_nominal" and set(c["equally_good"]) == set(names) - {"mpc_oracle"}
    # travel: among equal trackers one within 3x lqr_nominal's travel is preferred to a cheaper one beyond it
    nom = next(r for r in doc["sweep"] if (r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"])
               == ("no_disturbance", "feasible", "1s", 1.5, "lqr_nominal"))
    for n in names:
        _set(doc, "no_disturbance", "feasible", "1s", 1.5, n, travel={k: 2.0 * v for k, v in nom["travel"].items()})
    _set(doc, "no_disturbance", "feasible", "1s", 1.5, "mpc_nominal",
         travel={k: 10.0 * v for k, v in nom["travel"].items()})
    c = rep.deploy_choice(doc, "no_disturbance", 1.5)
    assert c["controller"] != "mpc_nominal" and c["travel_ratio"] == pytest.approx(2.0)
    for n in names:
        _set(doc, "no_disturbance", "feasible", "1s", 1.5, n, travel={k: 10.0 * v for k, v in nom["travel"].items()})
    assert rep.deploy_choice(doc, "no_disturbance", 1.5)["controller"] == "mpc_nominal"
    line = next(x for x in rep._choice_lines(doc) if x.startswith("- no_disturbance, mu = 1.5:"))
    assert "No controller that tracks as well keeps its travel within 3x." in line
    # a diverged run is never the one to deploy, and the oracle (the true model) never is
    _set(doc, "no_disturbance", "feasible", "1s", 1.5, "mpc_nominal", diverged=True)
    _set(doc, "no_disturbance", "feasible", "1s", 1.5, "mpc_oracle", wmae=1e-9)
    assert rep.deploy_choice(doc, "no_disturbance", 1.5)["controller"] not in ("mpc_nominal", "mpc_oracle")

    # above the feasible band: who keeps the task and who loses it
    sweep = rep._sweep_index(doc)
    feas = {(r["case"], r["reference"], r["multiplier"]): r["feasible_fraction"] for r in doc["feasibility"]}
    for n in ("lqr_perturbed", "mrac_protected", "mrac_cl", "l1", "mpc_nominal", "mpc_oracle"):
        sweep[("no_disturbance", "feasible", "1s", 1.5, n)]["nmae"] = [1.0, 1.0]
    assert "No controller keeps it." in rep._above_band(doc, sweep, feas, [1.5])
    sweep[("no_disturbance", "feasible", "1s", 1.5, "l1")]["nmae"] = [0.1, 0.2]
    text = rep._above_band(doc, sweep, feas, [1.5])
    assert "Keep it (mean nMAE <= 0.5): `l1`" in text and "The task is recoverable" in text


def test_sweep_figure_draws_the_ratio_to_the_limit(short):
    from adaptive_ies.studies.deploy_figures import sweep_ratio_traces

    tr = sweep_ratio_traces(short.metrics)
    rows = {(r["case"], r["multiplier"], r["controller"]): r for r in short.metrics["sweep"]
            if r["reference"] == "feasible" and r["rate"] == "1s"}
    for case, by in tr.items():
        for key, pts in by.items():
            name = key.split(" ")[0]
            for mu, y in pts:
                r = rows[(case, mu, name)]
                assert y == (r["wmae_ratio"] if key == name else r["wmae"])
                assert (key == name) == (r["wmae_ratio"] is not None)
    assert "optimal" not in {k.split(" ")[0] for by in tr.values() for k in by}
    # only where the bound was computed: a point without it is not drawn
    doc = {"sweep": [r for r in short.metrics["sweep"] if not (r["controller"] == "optimal" and r["multiplier"] == 1.0)]}
    assert all(mu != 1.0 for by in sweep_ratio_traces(doc).values() for pts in by.values() for mu, _ in pts)


def test_governed_and_adaptive_mpc_rows(short):
    """Issue 22 item 3's rows: where they run, what they carry, and commands within the limits' record."""
    rows = {(r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"]): r for r in short.metrics["sweep"]}
    act = ghx_actuators()
    for case in CASES:
        for name in ITEM3_ROWS:
            r = rows[(case, "feasible", "1s", 1.5, name)]
            assert {"wmae", "wmae_ratio", "u_cmd_min", "u_cmd_max", "travel", "step_s", "feasible_fraction"} <= set(r)
            run = short.runs[(case, "feasible", "1s", 1.5, name)]
            # the recorded command range is the run's own command, and the applied input stays in the limits
            np.testing.assert_allclose(r["u_cmd_min"], run.extra["u_cmd"].min(axis=0))
            np.testing.assert_allclose(r["u_cmd_max"], run.extra["u_cmd"].max(axis=0))
            assert np.all(run.u >= act.lower - 1e-12) and np.all(run.u <= act.upper + 1e-12)
            assert r["step_s"]["count"] == run.t.size
            if name in GOVERNED_ROWS:
                g = r["governor"]
                assert g["admissible"] + g["inadmissible"] == run.t.size
    assert not any(k[4] in ITEM3_ROWS for k in rows if k[1:3] != ("feasible", "1s"))
    assert (("matched_disturbance", "feasible", "1s", 1.0, MPC_ADAPTIVE) in rows
            and ("no_disturbance", "feasible", "1s", 1.0, MPC_ADAPTIVE) not in rows)


def test_item3_sentences_follow_the_numbers(short):
    import copy

    from adaptive_ies.studies import deploy_report as rep

    doc = copy.deepcopy(short.metrics)
    at = ("no_disturbance", "feasible", "1s", 1.5)
    _set(doc, *at, "l1", wmae=0.2, u_cmd_min=[-220.0, -10.0], u_cmd_max=[65.0, 3.0], diverged=False)
    _set(doc, *at, "l1_governed", wmae=0.1, u_cmd_min=[0.0, 0.15], u_cmd_max=[1.0, 0.85], diverged=False)
    line = next(x for x in rep._item3_lines(doc) if x.startswith("- no_disturbance, mu = 1.5: `l1_governed`"))
    assert "tracks better than `l1` (wmae 0.1 against 0.2, 2x smaller)" in line
    assert "its command stays within the bound" in line and "where the ungoverned law's leaves it" in line
    _set(doc, *at, "l1_governed", wmae=0.4, u_cmd_min=[-5.0, 0.15])
    line = next(x for x in rep._item3_lines(doc) if x.startswith("- no_disturbance, mu = 1.5: `l1_governed`"))
    assert "tracks worse than `l1` (wmae 0.4 against 0.2, 2x larger)" in line
    assert "its command leaves the bound" in line and "as the ungoverned law's does" in line
    _set(doc, *at, "l1_governed", wmae=0.201)
    line = next(x for x in rep._item3_lines(doc) if x.startswith("- no_disturbance, mu = 1.5: `l1_governed`"))
    assert "tracks as well as `l1`" in line
    # the adaptive MPC against the nominal one, and its compute
    _set(doc, *at, "mpc_nominal", wmae=0.3, step_s={"median": 1e-3, "p99": 2e-3}, diverged=False)
    _set(doc, *at, "mpc_adaptive", wmae=0.15, step_s={"median": 3e-3, "p99": 4e-3}, diverged=False)
    line = next(x for x in rep._item3_lines(doc) if x.startswith("- no_disturbance, mu = 1.5: `mpc_adaptive`"))
    assert "tracks better than `mpc_nominal` (wmae 0.15 against 0.3, 2x smaller), at 3x its compute" in line
    _set(doc, *at, "mpc_adaptive", diverged=True)
    line = next(x for x in rep._item3_lines(doc) if x.startswith("- no_disturbance, mu = 1.5: `mpc_adaptive`"))
    assert "diverged" in line and "no comparison" in line

def test_noisy_case_has_every_controller_against_the_no_disturbance_bound(short):
    """The noisy case (issue 22): every controller at mu = 1.5 with wmae computed from its MAE and the
    reference's spans, the ratio to the no_disturbance bound, and the report's section."""
    from adaptive_ies.studies.deploy_report import _noisy_lines
    from adaptive_ies.studies.noisy import add_noisy_case
    from adaptive_ies.studies.study import load_preset

    nz = add_noisy_case(short, preset=load_preset("tuned"), optimal_cache=False)
    assert short.metrics["noisy"] is nz
    rows = {r["controller"]: r for r in nz["rows"] if r["multiplier"] == 1.5 or r["controller"] == "lqr_nominal"}
    kalman = {n + "+kalman" for n in ONE_STEP_ROWS}  # the one-step rows on the Kalman estimate too
    assert set(rows) == set(CONTROLLERS) | set(ONE_STEP_ROWS) | kalman | {"optimal"}
    span = np.ptp(short.references["feasible"].x_ref, axis=0)
    opt = next(p for p in short.metrics["optimal"]["points"]
               if (p["case"], p["reference"], p["multiplier"]) == ("no_disturbance", "feasible", 1.5))
    assert rows["optimal"]["wmae"] == pytest.approx(opt["wmae"])
    for name in (*CONTROLLERS, *ONE_STEP_ROWS, *kalman):
        r = rows[name]
        assert r["wmae"] == pytest.approx(np.sum(np.array(r["mae"]) / span))
        if name != "lqr_nominal" and opt["wmae"] > 1e-6:
            assert r["wmae_ratio"] == pytest.approx(r["wmae"] / opt["wmae"])
        assert 0.0 <= r["feasible_fraction"] <= 1.0 and not r["diverged"]
    assert nz["long"] is None and nz["noise"]["synthetic_data"]
    text = "\n".join(_noisy_lines(short.metrics))
    assert "deploy --long" in text and f"{rows['l1']['wmae']:.3g}" in text
    # the travel column, against the noisy lqr_nominal's, recomputed here for a one-step row
    nom, osa = rows["lqr_nominal"], rows["osa_adaptive"]
    ratio = " / ".join(f"{osa['travel'][k] / nom['travel'][k]:.3g}" for k in osa["travel"])
    assert any(line.startswith("| 1.5 | osa_adaptive |") and line.rstrip().endswith(f"| {ratio} |")
               for line in text.splitlines())


def _without_timing(v):
    """``v`` less the fields that measure time (CPU, step wall times, the command's duration)."""
    if isinstance(v, dict):
        return {k: _without_timing(x) for k, x in v.items() if k not in ("cpu_s", "step_s", "compiled_step_s", "runtime",
                                                                       "solve_s")}
    if isinstance(v, list):
        return [_without_timing(x) for x in v]
    return v


def test_worker_process_gives_the_same_study():
    """The MPC rows simulated in a worker process (the default on two cores) equal the same rows run
    in this process: every number of metrics.json but the timings, and the kept trajectories."""
    one = run_deploy(synthetic_experiment(), n_samples=80, multipliers=(1.0, 1.5), tuning=True, optimal_cache=False,
                     jobs=1)
    two = run_deploy(synthetic_experiment(), n_samples=80, multipliers=(1.0, 1.5), tuning=False, optimal_cache=False,
                     jobs=2)
    a, b = _without_timing(one.metrics), _without_timing(two.metrics)
    a.pop("pareto"), b.pop("pareto")
    a.pop("targets"), b.pop("targets")
    assert a == b
    assert one.metrics["targets"]["mpc_optimal"] == two.metrics["targets"]["mpc_optimal"]
    mpc = [k for k in one.runs if k[-1] in MPC_CONTROLLERS]
    assert mpc and set(mpc) <= set(two.runs)
    for k in mpc:
        np.testing.assert_array_equal(one.runs[k].x, two.runs[k].x)
        np.testing.assert_array_equal(one.runs[k].u, two.runs[k].u)


def test_jobs_must_be_a_count():
    with pytest.raises(ValidationError, match="jobs must be a whole number"):
        run_deploy(synthetic_experiment(), n_samples=10, multipliers=(), tuning=False, optimal_cache=False, jobs=0)


def _target_doc():
    """A hand-made metrics document with one point (no_disturbance, mu = 1.5) that meets issue 22's
    adaptive-law target: l1_aw at 2x optimal, its command within the widened range, travel 2x, and
    0.1 ms per step against the MPC's 20 ms."""
    def row(name, wmae, **kw):
        base = {"case": "no_disturbance", "reference": "feasible", "rate": "1s", "multiplier": 1.5,
                "controller": name, "wmae": wmae, "wmae_ratio": wmae / 0.04, "diverged": False,
                "travel": {"PV006": 2.0, "pump": 2.0}, "cpu_s": 1.0, "u_cmd_min": [0.0, 0.15], "u_cmd_max": [1.0, 0.85]}
        return {**base, **kw}
    sweep = [row("optimal", 0.04), row("lqr_nominal", 0.01, travel={"PV006": 1.0, "pump": 1.0}),
             row("mpc_nominal", 0.045, step_s={"median": 0.02, "p99": 0.03}),
             row("l1", 0.2, u_cmd_min=[-220.0, -10.0], u_cmd_max=[65.0, 3.0]),
             row("l1_aw", 0.08, step_s={"median": 1e-4, "p99": 2e-4}),
             row("mrac_protected", 1.6, u_cmd_min=[-25.0, -12.0])]
    return {"sweep": sweep, "actuators": {"lower": [0.0, 0.15], "upper": [1.0, 0.85]}, "data": {"n_samples": 5251}}


@pytest.mark.parametrize("flip, part", [
    ({"wmae": 0.13, "wmae_ratio": 3.25}, "tracking"),
    ({"diverged": True}, "not_diverged"),
    ({"u_cmd_min": [-0.3, 0.15]}, "command_within_bound"),
    ({"u_cmd_max": [1.0, 1.03]}, "command_within_bound"),
    ({"travel": {"PV006": 2.0, "pump": 3.1}}, "travel"),
    ({"step_s": {"median": 3e-4, "p99": 4e-4}}, "compute"),
])
def test_adaptive_target_verdict_follows_the_numbers(flip, part):
    """Met with the numbers above; each part flipped on the only candidate that met it turns the point
    to missed, naming that part (the bounds: 3x optimal's 0.04, the range widened by a quarter of its
    span, i.e. [-0.25, 1.25] and [-0.025, 1.025], 3x lqr_nominal's travel, 1/100 of 20 ms)."""
    from adaptive_ies.studies.deploy import adaptive_target
    from adaptive_ies.studies.deploy_report import ADAPTIVE_PARTS, _adaptive_target_lines

    doc = _target_doc()
    got = adaptive_target(doc, mus=(1.5,))
    (p,) = got["points"]
    assert got["met"] and p["met"] and p["best"]["controller"] == "l1_aw"
    assert p["best"]["wmae_bound"] == pytest.approx(0.12)
    assert p["goal_ratio"] == pytest.approx(2.0) and p["goal_factor"] == pytest.approx(2.0 / 1.5)
    assert p["tracking_only"]["controller"] == "l1_aw" and p["tracking_only"]["wmae_ratio"] == pytest.approx(2.0)
    line = _adaptive_target_lines(got)[1]
    assert line.startswith("  - no_disturbance, mu = 1.5: **met**, best `l1_aw` wmae 0.08 (2x optimal's 0.04")
    next(r for r in doc["sweep"] if r["controller"] == "l1_aw").update(flip)
    got = adaptive_target(doc, mus=(1.5,))
    (p,) = got["points"]
    assert not got["met"] and not p["met"] and part in p["missed"]
    line = _adaptive_target_lines(got)[1]
    assert "**missed**" in line and f"misses: {ADAPTIVE_PARTS[part]}" in line


def test_adaptive_target_floor_and_missing_bound():
    """Where optimal's wmae is at most 0.001 the bound is the absolute 0.002; without optimal the point
    is not met (tracking unmeasured)."""
    from adaptive_ies.studies.deploy import adaptive_target

    doc = _target_doc()
    for r in doc["sweep"]:
        if r["controller"] == "optimal":
            r["wmae"] = 0.0005
        if r["controller"] == "l1_aw":
            r["wmae"] = 0.0019
    (p,) = adaptive_target(doc, mus=(1.5,))["points"]
    assert p["met"] and p["best"]["wmae_bound"] == 0.002
    next(r for r in doc["sweep"] if r["controller"] == "l1_aw")["wmae"] = 0.0021
    (p,) = adaptive_target(doc, mus=(1.5,))["points"]
    assert not p["met"] and "tracking" in p["missed"]
    doc["sweep"] = [r for r in doc["sweep"] if r["controller"] != "optimal"]
    (p,) = adaptive_target(doc, mus=(1.5,))["points"]
    assert not p["met"] and p["best"]["parts"]["tracking"] is None


def test_antiwindup_rows_where_the_issue_asks(short):
    """``l1_aw`` at every mu of the sweep and ``mrac_hedged`` at HEDGED_MUS (feasible reference, 1 s, both
    cases), each timed per step; the target's verdict has a point per case and mu."""
    from adaptive_ies.studies.deploy import HEDGED_MUS, L1_AW, MRAC_HEDGED

    rows = {(r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"]): r for r in short.metrics["sweep"]}
    for case in CASES:
        for mu in (1.0, 1.5):
            assert {"wmae", "u_cmd_min", "u_cmd_max", "travel", "step_s"} <= set(rows[(case, "feasible", "1s", mu, L1_AW)])
            assert ((case, "feasible", "1s", mu, MRAC_HEDGED) in rows) == any(np.isclose(mu, h) for h in HEDGED_MUS)
    assert short.metrics["antiwindup"][L1_AW]["predictor_input"] == "applied"
    pts = short.metrics["targets"]["adaptive_optimal"]["points"]
    assert {(p["case"], p["multiplier"]) for p in pts} == {(c, mu) for c in CASES for mu in (1.0, 1.5)}


def test_one_step_rows_everywhere_and_their_targets(short):
    """The ``osa_*`` rows: at every mu, both cases, feasible reference, 1 s only; the recorded command
    range is the run's own; the applied input within the limits; the target checks recomputed here."""
    rows = {(r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"]): r for r in short.metrics["sweep"]}
    act = ghx_actuators()
    for case in CASES:
        for mu in (1.0, 1.5):
            for name in ONE_STEP_ROWS:
                r = rows[(case, "feasible", "1s", mu, name)]
                assert {"wmae", "wmae_ratio", "u_cmd_min", "u_cmd_max", "travel", "step_s"} <= set(r)
    assert not any(k[4] in ONE_STEP_ROWS for k in rows if k[1:3] != ("feasible", "1s"))
    for case in CASES:
        run = short.runs[(case, "feasible", "1s", 1.5, "osa_adaptive")]
        r = rows[(case, "feasible", "1s", 1.5, "osa_adaptive")]
        np.testing.assert_allclose(r["u_cmd_min"], run.extra["u_cmd"].min(axis=0))
        assert np.all(run.u >= act.lower - 1e-12) and np.all(run.u <= act.upper + 1e-12)
        # the command is chosen within the limits and the rate limit: the actuators applied it unchanged
        np.testing.assert_allclose(run.u, run.extra["u_cmd"], atol=1e-12)
    tg = short.metrics["targets"]["one_step"]
    nom = rows[("no_disturbance", "feasible", "1s", 1.0, "lqr_nominal")]
    for p in tg["points"]:
        r = rows[(p["case"], "feasible", "1s", p["multiplier"], p["controller"])]
        o = rows[(p["case"], "feasible", "1s", p["multiplier"], "optimal")]["wmae"]
        assert p["met"]["tracking"] == (r["wmae"] <= (3 * o if o > 1e-3 else 2e-3))
        t_ok = all(r["travel"][k] <= 3 * nom["travel"][k] for k in r["travel"])
        assert p["met"]["travel"] == t_ok


def test_one_step_sentences_follow_the_numbers(short):
    import copy

    from adaptive_ies.studies import deploy_report as rep
    from adaptive_ies.studies.deploy import deploy_targets

    doc = copy.deepcopy(short.metrics)
    at = ("no_disturbance", "feasible", "1s", 1.5)
    o = next(r["wmae"] for r in doc["sweep"] if (r["case"], r["reference"], r["rate"], r["multiplier"],
                                                 r["controller"]) == (*at, "optimal"))
    _set(doc, *at, "osa_nominal", wmae=2.0 * o + 1e-3, diverged=False)
    _set(doc, *at, "osa_adaptive", wmae=1.1 * o + 1e-4, diverged=False)
    doc["targets"] = deploy_targets(doc)
    words = rep._one_step_lines(doc)
    assert any(x.startswith("- Adaptation: `osa_adaptive` tracks better") and "no_disturbance mu = 1.5" in x
               for x in words)
    row = next(x for x in words if x.startswith("| no_disturbance | 1.5 | osa_adaptive |"))
    assert "not tracking" not in row
    _set(doc, *at, "osa_adaptive", wmae=4.0 * o + 0.01)
    doc["targets"] = deploy_targets(doc)
    words = rep._one_step_lines(doc)
    row = next(x for x in words if x.startswith("| no_disturbance | 1.5 | osa_adaptive |"))
    assert "not tracking" in row
    assert any(x.startswith("- Adaptation:") and "worse at no_disturbance mu = 1.5" in x for x in words)


def test_compute_reads_the_compiled_step_where_measured():
    """The compute part compares like with like (COMPUTE_FIGURE): a row's ``compiled_step_s`` against
    ``mpc_nominal``'s OSQP time per solve (``solve_s``), its Python-called step against the MPC's
    Python-called step. l1_aw at 0.1 ms compiled meets 1/100 of a 20 ms solve while its 0.6 ms
    Python-called step misses 1/100 of the 50 ms step; at 0.3 ms compiled it misses; both verdicts are
    written; without the MPC's solve time the Python pair decides."""
    from adaptive_ies.studies.deploy import COMPUTE_FIGURE, adaptive_target

    assert COMPUTE_FIGURE == "compiled"
    doc = _target_doc()
    mpc = next(r for r in doc["sweep"] if r["controller"] == "mpc_nominal")
    mpc.update(step_s={"median": 0.05, "p99": 0.06}, solve_s={"median": 0.02, "p99": 0.03})
    aw = next(r for r in doc["sweep"] if r["controller"] == "l1_aw")
    aw.update(step_s={"median": 6e-4, "p99": 7e-4}, compiled_step_s=1e-4)
    (p,) = adaptive_target(doc, mus=(1.5,))["points"]
    b = p["best"]
    assert p["met"] and b["compute_figure"] == "compiled" and b["compute_compiled"] and b["compute_python"] is False
    assert p["mpc_nominal_solve_s"] == 0.02 and p["mpc_nominal_step_s"] == 0.05
    aw["compiled_step_s"] = 3e-4
    (p,) = adaptive_target(doc, mus=(1.5,))["points"]
    assert not p["met"] and "compute" in p["missed"]
    # the law's compiled step is not compared with the MPC's Python-called one: without a solve time
    # the Python pair decides (0.6 ms > 1/100 of 50 ms), though 0.1 ms compiled is under 1/100 of it
    del mpc["solve_s"]
    aw["compiled_step_s"] = 1e-4
    (p,) = adaptive_target(doc, mus=(1.5,))["points"]
    assert p["best"]["compute_figure"] == "python" and not p["met"] and "compute" in p["missed"]


def test_target_lines_name_the_best_adaptive_one_step_row_beside_each_point():
    from adaptive_ies.studies.deploy import adaptive_target
    from adaptive_ies.studies.deploy_report import _adaptive_target_lines

    doc = _target_doc()
    osa = {"case": "no_disturbance", "multiplier": 1.5, "controller": "osa_adaptive", "wmae": 0.041,
           "wmae_ratio": 1.025, "travel_ratio": {"PV006": 2.0, "pump": 9.0}, "step_s": 5e-6, "compiled_step_s": 2e-6,
           "met": {"tracking": True, "not_diverged": True, "command_within_bound": True, "travel": False,
                   "compute": True}}
    lines = _adaptive_target_lines(adaptive_target(doc, mus=(1.5,)), {"points": [osa]})
    assert "`osa_adaptive`" in lines[1] and "**misses travel**" in lines[1] and "2 us compiled" in lines[1]
    assert "meets every part at 0 of the 1 points" in lines[2] and "missed everywhere" in lines[2]
    # a second adapting row that meets every part is the one shown; the nominal row never is
    centred = {**osa, "controller": "osa_centred", "wmae": 0.045, "met": {**osa["met"], "travel": True}}
    nominal = {**osa, "controller": "osa_nominal", "wmae": 0.040, "met": {k: True for k in osa["met"]}}
    lines = _adaptive_target_lines(adaptive_target(doc, mus=(1.5,)), {"points": [osa, centred, nominal]})
    assert "`osa_centred`" in lines[1] and "**meets every part**" in lines[1] and "osa_nominal" not in lines[1]
    assert "at 1 of the 1 points with a limit (`osa_centred`); none misses anywhere." in lines[2]
    osa["met"]["travel"] = True
    lines = _adaptive_target_lines(adaptive_target(doc, mus=(1.5,)), {"points": [osa]})
    assert "**meets every part**" in lines[1]


def test_compiled_steps_and_supervisor_records(short):
    """Every candidate and one-step row at 1 s on the feasible reference has its compiled step time;
    ``mrac_hedged`` and ``mrac_protected_governed`` (the rows with a supervisor of their own) have
    their supervisor's record, ``l1_governed`` (none) has not."""
    from adaptive_ies.studies.deploy import MRAC_HEDGED, TIMED_COMPILED

    rows = {(r["case"], r["reference"], r["rate"], r["multiplier"], r["controller"]): r for r in short.metrics["sweep"]}
    for (case, ref, rate, mu, name), r in rows.items():
        if (ref, rate) == ("feasible", "1s") and name in TIMED_COMPILED:
            assert 0.0 < r["compiled_step_s"] < 1e-2, name
    for case in CASES:
        for name in (MRAC_HEDGED, "mrac_protected_governed"):
            r = rows[(case, "feasible", "1s", 1.5, name)]
            assert isinstance(r["supervised"], bool), name
        assert "supervised" not in rows[(case, "feasible", "1s", 1.5, "l1_governed")]


def test_item3_controllers_builds_only_the_wanted_rows(monkeypatch):
    """The worker that runs mpc_adaptive builds no law: l1_controller and mrac_controller are not called."""
    from adaptive_ies.studies import deploy

    def boom(*a, **k):
        raise AssertionError("a law was built")

    monkeypatch.setattr(deploy, "l1_controller", boom)
    monkeypatch.setattr(deploy, "mrac_controller", boom)
    act = ghx_actuators()
    got = deploy._item3_controllers("matched_disturbance", 1.5, deploy.load_preset("tuned"), act,
                                    act.clip([0.5, 0.5]), np.array([1.0, 337.0]), [deploy.MPC_ADAPTIVE])
    assert set(got) == {deploy.MPC_ADAPTIVE}


def test_compiled_replay_of_an_online_law_takes_the_closed_loop_path():
    """``compiled_step_seconds`` replays the law the loop ran: through a copy of a fresh controller's
    buffers, the replay's last command equals the closed loop's (mrac_protected with the matched
    disturbance, adapting throughout: a replay that fed the law anything else would end elsewhere),
    and the controller it was given is left as it was."""
    from adaptive_ies.control.mrac import mrac_controller
    from adaptive_ies.online.controller import OnlineController
    from adaptive_ies.online.sampled import simulate_sampled
    from adaptive_ies.online.step_timing import _replay, compiled_step_seconds
    from adaptive_ies.studies.deploy import THETA_LR, protected_settings
    from adaptive_ies.studies.references import feasible_reference
    from adaptive_ies.studies.reproduce import study_reference
    from adaptive_ies.studies.study import ghx_case

    act = ghx_actuators()
    c = ghx_case("matched_disturbance", 1.2, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
    plant = c.plants["lqr_perturbed"]
    ctl = mrac_controller(plant, protected_settings(), tracker=c.tracker, name="p")
    ref = feasible_reference(study_reference(synthetic_experiment(), 120), c.nominal, act)
    run = simulate_sampled([plant], [ctl], ref, actuators=act).runs[0]
    fresh = OnlineController(ctl)
    before = fresh._B.copy()
    assert 0.0 < compiled_step_seconds(fresh, run.t, run.x, ref.x_ref, ref.u_ref, run.u, samples=50) < 1e-2
    np.testing.assert_array_equal(fresh._B, before)
    B, J = fresh._B.copy(), fresh._J
    at = (fresh._ua.__array_interface__["data"][0] - fresh._B.__array_interface__["data"][0]) // B.itemsize
    assert _replay(B, J, at, run.t, run.x, ref.x_ref, ref.u_ref, run.u) == 0
    assert np.ptp(run.theta[:, 0, 0]) > 0  # it adapted
    np.testing.assert_allclose(B[J[3]:J[4]], run.extra["u_cmd"][-1], rtol=1e-12, atol=1e-12)
