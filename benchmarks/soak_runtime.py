"""Soak of the live runtime: plant server and runtime as two processes over OPC UA on loopback.

Run: ``python benchmarks/soak_runtime.py --plant-seconds 20000 --speed 200 --out DIR``. The plant
server (``adaptive-ies plant serve``, free running at ``--speed``) injects five periods each of a
NaN, an infinity, an out-of-range value and a bad status every 1000 plant seconds (five, so that a
runtime skipping missed deadlines still reads them); at a quarter of the
run it is stopped (SIGSTOP) for ten periods, at half of it killed (SIGKILL) and started again from
its state file. The runtime (``adaptive-ies run --duration``) must keep running, take the safe
action where it must and lose nothing in its log. The last line printed is one JSON object: the
checks and the measured figures (tick lateness and duration p50/p99, missed deadlines, records,
sources, refusals, events; and ``steady_*``: the same before the server is first stopped, the run at
full speed with no outage in it). Timings depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

PLANT = """
[scenario]
name = "GHX soak"

[nominal]
model = "ghx"

[plant]
multiplier = 1.5
entries = ["A[1,0]/mu", "B[1,0]/mu", "B[1,1]/mu", "D[1]*mu"]
basis = "sin"
theta_nl = [[1.0, 0.0], [0.0, 1.0]]

[reference]
kind = "lqr"
data = "synthetic"

[actuators]
preset = "ghx"

[controller]
kind = "mrac"
Q = 10.0
R = 1000.0
gamma = 1e-4
q_lyap = 1e-6
explicit_d = true
initial = "nominal"

[server]
endpoint = "{url}"
period = 1.0
speed = {speed}
noise = [0.002, 0.5]
seed = 7
state_file = "plant_state.json"

[server.security]
policy = "none"
{inject}
"""

RUN = """
[run]
scenario = "plant.toml"
period = 1.0
speed = {speed}

[endpoint]
url = "{url}"

[endpoint.security]
policy = "none"

[reference]
x_ref = [0.4, 150.0]
u_ref = [0.5, 0.5]

[limits]
state_lower = [-50.0, -20000.0]   # plausibility bounds: a sensor's garbage, not the plant's operating range
state_upper = [50.0, 20000.0]

[watchdog]
hold_periods = 3
safe_action = "nominal"
reconnect_min = 0.05
reconnect_max = 0.5

[files]
log = "run.jsonl"
checkpoint = "run.checkpoint.json"

[dashboard]
address = ""
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _injections(seconds: float) -> str:
    out = []
    for base in range(0, int(seconds), 1000):
        for dt, state, value, periods in ((100, 0, '"nan"', 5), (200, 1, '"inf"', 5), (300, 1, "1e6", 5),
                                          (400, 0, '"bad"', 5)):
            out.append(f"\n[[server.inject]]\nt = {base + dt}.0\nstate = {state}\nvalue = {value}\nperiods = {periods}\n")
    return "".join(out)


