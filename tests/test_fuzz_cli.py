"""Fuzzed CSV input to the CLI: never a traceback, never a hang, always exit status 0 or 2."""

from __future__ import annotations

import importlib.util
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("adaptive_ies.cli.check") is None,
    reason="the CLI registry lists check/simulate, which come from the main branch",
)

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
def test_replay_on_fuzzed_csv_exits_0_or_2(text, tmp_path, capsys):
    from adaptive_ies.cli import main

    work = Path(tempfile.mkdtemp(dir=tmp_path))  # tmp_path is shared by the examples
    path = work / "fuzz.csv"
    path.write_text(text, encoding="utf-8", errors="replace")
    out = work / "out"
    code = main(["replay", "--data", str(path), "--samples", "12", "--out", str(out)])
    err = capsys.readouterr().err
    assert code in (0, 2)
    assert "Traceback" not in err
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
