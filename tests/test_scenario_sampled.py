"""Scenario files with the sampled-data tables ``[one_step]``, ``[mpc_adaptive]`` and ``[governor]``
(issue 22): ``check`` and ``simulate`` run them, and a refused key or value is one line.

Oracles: the actuators' limits themselves (every applied input within the magnitude limits and
moving at most the rate limit per sample, checked here on the written trajectories), and, for
``[one_step]``, the closed loop of a controller built directly from the same settings.
"""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from adaptive_ies.cli import main
from adaptive_ies.control.one_step import OneStepController, OneStepSettings
from adaptive_ies.exceptions import ScenarioError
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.studies.scenario import load_scenario
from conftest import REPO

EXAMPLE = REPO / "examples" / "ghx_one_step.toml"
N = 120


def _text(table: str | None = "one_step", body: str = "", kind: str = "lqr", actuators: bool = True) -> str:
    """The shipped example, shortened to ``N`` samples, with ``[one_step]`` swapped for ``table``."""
    text = EXAMPLE.read_text()
    text = text.replace('variant = "feasible"', f'variant = "feasible"\nn_samples = {N}')
    text = text[:text.index("\n[one_step]") + 1]
    text = text.replace('kind = "lqr"\nQ', f'kind = "{kind}"\nQ')
    if kind == "mrac":
        text = text.replace("R = 1000.0", "R = 1000.0\ngamma = 0.1\nexplicit_d = true")
    if not actuators:  # and the paper reference (the feasible one needs the limits)
        text = text.replace('[actuators]\npreset = "ghx"\n', "").replace('variant = "feasible"\n', "")
    return text + (f"[{table}]\n{body}\n" if table else "")


def _run(argv, tmp_path, capsys):
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    finally:
        os.chdir(cwd)
    return code, capsys.readouterr()


