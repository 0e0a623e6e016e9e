"""Crash safety: kill -9 the runtime at any moment; the resumed lockstep run equals the
uninterrupted one to 1e-9 and the log has every tick exactly once, with no torn record."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from runtime_helpers import ServerThread, free_port, tick_records, write_files  # noqa: E402

DURATION = 160


def _cmd(run_file):
    return [sys.executable, "-m", "adaptive_ies", "run", str(run_file), "--insecure", "--duration", str(DURATION)]


def _lines(path):
    return path.read_bytes().split(b"\n") if path.exists() else []


def test_kill_9_and_resume_equals_the_uninterrupted_run(tmp_path):
    base, crash = tmp_path / "base", tmp_path / "crash"
    plant_a, run_a = write_files(base, port=free_port(), n_samples=DURATION + 1)
    with ServerThread(plant_a):
        done = subprocess.run(_cmd(run_a), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    plant_b, run_b = write_files(crash, port=free_port(), n_samples=DURATION + 1)
    log_b = crash / "out" / "run.jsonl"
    kills = 0
    rng = np.random.default_rng(23)
    with ServerThread(plant_b) as srv:
        for target in (40, 100):  # kill -9 twice, at a random moment after the run reached a tick
            proc = subprocess.Popen(_cmd(run_b), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and srv.server.sim.tick < target:
                time.sleep(0.002)
            time.sleep(rng.uniform(0.0, 0.03))
            assert proc.poll() is None, proc.stderr.read().decode()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(30)
            kills += 1
        resumed_at = srv.server.sim.tick
        t0 = time.monotonic()
        done = subprocess.run(_cmd(run_b), capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
    assert kills == 2 and 100 <= resumed_at < DURATION
    # every line is a complete JSON record; every tick exactly once, in order
    raw = log_b.read_bytes()
    assert raw.endswith(b"\n")
    records = [json.loads(line) for line in raw.splitlines()]
    ticks = [r["tick"] for r in tick_records(records)]
    assert ticks == list(range(DURATION + 1))
    starts = [r for r in records if r.get("event") == "start"]
    assert [s["resumed"] for s in starts] == [False, True, True]
    assert starts[1]["next_tick"] >= 40 and starts[2]["next_tick"] >= 100
    a = tick_records([json.loads(line) for line in (base / "out" / "run.jsonl").read_bytes().splitlines()])
    b = tick_records(records)
    for key in ("x", "x_r", "u_cmd", "u_auto"):
        np.testing.assert_allclose(np.array([r[key] for r in b]), np.array([r[key] for r in a]), rtol=0, atol=1e-9,
                                   err_msg=key)
    assert time.monotonic() - t0 < 300


def test_a_torn_line_and_the_records_past_the_checkpoint_are_cut_on_resume(tmp_path):
    from adaptive_ies.runtime.journal import TickLog, read_log

    path = tmp_path / "run.jsonl"
    lines = [json.dumps({"tick": k, "x": [k]}) for k in range(5)] + [json.dumps({"tick": 5, "event": "mode"})]
    path.write_bytes(("\n".join(lines) + "\n").encode() + b'{"tick": 6, "x": [')  # killed mid-write
    log = TickLog(path, next_tick=4)  # the checkpoint says tick 4 runs next: its record goes, and all after
    log.append({"tick": 4, "x": [40]})
    log.close()
    assert [(r["tick"], r["x"]) for r in read_log(path)] == [(0, [0]), (1, [1]), (2, [2]), (3, [3]), (4, [40])]
    assert path.read_bytes().endswith(b"\n")
    fresh = TickLog(path, next_tick=None)  # a fresh run keeps the old log beside it
    fresh.close()
    assert path.read_bytes() == b"" and (tmp_path / "run.jsonl.prev").exists()
