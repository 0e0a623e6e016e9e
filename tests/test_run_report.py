"""What simulate, replay and the study report about a run: divergence (exit status 3), per-input
actuator metrics and feasibility, each checked against a hand computation from the saved trajectory."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from adaptive_ies.cli import main

DIVERGING = """
[scenario]
name = "unstable under LQR"
[nominal]
A = [[0.0]]
B = [[4.0]]
[plant]
A = [[2.0]]
B = [[0.01]]
basis = "none"
[reference]
t_end = 30.0
dt = 0.1
[controller]
kind = "lqr"
Q = 1.0
R = 1.0
basis = "none"
[simulation]
x0 = [1.0]
"""

CLIPPED = """
[scenario]
name = "scalar LQR, clipped"
[nominal]
A = [[0.0]]
B = [[1.0]]
state_names = ["x"]
input_names = ["u"]
[plant]
A = [[-1.0]]
B = [[2.0]]
basis = "none"
[reference]
x_ref = ["sin(0.3*t)"]
t_end = 60.0
dt = 0.1
[controller]
kind = "lqr"
Q = 10.0
R = 1.0
basis = "none"
[actuators]
lower = -0.4
upper = 0.4
"""


def _csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[j]) for r in rows[1:]]) for j, name in enumerate(rows[0])}


def _hf_share(t, u, f_cut=0.05):
    """Share of the power above f_cut: numpy's FFT of the least-squares-detrended input (one-sided)."""
    n = u.size
    trend = np.polyval(np.polyfit(t, u, 1), t)
    p = np.abs(np.fft.rfft(u - trend)) ** 2
    p[1:(n + 1) // 2] *= 2  # the one-sided spectrum counts each positive frequency twice (not DC or Nyquist)
    f = np.fft.rfftfreq(n, t[1] - t[0])
    return p[f > f_cut].sum() / p[f > 0].sum()


def test_simulate_a_diverging_loop_exits_3_and_says_when(tmp_path, capsys):
    path = tmp_path / "div.toml"
    path.write_text(DIVERGING)
    rc = main(["simulate", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 3
    assert err.startswith("adaptive-ies simulate: the closed loop diverged at t = ") and err.count("\n") == 1
    assert "Try:" in err
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["diverged"] is True and doc["supervised"] is False and "bound" in doc["cause"]
    # x' = (a - b K) x with K from the nominal pair's Riccati equation; the bound is 1e6 (1 + max|x_ref| + |x0|)
    P = solve_continuous_are(np.array([[0.0]]), np.array([[4.0]]), np.eye(1), np.eye(1))
    a_cl = 2.0 - 0.01 * (4.0 * P[0, 0])
    assert doc["divergence_time"] == pytest.approx(np.log(2e6) / a_cl, abs=0.05)


def test_simulate_reports_actuator_metrics_and_feasibility_by_hand(tmp_path):
    path = tmp_path / "clip.toml"
    path.write_text(CLIPPED)
    assert main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 0
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["diverged"] is False and doc["divergence_time"] is None and doc["cause"] == ""
    tr = _csv(tmp_path / "out" / "trajectories.csv")
    t, u = tr["t"], tr["u"]
    a = doc["actuators"]
    assert a["limits_from"] == "[actuators]" and a["applied"] == "magnitude limits"
    got = a["inputs"]["u"]
    assert u.min() >= -0.4 - 1e-9 and u.max() <= 0.4 + 1e-9  # the limits reach the loop
    at = (u <= -0.4 + 0.8e-6) | (u >= 0.4 - 0.8e-6)
    assert 0 < at.mean() < 1
    assert got["time_at_limit"] == pytest.approx(at.mean(), abs=1e-12)
    assert got["travel"] == pytest.approx(np.abs(np.diff(u)).sum(), rel=1e-7)
    assert got["peak_rate"] == pytest.approx((np.abs(np.diff(u)) / np.diff(t)).max(), rel=1e-7)
    assert got["hf_share"] == pytest.approx(_hf_share(t, u), rel=1e-6, abs=1e-9)
    # exact tracking of x_ref = sin(0.3 t) on dx/dt = -x + 2u: u* = (dx_ref/dt + x_ref) / 2, central differences
    xr = tr["x_ref"]
    u_star = (np.gradient(xr, t) + xr) / 2.0
    f = doc["feasibility"]
    assert f["feasible_fraction"] == pytest.approx(np.mean(np.abs(u_star) <= 0.4), abs=1e-12)
    assert f["inputs"]["u"]["u_star_max"] == pytest.approx(u_star.max(), rel=1e-6)


@pytest.fixture(scope="module")
def diverged_replay(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    rc = main(["replay", "--substeps", "1", "--samples", "800", "--out", str(out)])
    return rc, out


def test_replay_at_1s_diverges_exits_3_and_stops_at_the_envelope(diverged_replay, capsys):
    from adaptive_ies.models.data import savgol_reference, synthetic_experiment

    rc, out = diverged_replay
    assert rc == 3
    doc = json.loads((out / "replay.json").read_text())
    tr = _csv(out / "trajectory.csv")
    assert doc["diverged"] is True and "out of range" in doc["cause"]
    # the envelope, by hand: the reference's range widened by five spans (at least 10 % of 1 + max|x_ref|)
    xr = savgol_reference(synthetic_experiment().x[:800], 501, 2)  # the replay filters the 800 samples it runs
    span = np.maximum(np.ptp(xr, axis=0), 0.1 * (1 + np.abs(xr).max(axis=0)))
    lo, hi = xr.min(axis=0) - 5 * span, xr.max(axis=0) + 5 * span
    np.testing.assert_allclose(doc["divergence_envelope"]["lower"], lo, rtol=1e-12)
    x = np.column_stack([tr["m_dot_bypass"], tr["Q_ghx"]])
    assert np.all((x >= lo) & (x <= hi))  # every sample kept lies inside ...
    assert doc["samples_run"] == x.shape[0] < 800
    assert doc["divergence_time"] == pytest.approx(tr["t"][-1] + 1.0)  # ... and the next one did not
    e = x - np.column_stack([tr["m_dot_bypass_ref"], tr["Q_ghx_ref"]])
    np.testing.assert_allclose(doc["metrics"]["mae"], np.abs(e).mean(axis=0), rtol=1e-8)
    pv = tr["PV006"]
    got = doc["actuators"]["inputs"]["PV006"]
    assert doc["actuators"]["limits_from"] == "ghx_actuators()"
    assert got["travel"] == pytest.approx(np.abs(np.diff(pv)).sum(), rel=1e-7)
    assert got["time_at_limit"] == pytest.approx(np.mean((pv <= 1e-6) | (pv >= 1 - 1e-6)), abs=1e-12)


def test_replay_with_a_matched_exogenous_model_equals_the_plain_replay(tmp_path, capsys):
    """With the plant's E equal to the model's and mu = 1, LQR's feed-forward -B^+ E w cancels E w exactly."""
    from adaptive_ies.models.linear import ghx_model

    model = ghx_model().with_matrices(E=np.array([[0.0, 0.0], [-5e-4, 5e-4]]), exogenous=("T_pump_in", "T_heater_out"))
    (tmp_path / "model.json").write_text(json.dumps(model.to_dict()))
    common = ["replay", "--samples", "120", "--substeps", "5", "--controller", "lqr_perturbed", "--multiplier", "1.0"]
    assert main([*common, "--model", str(tmp_path / "model.json"), "--out", str(tmp_path / "e")]) == 0
    assert main([*common, "--out", str(tmp_path / "plain")]) == 0
    with_e = json.loads((tmp_path / "e" / "replay.json").read_text())
    plain = json.loads((tmp_path / "plain" / "replay.json").read_text())
    assert with_e["exogenous"] == ["T_pump_in", "T_heater_out"] and plain["exogenous"] == []
    np.testing.assert_allclose(with_e["metrics"]["mae"], plain["metrics"]["mae"], rtol=1e-6)
    # and without the cancellation (zero E in the model, E in the plant) it would differ: E w is not small
    w = np.array([409.3, 536.5])
    assert abs(model.E[1] @ w) > 0.05


def test_run_status_reports_a_supervised_run():
    from adaptive_ies.simulation.run_report import run_status

    s = run_status(False, extra={"supervisor": {"events": [{"t": 12.0, "why": "tracking error"}]}})
    assert s["supervised"] is True and s["supervisor"]["events"][0]["t"] == 12.0 and s["divergence_time"] is None
    assert run_status(False, extra={"supervisor": {"events": []}})["supervised"] is False
    assert "supervisor" not in run_status(True, 3.0, "x")


def test_study_metrics_carry_actuator_metrics_and_feasibility_by_hand():
    from adaptive_ies.models.data import synthetic_experiment
    from adaptive_ies.models.linear import ghx_model
    from adaptive_ies.models.plant import perturb
    from adaptive_ies.studies.reproduce import run_study
    from adaptive_ies.studies.study import load_preset

    res = run_study(synthetic_experiment(), load_preset("tuned"), n_samples=300, multipliers=(), progress=False)
    doc = res.metrics["cases"]["no_disturbance"]["controllers"]
    ref = res.reference
    for name in ("lqr_nominal", "mrac"):
        run = res.runs[("no_disturbance", name)]
        got = doc[name]["actuators"]["inputs"]["PV006"]
        u = run.u[:, 0]
        assert got["travel"] == pytest.approx(np.abs(np.diff(u)).sum(), rel=1e-12)
        assert got["time_at_limit"] == pytest.approx(np.mean((u <= 1e-6) | (u >= 1 - 1e-6)), abs=1e-12)
        assert got["peak_rate"] == pytest.approx(np.abs(np.diff(u)).max(), rel=1e-12)  # 1 s samples
        assert doc[name]["actuators"]["limits_from"] == "ghx_actuators()"
        # issue 22 item 5: the share of samples outside the range, by hand
        out = (run.u < [0.0, 0.15]) | (run.u > [1.0, 0.85])
        assert got["fraction_outside"] == pytest.approx(out[:, 0].mean(), abs=1e-12)
        assert doc[name]["actuators"]["fraction_outside"] == pytest.approx(out.any(axis=1).mean(), abs=1e-12)
    # the report states them, and its sentence follows the numbers
    import copy

    from adaptive_ies.studies.report import actuator_lines

    text = "\n".join(actuator_lines(res.metrics))
    assert "adaptive-ies deploy" in text and "| no matched disturbance | LQR (nominal) |" in text
    flipped = copy.deepcopy(res.metrics)
    for case in flipped["cases"].values():
        for m in case["controllers"].values():
            if "actuators" in m:
                m["actuators"]["fraction_outside"] = 0.0
    assert "Every run shown stays within the GHX actuators' range." in "\n".join(actuator_lines(flipped))
    flipped["cases"]["no_disturbance"]["controllers"]["mrac"]["actuators"]["fraction_outside"] = 0.25
    text = "\n".join(actuator_lines(flipped))
    assert "Outside it in part of the run: LQR (x) + AC (no matched disturbance)." in text
    assert "| no matched disturbance | LQR (x) + AC | 25.0 % |" in text
    # exact tracking on the mu = 1.5 plant (no disturbance): u* = B^-1 (dx_ref/dt - A x_ref - D)
    p = perturb(ghx_model(), 1.5)
    xr = ref.x_ref
    u_star = np.linalg.solve(p.B, (np.gradient(xr, ref.t, axis=0) - xr @ p.A.T - p.D).T).T
    inside = np.all((u_star >= [0.0, 0.15]) & (u_star <= [1.0, 0.85]), axis=1)
    assert doc["mrac"]["feasibility"]["feasible_fraction"] == pytest.approx(inside.mean(), abs=1e-12)
    assert doc["mrac"]["feasibility"]["inputs"]["PV006"]["u_star_min"] == pytest.approx(u_star[:, 0].min(), rel=1e-9)


def test_ratios_to_a_zero_baseline_are_null_not_a_crash():
    # found by the fuzzed-TOML test: a scenario that stays on its reference has MAE 0 and CE 0 for
    # both the controller and its LQR baseline; the normalised figures are then undefined
    from adaptive_ies.simulation.metrics import Metrics

    zero = Metrics(np.array([0.0, 0.0]), np.array([0.0, 1.0]), 0.0, 0.0, 0.1, 20.0)
    one = Metrics(np.array([1.0, 2.0]), np.array([3.0, 4.0]), 5.0, 6.0, 0.1, 20.0)
    d = one.to_dict(zero)
    assert d["nmae"] == [None, None] and d["nitae"] == [None, 4.0] and d["nce"] is None
    assert one.to_dict(one)["nmae"] == [1.0, 1.0]
