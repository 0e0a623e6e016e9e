"""Resuming within one period: a standby runtime takes over a killed one at its next tick (lockstep:
equal to the uninterrupted run to 1e-9, no period lost, resent or repeated), and a resumed free-running
run rejoins the plant's clock (its first tick within one period of the plant's time, the periods it
was down counted as missed deadlines). Nothing here is timed: the checks are on plant and controller
times, which the wall clock does not enter."""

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

DURATION = 100


def _cmd(run_file, *extra):
    return [sys.executable, "-m", "adaptive_ies", "run", str(run_file), "--insecure", "--duration", str(DURATION),
            *extra]


def _records(path):
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_bytes().split(b"\n")[:-1]]


def _wait(predicate, what, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_standby_takes_over_a_killed_runtime_at_its_next_tick(tmp_path):
    base, crash = tmp_path / "base", tmp_path / "crash"
    plant_a, run_a = write_files(base, port=free_port(), n_samples=DURATION + 1)
    with ServerThread(plant_a):
        done = subprocess.run(_cmd(run_a), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    plant_b, run_b = write_files(crash, port=free_port(), n_samples=DURATION + 1, speed=4.0)  # paced: 0.25 s a tick
    log_b = crash / "out" / "run.jsonl"
    rng = np.random.default_rng(29)
    with ServerThread(plant_b) as srv:
        active = subprocess.Popen(_cmd(run_b), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _wait(lambda: srv.server.sim.tick >= 5, "the active runtime's first ticks")
        # a second runtime on the same files is refused while the first holds them
        second = subprocess.run(_cmd(run_b), capture_output=True, text=True, timeout=300)
        assert second.returncode == 2 and "--standby" in second.stderr, second.stderr
        standby = subprocess.Popen(_cmd(run_b, "--standby"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                   text=True)
        assert "standby" in standby.stderr.readline()  # connected and waiting
        _wait(lambda: srv.server.sim.tick >= 50, "tick 50")
        time.sleep(rng.uniform(0.0, 0.03))
        assert active.poll() is None, active.stderr.read().decode()
        os.kill(active.pid, signal.SIGKILL)
        active.wait(30)
        killed_at = srv.server.sim.tick
        assert standby.wait(300) == 0, standby.stderr.read()
    assert 50 <= killed_at < DURATION
    records = _records(log_b)
    ticks = tick_records(records)
    assert [r["tick"] for r in ticks] == list(range(DURATION + 1))  # every tick once: none lost, none repeated
    starts = [r for r in records if r.get("event") == "start"]
    assert [s["resumed"] for s in starts] == [False, True] and starts[1]["next_tick"] >= 50
    taken = next(r for r in ticks if r["tick"] == starts[1]["next_tick"])
    before = next(r for r in ticks if r["tick"] == starts[1]["next_tick"] - 1)
    # the first tick after the take-over is the plant's next period: at most the one write that the
    # killed runtime did not make is resent, never a run of held periods
    assert taken["plant_time"] == pytest.approx(before["plant_time"] + 1.0, abs=1e-9)
    assert all(r.get("periods", 0) <= 1 for r in records if r.get("event") == "resent")
    a = tick_records(_records(base / "out" / "run.jsonl"))
    for key in ("x", "x_r", "u_cmd", "u_auto", "theta"):
        np.testing.assert_allclose(np.array([r[key] for r in ticks]), np.array([r[key] for r in a]), rtol=0,
                                   atol=1e-9, err_msg=key)


def test_a_resumed_free_running_run_rejoins_the_plant_clock(tmp_path):
    speed = 20.0  # a 50 ms period: the runtime is down for many periods while it restarts
    plant, run = write_files(tmp_path, port=free_port(), lockstep=False, speed=speed, n_samples=DURATION + 1)
    log = tmp_path / "out" / "run.jsonl"
    with ServerThread(plant, lockstep=False):
        first = subprocess.Popen(_cmd(run), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _wait(lambda: len(tick_records(_records(log))) >= 20, "20 ticks")
        os.kill(first.pid, signal.SIGKILL)
        first.wait(30)
        time.sleep(0.5)  # ten periods more down
        done = subprocess.run(_cmd(run), capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
    records = _records(log)
    start = next(i for i, r in enumerate(records) if r.get("event") == "start" and r["resumed"])
    killed = tick_records(records[:start])
    resumed = tick_records(records[start:])
    offset = killed[-1]["plant_time"] - killed[-1]["t"]  # plant time minus controller time before the kill
    down = resumed[0]["plant_time"] - killed[-1]["plant_time"]
    assert down >= 10 * 1.0  # the plant ran on for at least the ten periods slept
    # the first tick after the restart is at the plant's period, not where the killed run stopped
    assert abs(resumed[0]["plant_time"] - offset - resumed[0]["t"]) <= 1.0
    skipped = [r for r in records[start:] if r.get("event") == "missed_deadline" and r.get("reason") == "resumed"]
    assert len(skipped) == 1 and skipped[0]["skipped"] == resumed[0]["tick"] - killed[-1]["tick"] - 1
    # every period accounted for: run once or counted as missed
    ids = [r["tick"] for r in tick_records(records)]
    assert ids == sorted(set(ids)) and ids[-1] + 1 == len(ids) + resumed[-1]["timing"]["missed"]
