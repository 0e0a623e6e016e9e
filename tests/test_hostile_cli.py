"""A hostile sweep of the command line (issue 26): every flag of every sub-command gets values it
must refuse, and each invocation must exit 2 with one line on stderr, write nothing, and name only
options that exist.

Every flag takes a type of the one validation layer (:mod:`adaptive_ies.cli.args`), which lists the
values it refuses; a flag without such a type fails the sweep, so a new flag cannot skip the layer.
"""

from __future__ import annotations

import argparse
import os
import re
from pathlib import Path

import pytest

from adaptive_ies.cli import build_parser, main
from adaptive_ies.cli.args import Arg
from conftest import REPO, TEDS_DIR, require_teds

SCENARIO = str(REPO / "examples" / "scalar_mrac.toml")
RUN = str(TEDS_DIR / "simulated_runs" / "ghx_run1.csv")
# the positional arguments a sub-command needs before its flags are looked at
POSITIONAL = {"simulate": [SCENARIO], "identify": [RUN], "export-fmu": [SCENARIO]}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options() -> dict[str, set[str]]:
    return {cmd: {s for a in p._actions for s in a.option_strings} for cmd, p in _subparsers().items()}


def _cases() -> list[tuple[str, str, str]]:
    """``(command, flag, bad value)`` for every typed flag and every value its type refuses."""
    out = []
    for cmd, p in _subparsers().items():
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._StoreTrueAction)):
                continue
            flag = a.option_strings[0] if a.option_strings else a.dest
            if a.choices is not None:
                out += [(cmd, flag, v) for v in ("", " ", "nope", "NaN", "x" * 300)]
            elif isinstance(a.type, Arg):
                out += [(cmd, flag, v) for v in a.type.bad_values()]
    return out


def test_every_flag_takes_a_type_of_the_validation_layer():
    untyped = [f"{cmd} {a.option_strings or a.dest}" for cmd, p in _subparsers().items() for a in p._actions
               if not isinstance(a, (argparse._HelpAction, argparse._StoreTrueAction))
               and a.choices is None and not isinstance(a.type, Arg)]
    assert not untyped, "flags outside adaptive_ies.cli.args: " + ", ".join(untyped)