def _check_limits(folder):
    path = folder / "trajectories.csv"
    header = path.read_text().split("\n", 1)[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    act = ghx_actuators()
    u = data[:, [header.index(n) for n in ("PV006", "m_dot_pump_out")]]
    assert np.all(u >= act.lower - 1e-9) and np.all(u <= act.upper + 1e-9)
    assert np.all(np.abs(np.diff(u, axis=0)) <= np.asarray(act.rate) * 1.0 + 1e-9)


@pytest.mark.parametrize("table, body, kind, name", [
    ("one_step", 'adapt = true\nregressors = ["x", "u", "sin", "bias"]', "lqr", "osa_adaptive"),
    ("one_step", "adapt = false\nsmoothing = 0.001", "lqr", "osa_nominal"),
    ("mpc_adaptive", 'regressors = ["x", "u", "basis", "bias"]\nmin_samples = 5', "lqr", "mpc_adaptive"),
    ("governor", "compensation = false\nepsilon = 0.02", "mrac", "mrac_explicit_d_governed"),
])
def test_check_and_simulate_run_a_scenario_with_each_table(table, body, kind, name, tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(_text(table, body, kind))
    code, out = _run(["check", str(path), "--no-feasibility"], tmp_path, capsys)
    assert code == 0, out.err
    code, out = _run(["simulate", str(path), "--out", "out"], tmp_path, capsys)
    assert code == 0, out.err
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["controller"] == name and not doc["diverged"]
    assert "whole actuator model" in doc["actuators"]["applied"]
    assert "lqr_baseline" in doc
    _check_limits(tmp_path / "out")


def test_one_step_table_builds_the_controller_it_names(tmp_path):
    """The scenario's one-step loop equals the loop of a controller built here from the same settings."""
    path = tmp_path / "s.toml"
    path.write_text(_text("one_step", 'adapt = true\nregressors = ["x", "u", "sin", "bias"]\nsmoothing = 0.0005'))
    sc = load_scenario(path)
    assert sc.sampled.kind == "one_step" and sc.sampled.sample_time == 1.0
    ref, act = sc.reference, sc.actuators
    span = np.ptp(ref.x_ref, axis=0)
    mine = OneStepController(sc.nominal, act, OneStepSettings(adapt=True, regressors=("x", "u", "sin", "bias"),
                                                              smoothing=5e-4), span=span, u0=act.clip(ref.u_ref[0]))
    a = simulate_sampled([sc.plant], [sc.sampled.make()], ref, actuators=act).runs[0]
    b = simulate_sampled([sc.plant], [mine], ref, actuators=act).runs[0]
    np.testing.assert_array_equal(a.u, b.u)


@pytest.mark.parametrize("scale", ['"reference"', "[0.2, 1.5]"])
def test_one_step_move_scale_key(scale, tmp_path):
    """``[one_step] move_scale``: ``"reference"`` is each input's travel along the reference's input
    (summed here from ``u_ref``, at least 1 % of the range), a list is taken as given; the built
    controller prices a move by it (its tie-break weights ``smoothing / move_scale``, not the ranges'),
    and its loop equals a controller built here with it."""
    path = tmp_path / "s.toml"
    path.write_text(_text("one_step", f"adapt = false\ndead_band = 0.002\nsmoothing = 0.0005\nmove_scale = {scale}"))
    sc = load_scenario(path)
    ref, act = sc.reference, sc.actuators
    tv = np.maximum(np.abs(np.diff(ref.u_ref, axis=0)).sum(axis=0), 0.01 * (act.upper - act.lower))  # 1 % floor
    want = tv if scale == '"reference"' else np.array([0.2, 1.5])
    built = sc.sampled.make()
    np.testing.assert_allclose(built._eps, 5e-4 / want, rtol=1e-12)
    assert not np.allclose(built._eps, 5e-4 / (act.upper - act.lower))
    mine = OneStepController(sc.nominal, act, OneStepSettings(adapt=False, dead_band=0.002, smoothing=5e-4),
                             span=np.ptp(ref.x_ref, axis=0), u0=act.clip(ref.u_ref[0]), move_scale=want)
    a = simulate_sampled([sc.plant], [built], ref, actuators=act).runs[0]
    b = simulate_sampled([sc.plant], [mine], ref, actuators=act).runs[0]
    np.testing.assert_array_equal(a.u, b.u)


REFUSED = {
    "move_scale word": (_text("one_step", 'move_scale = "travel"'), r"one_step\.move_scale: give 'range'"),
    "move_scale type": (_text("one_step", "move_scale = true"), r"one_step\.move_scale: expected a string"),
    "move_scale negative": (_text("one_step", "move_scale = [0.2, -1.0]"), r"move_scale must be 2 positive"),
    "no actuators": (_text(actuators=False), r"one_step: needs an \[actuators\] table"),
    "mrac with one_step": (_text(kind="mrac"), r"controller\.kind: \[one_step\] replaces"),
    "two controllers": (_text() + "[mpc_adaptive]\n", r"\[one_step\] and \[mpc_adaptive\]"),
    "governor with one_step": (_text() + "[governor]\n", r"governor: the governor is worn"),
    "period not the sampling": (_text("one_step", "sample_time = 2.0"), r"one_step\.sample_time: must equal"),
    "unknown one_step key": (_text("one_step", "forgeting = 0.9"), r"one_step\.forgeting: unknown key"),
    "one_step value out of range": (_text("one_step", "dominance = 1.5"), r"one_step\.dominance"),
    "mpc_adaptive out of range": (_text("mpc_adaptive", "forgetting = 1.5"), r"mpc_adaptive\.forgetting"),
    "governor out of range": (_text("governor", "decay = 2.0", kind="mrac"), r"governor\.decay"),
    "governor wrong type": (_text("governor", 'horizon = "long"', kind="mrac"), r"governor\.horizon"),
}


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_a_refused_table_is_one_line(name, tmp_path, capsys):
    text, match = REFUSED[name]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=match):
        load_scenario(path)
    for argv in (["check", str(path), "--no-feasibility"], ["simulate", str(path), "--out", "out"]):
        code, out = _run(argv, tmp_path, capsys)
        lines = out.err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("adaptive-ies: error:"), (argv, out.err)
        assert re.search(match, lines[0]), lines[0]
    assert not (tmp_path / "out").exists()
