"""Scenario files and the check/simulate commands, end to end."""

import json

import numpy as np
import pytest

from adaptive_ies.cli import main
from adaptive_ies.exceptions import ScenarioError
from adaptive_ies.studies.scenario import load_scenario, parse_scenario
from conftest import REPO

EXAMPLES = REPO / "examples"


def _col(folder, name):
    """One column of ``trajectories.csv`` by its exact header (numpy's names=True mangles brackets)."""
    path = folder / "trajectories.csv"
    header = path.read_text().split("\n", 1)[0].split(",")
    return np.loadtxt(path, delimiter=",", skiprows=1)[:, header.index(name)]


def test_scalar_example_runs_and_converges_to_ideal_gains(tmp_path, capsys):
    assert main(["simulate", str(EXAMPLES / "scalar_mrac.toml"), "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["controller"] == "mrac" and len(doc["metrics"]["mae"]) == 1
    # textbook ideal gains theta_r* = b_m / b = 4/3 and theta_x* = (a_m - a) / b = -5/3
    assert _col(tmp_path, "Theta[u0;r:r0]")[-1] == pytest.approx(4 / 3, rel=0.05)
    assert _col(tmp_path, "Theta[u0;x:x0]")[-1] == pytest.approx(-5 / 3, rel=0.05)
    assert (tmp_path / "plot.png").stat().st_size > 1000


def test_ghx_example_parses_with_paper_perturbation():
    sc = load_scenario(EXAMPLES / "ghx_paper.toml")
    assert sc.synthetic and sc.reference.n_samples == 5251
    np.testing.assert_allclose(sc.plant.model.A[1, 0], sc.nominal.A[1, 0] / 1.5)
    np.testing.assert_allclose(sc.plant.model.D[1], sc.nominal.D[1] * 1.5)
    assert sc.controller.name == "mrac_explicit_d" and sc.baseline is not None


@pytest.mark.parametrize(
    "doc, match",
    [
        ({"plant": {"B": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]}}, r"plant\.B: expected 2x2, got 2x3"),
        ({"plant": {"colour": 1}}, r"plant\.colour: unknown key"),
        ({"gadget": {}}, r"gadget: unknown table"),
        ({"controller": {"gamma": "fast"}}, r"controller\.gamma: expected a number"),
        ({"controller": {"explicit_d": 1}}, r"controller\.explicit_d: expected true or false"),
        ({"controller": {"kind": "pid"}}, r"controller\.kind"),
        ({"plant": {"basis": ["__import__('os')"]}}, r"plant\.basis"),
        ({"reference": {"kind": "model", "A_m": [[1.0]], "B_m": [[1.0]], "command": ["1"]},
          "nominal": {"A": [[0.0]], "B": [[1.0]]}}, r"not Hurwitz"),
        ({"simulation": {"method": "euler"}}, r"simulation\.method"),
        ({"plant": {"disturbance": ["x0", "0"]}}, r"plant\.disturbance"),
    ],
)
def test_scenario_errors_name_the_key_path(doc, match):
    doc.setdefault("reference", {}).setdefault("data", "synthetic") if "kind" not in doc.get("reference", {}) else None
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(doc)


def test_cli_errors_are_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nB = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]\n")
    assert main(["simulate", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "plant.B: expected 2x2, got 2x3" in err
    assert not (tmp_path / "o").exists()
    assert main(["simulate", str(tmp_path / "missing.toml")]) == 2
    assert main(["simulate"]) == 2  # the scenario is required


def test_check_reports_assumption_2_failure_for_perturbed_ghx(capsys):
    assert main(["check", "--json"]) == 0
    reports = json.loads(capsys.readouterr().out)
    nominal, perturbed = reports
    assert nominal["all_passed"]
    a2 = perturbed["assumptions"][1]
    assert a2["name"] == "Assumption 2" and not a2["passed"]
    ev = sorted(a2["details"]["eigenvalues"]["real"])
    assert ev == pytest.approx([2 / 3, 1.0], rel=1e-9)


def test_exogenous_inputs_from_the_data_reach_the_loop():
    # [reference] exogenous reads the measured temperatures; nominal.E = B M is matched, so the LQR's
    # feed-forward -B^+ E w cancels E w and the run equals the same scenario without w
    from adaptive_ies.models.linear import ghx_model
    from adaptive_ies.simulation.simulate import simulate

    B = ghx_model().B
    E = (B @ np.array([[0.002, -0.001], [0.003, 0.004]])).tolist()
    base = {"nominal": {"A": ghx_model().A.tolist(), "B": B.tolist(), "D": ghx_model().D.tolist()},
            "reference": {"data": "synthetic", "n_samples": 600}, "controller": {"kind": "lqr"}}
    with_w = {**base, "nominal": {**base["nominal"], "E": E},
              "reference": {**base["reference"], "exogenous": ["T_pump_in", "T_heater_out"]}}
    a, b = parse_scenario(base), parse_scenario(with_w)
    assert b.nominal.exogenous == ("T_pump_in", "T_heater_out") and b.reference.w.shape == (600, 2)
    ra = simulate(a.plant, a.controller, a.reference)
    rb = simulate(b.plant, b.controller, b.reference)
    np.testing.assert_allclose(rb.x, ra.x, rtol=1e-9, atol=1e-9)
    # a plant E other than the nominal's is an error the loop sees
    wrong = {**with_w, "plant": {"E": (3 * np.asarray(E)).tolist()}}
    rc = simulate(parse_scenario(wrong).plant, parse_scenario(wrong).controller, b.reference)
    assert np.max(np.abs(rc.x - ra.x)) > 1e-3
    with pytest.raises(ScenarioError, match="reference.exogenous"):
        parse_scenario({**with_w, "reference": {**with_w["reference"], "exogenous": ["T_pump_in", "T_nowhere"]}})



def test_the_entry_point_ends_with_the_status_and_every_line_written(tmp_path, capsys):
    """``python -m adaptive_ies`` (and the console script) skips the interpreter's teardown: its
    exit status and its whole output through a pipe must be those of ``main`` in-process."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # a pipe's stdout buffered, as usual
    scenario = str(EXAMPLES / "scalar_mrac.toml")
    ok = subprocess.run([sys.executable, "-m", "adaptive_ies", "check", scenario], capture_output=True, text=True,
                        timeout=300, env=env)
    assert main(["check", scenario]) == 0
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout == capsys.readouterr().out and ok.stdout.count("\n") > 3
    missing = tmp_path / "missing.toml"
    bad = subprocess.run([sys.executable, "-m", "adaptive_ies", "simulate", str(missing)], capture_output=True,
                         text=True, timeout=300, env=env)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [f"adaptive-ies: error: argument scenario: expected an existing TOML "
                                               f"file, got '{missing}' (no such file) (see --help)"]
