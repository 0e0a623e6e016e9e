"""A shortened soak (3,000 plant seconds at speed 50, the restart at 10 %: a restarted server
process needs 10-40 wall seconds to listen again on a loaded machine, and the run must outlast it;
the full run is 20,000 at speed 200, see docs/runtime.md): plant server and runtime as two processes, the server stopped for ten periods and
killed and restarted mid-run, NaN, infinite, out-of-range and bad-status values injected. The runtime
keeps running, takes the safe action where it must, and its log loses nothing."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

ROOT = Path(__file__).resolve().parents[1]


def _soak_module():
    spec = importlib.util.spec_from_file_location("soak_runtime", ROOT / "benchmarks" / "soak_runtime.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_shortened_soak_keeps_running_and_loses_nothing(tmp_path):
    plant_seconds = 3000.0
    res = _soak_module().soak(tmp_path, plant_seconds, 50.0, stop_at=0.05, restart_at=0.1)
    assert res["exit_status"] == 0, res["stderr_tail"]
    # the log: complete lines, every tick once and in order, the skipped ones counted as missed deadlines
    assert not res["torn_last_line"] and res["ticks_strictly_increasing"] and res["duplicated_ticks"] == 0
    assert res["ticks_accounted"]
    records = [json.loads(line) for line in (tmp_path / "run.jsonl").read_bytes().splitlines()]
    # it ran to the end of its duration: the last period was run, or skipped as a missed deadline
    stop = [r for r in records if r.get("event") == "stop"]
    assert len(stop) == 1 and stop[0]["ticks"] * 1.0 > plant_seconds and res["last_t"] >= plant_seconds - 50.0
    ticks = [r for r in records if "event" not in r]
    # it took the safe action while the plant was gone, and came back to the adaptive law after
    events = res["events"]
    lost = ("connection_lost", "write_failed")
    assert sum(events.get(k, 0) for k in lost) >= 1 and events.get("connected", 0) >= 2
    restart = next(i for i, r in enumerate(records) if r.get("event") in lost)
    after = [r for r in records[restart:] if "event" not in r]
    assert any(r["source"] == "safe" for r in after)
    back = next(i for i, r in enumerate(records) if i > restart and r.get("event") == "connected")
    assert any(r["source"] == "auto" and not r["refused"] for r in records[back:] if "event" not in r)
    # the injected values were refused, never used
    reasons = {v for r in ticks for v in r["refused"].values()}
    assert {"not finite", "no connection"} <= reasons
    assert all(r["x"] is None or all(v is not None and abs(v) < 1e5 for v in r["x"])
               for r in ticks if not r["refused"])
    # the loop stayed bounded where it ran on good data
    assert res["tracking_error_max_second_half"] is not None
    assert res["tracking_error_max_second_half"][0] < 5.0 and res["tracking_error_max_second_half"][1] < 1500.0