CASES = _cases()
OPTIONS = _options()
# the sub-commands' flags that conflict with another flag or do not apply to the chosen kind
CONFLICTS = [
    ["check", SCENARIO, "--multiplier", "2"], ["check", SCENARIO, "--Q", "5"], ["check", SCENARIO, "--R", "5"],
    ["check", SCENARIO, "--data", SCENARIO],
    ["montecarlo", "--uncertainty", "gaussian", "--fraction", "0.3"],
    ["montecarlo", "--uncertainty", "box", "--rel-std", "0.1"],
    ["montecarlo", "--uncertainty", SCENARIO, "--coefficients", "A[0,0]"],
    ["montecarlo", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"],
    ["replay", "--seed", "3"],
    ["identify", RUN, "--calibrate-folds", "0", "--cv-ensemble", "10"],
    ["identify", RUN, "--calibrate-folds", "1"],
    ["tune", "--gammas", ",".join(["1"] * 50), "--q-lyaps", ",".join(["1"] * 50)],
]


def _refused(argv, tmp_path, capsys):
    before = sorted(p.name for p in tmp_path.iterdir())
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse refuses through the parser's exit
        code = exc.code
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err
    assert code == 2, (argv, code, err[-500:])
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("adaptive-ies: error:") and "Traceback" not in err, (argv, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == before, f"{argv} wrote files"
    # every option the message names exists: in this sub-command, or in the one it names
    options = OPTIONS
    for opt in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", lines[0]):
        named = [c for c in options if re.search(rf"\b{c}\b", lines[0]) and opt in options[c]]
        assert opt in options[argv[0]] or named, (argv, opt, lines[0])


@pytest.fixture
def inputs(tmp_path):
    require_teds()  # RUN is a TEDS run
    (tmp_path / "afile.txt").write_text("x")
    return tmp_path


@pytest.mark.parametrize("cmd, flag, value", CASES, ids=[f"{c} {f} {v!r}" for c, f, v in CASES])
def test_a_bad_flag_value_is_refused_in_one_line_before_any_work(cmd, flag, value, inputs, capsys):
    positional = list(POSITIONAL.get(cmd, []))
    if flag.startswith("-"):
        argv = [cmd, *positional, flag, value]
    else:  # the bad value stands in the positional's place (check's scenario is optional)
        argv = [cmd, value, *positional[1:]]
    _refused(argv, inputs, capsys)


@pytest.mark.parametrize("argv", CONFLICTS, ids=[" ".join(Path(a).name for a in c) for c in CONFLICTS])
def test_a_flag_that_does_not_apply_or_conflicts_is_refused(argv, inputs, capsys):
    _refused(list(argv), inputs, capsys)


@pytest.mark.parametrize("cmd", ["reproduce", "deploy", "montecarlo", "identify", "simulate", "replay"])
def test_an_output_folder_that_is_a_file_is_refused(cmd, inputs, capsys):
    _refused([cmd, *POSITIONAL.get(cmd, []), "--out", str(inputs / "afile.txt")], inputs, capsys)




# ------------------------------------------------------------------ scenario keys

def _scenario_cases() -> list[tuple[str, int, str]]:
    """``(example, line number, bad value)``: every ``key = value`` line of every shipped example gets
    a value of the wrong type, non-finite numbers and an empty list."""
    out = []
    for path in sorted((REPO / "examples").glob("*.toml")):
        for i, line in enumerate(path.read_text().splitlines()):
            m = re.match(r"\s*([A-Za-z_][\w]*)\s*=\s*(.+)$", line)
            if not m or line.lstrip().startswith("#"):
                continue
            value = m[2].strip()
            if value.startswith('"') and m[1] in ("name", "description", "source"):
                bad = ["42", "[]", '"' + "x" * 5000 + '"']  # free text: wrong type, empty list, too long
            elif value.startswith('"'):
                bad = ["42", "[]", '"no-such-option"']
            elif value in ("true", "false"):
                bad = ['"yes"', "2", "[]"]
            else:
                bad = ['"text"', "nan", "inf", "[]", "true"]
            out += [(path.name, i, b) for b in bad]
    return out


SCENARIO_CASES = _scenario_cases()


@pytest.mark.parametrize("example, line, value", SCENARIO_CASES,
                         ids=[f"{e}:{n + 1} {v[:20]!r}" for e, n, v in SCENARIO_CASES])
def test_a_bad_scenario_value_is_refused_by_check_and_simulate_alike(example, line, value, tmp_path, capsys):
    lines = (REPO / "examples" / example).read_text().splitlines()
    key = lines[line].split("=", 1)[0]
    lines[line] = f"{key}= {value}"
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n")
    (tmp_path / "w").mkdir()
    for cmd in (["check", str(path), "--no-feasibility"], ["simulate", str(path), "--out", "out"]):
        _refused(cmd, tmp_path / "w", capsys)


def test_the_sweep_is_large():
    total = len(CASES) + len(CONFLICTS) + 2 * len(SCENARIO_CASES)
    assert total >= 500, total


# ------------------------------------------------------------------ keys that conflict or do not apply

def _edit(example: str, table: str, extra: str = "", drop: tuple[str, ...] = ()) -> str:
    """``example`` with ``extra`` lines added at the top of ``[table]`` and the keys ``drop`` removed."""
    out = []
    for line in (REPO / "examples" / example).read_text().splitlines():
        if line.split("=")[0].strip() in drop:
            continue
        out.append(line)
        if line.strip() == f"[{table}]":
            out.append(extra)
    return "\n".join(out) + "\n"


SCENARIO_CONFLICTS = {
    "built-in model with E": _edit("ghx_paper.toml", "nominal", 'E = [[1.0], [0.0]]\nexogenous = ["T_pump_in"]'),
    "built-in model with A": _edit("ghx_paper.toml", "nominal", "A = [[0.0, 1.0], [0.0, 0.0]]"),
    "E wrongly sized": _edit("scalar_mrac.toml", "nominal", 'E = [[1.0, 2.0]]\nexogenous = ["w0"]'),
    "exogenous without E": _edit("scalar_mrac.toml", "nominal", 'exogenous = ["w0"]'),
    "entries without multiplier": _edit("scalar_mrac.toml", "plant", 'entries = ["A[0,0]*mu"]'),
    "data with x_ref": _edit("ghx_paper.toml", "reference", 'x_ref = ["0", "0"]'),
    "data with t_end": _edit("ghx_paper.toml", "reference", "t_end = 10.0"),
    "lqr reference with A_m": _edit("ghx_paper.toml", "reference", "A_m = [[-1.0, 0.0], [0.0, -1.0]]"),
    "model reference with x_ref": _edit("scalar_mrac.toml", "reference", 'x_ref = ["0"]'),
    "savgol without data": _edit("scalar_mrac.toml", "reference", "savgol_window = 11"),
    "lqr kind with MRAC keys": _edit("ghx_paper.toml", "controller", "", drop=("kind",)).replace(
        "[controller]\n", '[controller]\nkind = "lqr"\n'),
    "R = 0 with a given reference model": _edit("scalar_mrac.toml", "controller", "R = 0.0"),
    "negative Q with a given reference model": _edit("scalar_mrac.toml", "controller", "Q = -1.0"),
    "rtol of 10": _edit("scalar_mrac.toml", "simulation", "rtol = 10.0"),
    "2000 states": _edit("scalar_mrac.toml", "nominal", "", drop=("A", "B", "state_names", "input_names")).replace(
        "[nominal]\n", "[nominal]\nA = [" + ", ".join(["[" + ", ".join(["0.0"] * 3) + "]"] * 2000) + "]\nB = [[1.0]]\n"),
}


@pytest.mark.parametrize("name", sorted(SCENARIO_CONFLICTS))
def test_scenario_keys_that_conflict_or_do_not_apply_are_refused(name, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(SCENARIO_CONFLICTS[name])
    (tmp_path / "w").mkdir()
    for cmd in (["check", str(path), "--no-feasibility"], ["simulate", str(path), "--out", "out"]):
        _refused(cmd, tmp_path / "w", capsys)


def test_a_preset_with_a_misspelled_key_is_refused(tmp_path, capsys):
    preset = tmp_path / "p.json"
    preset.write_text('{"gama": 5.0}')
    (tmp_path / "w").mkdir()
    _refused(["reproduce", "--preset", str(preset), "--n-samples", "20", "--no-sweep"], tmp_path / "w", capsys)


def test_a_data_reference_with_a_gap_in_time_is_refused_before_it_runs(tmp_path, capsys):
    require_teds()
    lines = (TEDS_DIR / "experiment_ghx_formatted.csv").read_text().splitlines()
    del lines[300:310]  # ten seconds missing
    (tmp_path / "gap.csv").write_text("\n".join(lines) + "\n")
    text = _edit("ghx_paper.toml", "reference", "", drop=("data",)).replace(
        "[reference]\n", f'[reference]\ndata = "{tmp_path / "gap.csv"}"\n')
    (tmp_path / "gap.toml").write_text(text)
    (tmp_path / "w").mkdir()
    _refused(["simulate", str(tmp_path / "gap.toml"), "--out", "out"], tmp_path / "w", capsys)