def soak(out: Path, plant_seconds: float, speed: float, *, stop_at: float = 0.25, restart_at: float = 0.5) -> dict:
    """Run the soak in ``out`` (the server stopped at ``stop_at`` and restarted at ``restart_at`` of the
    run); return the checks and figures."""
    out.mkdir(parents=True, exist_ok=True)
    for name in ("run.jsonl", "run.checkpoint.json", "plant_state.json"):
        (out / name).unlink(missing_ok=True)
    url = f"opc.tcp://127.0.0.1:{_port()}/adaptive-ies/"
    (out / "plant.toml").write_text(PLANT.format(url=url, speed=speed, inject=_injections(plant_seconds)), encoding="utf-8")
    (out / "run.toml").write_text(RUN.format(url=url, speed=speed), encoding="utf-8")
    exe = [sys.executable, "-m", "adaptive_ies"]
    serve = exe + ["plant", "serve", str(out / "plant.toml"), "--insecure"]
    log = out / "run.jsonl"

    def start_server() -> subprocess.Popen:
        proc = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        proc.stderr.readline()  # "plant: serving ..." once it listens
        return proc

    def plant_time() -> float:
        """The controller time of the runtime's last log record [s] (-1 before the first)."""
        try:
            with open(log, "rb") as fh:
                fh.seek(max(0, log.stat().st_size - 4096))
                tail = fh.read().split(b"\n")
        except OSError:
            return -1.0
        for line in reversed(tail[:-1]):
            try:
                return float(json.loads(line)["t"])
            except (ValueError, KeyError):
                continue
        return -1.0

    server = start_server()
    wall0 = time.monotonic()
    runtime = subprocess.Popen(exe + ["run", str(out / "run.toml"), "--insecure", "--duration", str(plant_seconds)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = plant_seconds / speed
    stopped_at = restarted_at = restart_s = None
    def connected() -> bool:
        """Whether the runtime has connected once (the stop and the restart come after that)."""
        try:
            with open(log, "rb") as fh:
                return b'"event":"connected"' in fh.read(1 << 20)
        except OSError:
            return False

    seen = False
    try:
        while runtime.poll() is None and time.monotonic() - wall0 < 5 * wall + 120:
            seen = seen or connected()
            t = plant_time() if seen else -1.0
            if stopped_at is None and t > stop_at * plant_seconds:  # stopped for ten periods
                os.kill(server.pid, signal.SIGSTOP)
                time.sleep(10 * 1.0 / speed)
                os.kill(server.pid, signal.SIGCONT)
                stopped_at = t
            if restarted_at is None and t > restart_at * plant_seconds:  # killed and restarted from its state file
                server.kill()
                server.wait(30)
                restarted_at = t
                ready0 = time.monotonic()
                server = start_server()
                restart_s = time.monotonic() - ready0
            time.sleep(0.01)
        code = runtime.wait(60)
        stderr = runtime.stderr.read().decode()
    finally:
        if runtime.poll() is None:
            runtime.kill()
        server.kill()
        server.wait(30)
    raw = (out / "run.jsonl").read_bytes()
    lines = raw.split(b"\n")
    torn = lines[-1] != b""
    records = [json.loads(line) for line in lines[:-1]]
    ticks = [r for r in records if "event" not in r]
    tick_ids = [r["tick"] for r in ticks]
    late = np.array([r["timing"]["late_ms"] for r in ticks])
    comp = np.array([r["timing"]["compute_ms"] for r in ticks])
    whole = np.array([r["timing"]["last_tick_ms"] for r in ticks if r["timing"].get("last_tick_ms") is not None])
    refused = Counter(reason for r in ticks for reason in r["refused"].values())
    events = Counter(r["event"] for r in records if "event" in r)
    missed = ticks[-1]["timing"]["missed"] if ticks else 0
    # before the server is first stopped: the steady state at full speed, with no outage in it
    steady = [r for r in ticks if stopped_at is not None and r["t"] < stopped_at]
    steady_periods = int(round(steady[-1]["t"] - ticks[0]["t"])) + 1 if steady else 0
    steady_tick = np.array([r["timing"]["last_tick_ms"] for r in steady[1:]])
    good = [r for r in ticks if r["source"] == "auto" and not r["refused"]]
    err = np.array([np.abs(np.array(r["x"]) - np.array(r["x_ref"])) for r in good[len(good) // 2:]])
    return {
        "plant_seconds": plant_seconds, "speed": speed, "exit_status": code, "stderr_tail": stderr.strip()[-300:],
        "records": len(records), "tick_records": len(ticks), "torn_last_line": torn,
        "ticks_strictly_increasing": all(b > a for a, b in zip(tick_ids, tick_ids[1:])),
        "duplicated_ticks": len(tick_ids) - len(set(tick_ids)),
        "ticks_accounted": (tick_ids[-1] + 1 == len(ticks) + missed) if ticks else False,
        "last_t": ticks[-1]["t"] if ticks else None, "missed_deadlines": missed,
        "late_p50_ms": float(np.percentile(late, 50)), "late_p99_ms": float(np.percentile(late, 99)),
        "compute_p50_ms": float(np.percentile(comp, 50)), "compute_p99_ms": float(np.percentile(comp, 99)),
        "tick_p50_ms": float(np.percentile(whole, 50)), "tick_p99_ms": float(np.percentile(whole, 99)),
        "steady_periods": steady_periods, "steady_ticks": len(steady),
        "steady_missed_share": round(1.0 - len(steady) / steady_periods, 4) if steady_periods else None,
        "steady_tick_p50_ms": float(np.percentile(steady_tick, 50)) if steady_tick.size else None,
        "steady_tick_p99_ms": float(np.percentile(steady_tick, 99)) if steady_tick.size else None,
        "sources": dict(Counter(r["source"] for r in ticks)), "refused": dict(refused), "events": dict(events),
        "stopped_at_t": stopped_at, "restarted_at_t": restarted_at,
        "restart_took_wall_s": restart_s,
        "tracking_error_max_second_half": err.max(axis=0).tolist() if err.size else None,
        "wall_s": time.monotonic() - wall0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant-seconds", type=float, default=20000.0)
    ap.add_argument("--speed", type=float, default=200.0)
    ap.add_argument("--out", default="out/soak")
    args = ap.parse_args()
    print(json.dumps(soak(Path(args.out), args.plant_seconds, args.speed)))


if __name__ == "__main__":
    main()
