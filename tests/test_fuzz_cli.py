"""Fuzzed CSV and TOML input to the CLI: never a traceback, never a hang, always exit status 0, 2 or 3 (a diverged loop)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

HEADER = "time_sec,opening_PV006,mflow_pump_out,T_pump_in,T_heater_out,mflow_GHX_bypass,qghx_kW"
ROWS = [f"{k},{0.5 * (k > 4)},0.7,10,20,{0.8 - 0.01 * k},{50 + k}" for k in range(12)]


@st.composite
def fuzzed_csv(draw):
    lines = [HEADER] + list(ROWS)
    for _ in range(draw(st.integers(0, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["drop", "dup", "garble", "cell", "swap"]))
        if op == "drop":
            lines.pop(i)
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "swap" and i + 1 < len(lines):
            lines[i], lines[i + 1] = lines[i + 1], lines[i]
        elif op == "cell":
            cells = lines[i].split(",")
            j = draw(st.integers(0, len(cells) - 1))
            cells[j] = draw(st.sampled_from(["", "nan", "inf", "-1e308", "abc", "1e400", "0x10", " "]))
            lines[i] = ",".join(cells)
        else:
            lines[i] = draw(st.text(max_size=30))
    return "\n".join(lines) + "\n"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture], derandomize=True)
@given(text=fuzzed_csv())
def test_replay_on_fuzzed_csv_exits_0_2_or_3(text, tmp_path, capsys):
    from adaptive_ies.cli import main

    work = Path(tempfile.mkdtemp(dir=tmp_path))  # tmp_path is shared by the examples
    path = work / "fuzz.csv"
    path.write_text(text, encoding="utf-8", errors="replace")
    out = work / "out"
    code = main(["replay", "--data", str(path), "--samples", "12", "--out", str(out)])
    err = capsys.readouterr().err
    assert code in (0, 2, 3)  # 3: the loop diverged on the fuzzed reference, said in one line
    assert "Traceback" not in err
    if code == 3:
        assert err.startswith("adaptive-ies replay: the closed loop diverged") and err.count("\n") == 1
    if code == 2:
        assert err.startswith("adaptive-ies: error:") and err.count("\n") == 1
        assert not (out / "replay.json").exists()
    else:
        assert (out / "replay.json").exists()


@pytest.mark.parametrize("args", [["replay", "--fault-rate", "2"], ["replay", "--samples", "2"],
                                  ["replay", "--data", "/nonexistent/x.csv"], ["replay", "--seed", "x"]])
def test_replay_bad_arguments_exit_2(args, capsys):
    from adaptive_ies.cli import main

    try:
        code = main(args)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    assert code == 2
    assert "Traceback" not in capsys.readouterr().err


# A small valid scenario (fast: 20 s of a scalar loop) that the fuzzer mutates key by key.
SCENARIO_LINES = [
    "[scenario]", 'name = "fuzz"',
    "[nominal]", "A = [[0.0]]", "B = [[4.0]]",
    "[plant]", "A = [[1.0]]", "B = [[3.0]]", 'basis = "none"',
    "[reference]", 'kind = "model"', "A_m = [[-4.0]]", "B_m = [[4.0]]", 'command = ["sign(sin(0.5*t))"]',
    "t_end = 20.0", "dt = 0.5",
    "[controller]", 'kind = "mrac"', "gamma = 2.0", "q_lyap = 1.0", "use_basis = false", 'basis = "none"',
    'initial = "nominal"',
]
# One mutation the fuzzer may or may not draw, given to it as an explicit example so that the
# divergence branch below always runs: the plant's input sign flipped (B = -3 against the nominal
# B = 4), on which the adaptive loop diverges and simulate exits 3 with its one-line message.
DIVERGING = "\n".join("B = [[-3.0]]" if line == "B = [[3.0]]" else line for line in SCENARIO_LINES) + "\n"
TOML_VALUES = ["1", "-1", "0", "1e400", "nan", "inf", '"abc"', "true", "[]", "[[1.0, 2.0]]", "[[1.0], [2.0]]",
               '["x0"]', '["__import__(\'os\')"]', "{}", '"sin"', "[[nan]]", "1e308"]


@st.composite
def fuzzed_toml(draw):
    lines = list(SCENARIO_LINES)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["drop", "value", "key", "garble", "dup"]))
        if op == "drop":
            lines.pop(i)
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "value" and "=" in lines[i]:
            lines[i] = lines[i].split("=")[0] + "= " + draw(st.sampled_from(TOML_VALUES))
        elif op == "key" and "=" in lines[i]:
            lines[i] = draw(st.sampled_from(["colour", "B_r", "x0", "Gamma"])) + " =" + lines[i].split("=", 1)[1]
        else:
            lines[i] = draw(st.text(max_size=25))
    return "\n".join(lines) + "\n"


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture], derandomize=True)
@given(text=fuzzed_toml())
@example(text=DIVERGING)
def test_simulate_on_fuzzed_toml_exits_0_or_2(text, tmp_path, capsys):
    from adaptive_ies.cli import main

    work = Path(tempfile.mkdtemp(dir=tmp_path))
    path = work / "fuzz.toml"
    path.write_text(text, encoding="utf-8", errors="replace")
    out = work / "out"
    code = main(["simulate", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code in (0, 2, 3)  # 3: the loop diverged on the fuzzed reference, said in one line
    assert "Traceback" not in err
    if text == DIVERGING:
        assert code == 3, err
    if code == 3:
        assert err.startswith("adaptive-ies simulate: the closed loop diverged at t = ") and err.count("\n") == 1
        assert "Try:" in err
    if code == 2:
        assert err.startswith("adaptive-ies: error:") and err.count("\n") == 1
        assert not (out / "metrics.json").exists()
    else:
        assert (out / "metrics.json").exists() and (out / "trajectories.csv").exists()
