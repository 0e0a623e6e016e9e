"""How long a runtime killed with ``kill -9`` takes to come back: a cold restart (a new ``adaptive-ies run``
process) from the SIGKILL to its first tick; and a standby runtime (``run --standby``) taking over.

Run: ``python benchmarks/bench_runtime_restart.py --rounds 8 [--src-b OTHER/src --label-b main-SHA]``. The
shipped pair of ``examples/live/`` (secure: Basic256Sha256 SignAndEncrypt, user and password,
dashboard on) is copied into a temporary folder with fresh certificates and free loopback ports;
the plant server runs free at speed 1 (a 1 s period). Each variant first starts once (numba's cache
filled, the run's design memo written). Then the cold restarts: a runtime runs; at a random moment
of a period (seeded, ``--seed``) it is killed with SIGKILL and a new process is started at once,
alternating between this tree's ``src`` (A) and, with ``--src-b``, another copy of the package (B,
e.g. ``git archive main src``), so both are measured on the same machine at the same moment, each
resuming from the checkpoint and log the other left (``--kill-group``: the SIGKILL goes to the
runtime's process group, its transport process included, so no restart can attach to a surviving
transport). From each restart's log, in seconds from the
SIGKILL: ``first_tick`` (its first tick record: the time the plant holds the last command),
``start`` (its ``start`` event), ``connected``; ``skipped`` (the periods it skipped to rejoin the
plant's clock); and, where the tree logs them (``startup`` in the first ``connected`` event), the
phases in seconds from the process's own start: ``entered`` (interpreter and command line),
``imported`` (numpy, numba and the package), ``configured`` (the run file and the controllers'
designs), ``built`` (the compiled step loaded from numba's cache, the checkpoint), ``connected``
(the secure session open, the nodes resolved); and where the tree has the transport process
(``runtime/iohost.py``: asyncua and the session in a child started first, on the other core),
its own ``transport_imported`` (asyncua imported) and ``transport_opened`` (the session open),
which run meanwhile, or ``transport_attached`` where the restarted runtime attached to the transport
process its killed predecessor left waiting (``cpu_children`` is then 0: that process is not its child). ``startup_cpu`` (where logged): the CPU seconds the runtime's process
(``runtime``) and the transport process (``transport``) had used when the session was open, which
is about what the start takes on an idle machine whatever the load (on a loaded one, the wall
times are those shares stretched); and for every variant, read from ``/proc`` when the ``connected``
event appears, ``cpu`` (the runtime's process) and ``cpu_children`` (its children: the transport
process). Then ``--failover`` rounds of this
tree only: a runtime and a standby beside it; the running one is killed with SIGKILL after a tick
and ``failover`` is the wall time from the kill to the standby's first tick record. The last line
printed is one JSON object with the medians and maxima per variant, also written to
``benchmarks/results/runtime_restart.json`` (``benchmarks/_results.py``, with the load average).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
import _results  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _records(log: Path) -> list[dict]:
    if not log.exists():
        return []
    out = []
    for line in log.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def _cpu(pid: int) -> tuple[float, float] | None:
    """CPU seconds (user + system) used so far by process ``pid`` and by its children together (Linux)."""
    tick = os.sysconf("SC_CLK_TCK")

    def used(p: int) -> float:
        with open(f"/proc/{p}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / tick

    try:
        with open(f"/proc/{pid}/task/{pid}/children", encoding="ascii") as f:
            children = [int(c) for c in f.read().split()]
        return used(pid), sum(used(c) for c in children)
    except (OSError, ValueError, IndexError):
        return None


def _first_tick(log: Path, after: float, timeout: float, pid: int | None = None) -> dict:
    """The marks of the runtime started after wall time ``after``: seconds from ``after`` to its ``start`` and
    ``connected`` events and its first tick record, the periods it skipped, and its start's phases; with
    ``pid``, the CPU seconds that process (``cpu``) and its children (``cpu_children``: the transport
    process) had used when its ``connected`` event was seen (about what the start takes on an idle
    machine, whatever the load)."""
    marks: dict = {}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and "first_tick" not in marks:
        for rec in (r for r in _records(log) if r["wall"] >= after):
            key = rec.get("event", "first_tick") if rec.get("event") in ("start", "connected", None) else None
            if key is not None and key not in marks:
                marks[key] = rec["wall"] - after
                if key == "connected" and pid is not None and (cpu := _cpu(pid)) is not None:
                    marks["cpu"], marks["cpu_children"] = cpu
            if rec.get("event") == "connected" and "startup" in rec:
                marks.setdefault("startup", rec["startup"])
                if "startup_cpu" in rec:
                    marks.setdefault("startup_cpu", rec["startup_cpu"])
            if rec.get("event") == "missed_deadline" and rec.get("reason") == "resumed":
                marks.setdefault("skipped", rec["skipped"])
        time.sleep(0.01)
    return marks


def _kill(proc: subprocess.Popen, group: bool) -> None:
    """SIGKILL to the runtime, or with ``group`` to its whole process group (its transport process too)."""
    if group:
        os.killpg(proc.pid, signal.SIGKILL)
    else:
        proc.send_signal(signal.SIGKILL)
    proc.wait()


def _cold(folder: Path, variants: dict[str, Path], env: dict, rounds: int, timeout: float, seed: int,
          group: bool = False) -> dict:
    """Cold restarts: the running runtime is killed with SIGKILL at a random moment of a period, and a new
    process (the next variant, alternating) is started at once; each round's figures are from the kill.
    With ``group`` the kill takes the runtime's process group, so no transport process survives it."""
    log = folder / "out" / "run.jsonl"
    rng = random.Random(seed)
    results: dict[str, list[dict]] = {k: [] for k in variants}
    names = list(variants)
    started = time.time()
    active = _start(folder, variants[names[-1]], env)
    try:
        if "first_tick" not in _first_tick(log, started, timeout):
            raise RuntimeError("the first runtime never ticked")
        for i in range(rounds):
            for name in (names if i % 2 == 0 else names[::-1]):
                time.sleep(rng.uniform(0.0, 1.0))  # a random moment of the 1 s period
                killed = time.time()
                _kill(active, group)
                active = _start(folder, variants[name], env)
                marks = _first_tick(log, killed, timeout, active.pid)
                results[name].append(marks)
                print(name, json.dumps(marks), flush=True)
                if "first_tick" not in marks:
                    raise RuntimeError(f"variant {name} never ticked after a restart")
    finally:
        _kill(active, group)
    return results


def _summary(rows: list[dict]) -> dict:
    """Median and max of each mark over the rounds (the start's phases: their medians)."""
    out: dict = {"rounds": len(rows), "missing_first_tick": sum("first_tick" not in r for r in rows)}
    for key in ("first_tick", "start", "connected", "skipped", "cpu", "cpu_children"):
        values = [r[key] for r in rows if key in r]
        if values:
            out[key] = round(statistics.median(values), 3)
            out[f"{key}_max"] = round(max(values), 3)
    for key in ("startup", "startup_cpu"):
        phases = [r[key] for r in rows if key in r]
        if phases:
            out[key] = {k: round(statistics.median(p[k] for p in phases if k in p), 3)
                        for k in phases[0] if all(k in p for p in phases)}
    return out


def _start(folder: Path, src: Path, env: dict, *extra: str) -> subprocess.Popen:
    # a session of its own: --kill-group's SIGKILL reaches the runtime and its transport child, nothing else
    return subprocess.Popen([sys.executable, "-m", "adaptive_ies", "run", "run.toml", "--duration", "1e9", *extra],
                            cwd=folder, env={**env, "PYTHONPATH": str(src)}, stdout=subprocess.DEVNULL,
                            start_new_session=True,
                            stderr=subprocess.PIPE if extra else subprocess.DEVNULL, text=True)


def _failover(folder: Path, src: Path, env: dict, rounds: int, timeout: float) -> list[float]:
    """Seconds from the SIGKILL of the running runtime to its standby's first tick, per round."""
    log = folder / "out" / "run.jsonl"
    active = _start(folder, src, env)
    out = []
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not any("event" not in r for r in _records(log)[-3:]):
            time.sleep(0.02)
        for _ in range(rounds):
            standby = _start(folder, src, env, "--standby")
            while "standby" not in standby.stderr.readline():  # connected and waiting
                if standby.poll() is not None:
                    raise RuntimeError("the standby ended before it was ready")
            time.sleep(1.5)  # a tick or two of the running one
            killed = time.time()
            active.send_signal(signal.SIGKILL)
            active.wait()
            deadline = time.monotonic() + timeout
            first = None
            while time.monotonic() < deadline and first is None:
                first = next((r for r in _records(log) if "event" not in r and r["wall"] >= killed), None)
                time.sleep(0.005)
            if first is not None:
                out.append(first["wall"] - killed)
                print("failover", round(out[-1], 3), flush=True)
            active = standby
    finally:
        active.send_signal(signal.SIGKILL)
        active.wait()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6, help="rounds per variant (after one warm-up each)")
    ap.add_argument("--src-b", type=Path, default=None, help="another copy of the package's src folder (B)")
    ap.add_argument("--label-b", default="B", help="what B is, for the figures (e.g. its commit)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds a round may take")
    ap.add_argument("--warmup", type=float, default=600.0,
                    help="seconds the first start of each variant may take (numba compiles a new tree's step)")
    ap.add_argument("--seed", type=int, default=23, help="seed of the moments the runtimes are killed at")
    ap.add_argument("--failover", type=int, default=6, help="standby take-over rounds (this tree only)")
    ap.add_argument("--kill-group", action="store_true",
                    help="kill the runtime's whole process group (its transport process too), so that every "
                         "restart starts its own transport; results in runtime_restart_group.json")
    _results.add_arguments(ap)
    opts = ap.parse_args()
    variants = {"A": ROOT / "src"}
    if opts.src_b is not None:
        variants["B"] = opts.src_b.resolve()
    folder = Path(tempfile.mkdtemp(prefix="aies-restart-"))
    plant_port, dash_port = _free_port(), _free_port()
    for name in ("plant.toml", "run.toml"):
        text = (ROOT / "examples" / "live" / name).read_text(encoding="utf-8")
        text = text.replace("127.0.0.1:48400", f"127.0.0.1:{plant_port}").replace("127.0.0.1:8765",
                                                                                   f"127.0.0.1:{dash_port}")
        (folder / name).write_text(text, encoding="utf-8")
    env = {**os.environ, "ADAPTIVE_IES_PLANT_PASSWORD": "bench-password", "ADAPTIVE_IES_DASHBOARD_TOKEN": "bench"}
    subprocess.run([sys.executable, "-m", "adaptive_ies", "certs", "--out", "certs"], cwd=folder, env=env, check=True,
                   stdout=subprocess.DEVNULL)
    plant = subprocess.Popen([sys.executable, "-m", "adaptive_ies", "plant", "serve", "plant.toml"], cwd=folder, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    load_start = list(os.getloadavg())
    try:
        time.sleep(3.0)
        for src in variants.values():  # warm-up: a first start of each (numba's cache filled, the design memo written)
            began = time.time()
            proc = _start(folder, src, env)
            try:
                if "first_tick" not in _first_tick(folder / "out" / "run.jsonl", began, opts.warmup):
                    raise RuntimeError(f"the warm-up of {src} never ticked")
            finally:
                _kill(proc, opts.kill_group)
        results = _cold(folder, variants, env, opts.rounds, opts.timeout, opts.seed, opts.kill_group)
        failover = _failover(folder, variants["A"], env, opts.failover, opts.timeout) if opts.failover else []
    finally:
        plant.send_signal(signal.SIGTERM)
        try:
            plant.wait(10)
        except subprocess.TimeoutExpired:
            plant.kill()
            plant.wait()
    summary = {name: _summary(rows) for name, rows in results.items()}
    if failover:
        summary["A"]["failover"] = round(statistics.median(failover), 3)
        summary["A"]["failover_max"] = round(max(failover), 3)
        summary["A"]["failover_rounds"] = len(failover)
    ticks = [r["tick"] for r in _records(folder / "out" / "run.jsonl") if "event" not in r]
    summary["log"] = {"ticks": len(ticks), "duplicated": len(ticks) - len(set(ticks))}
    summary["load_average_at_start"] = [round(v, 2) for v in load_start]  # the end's is in "machine"
    shutil.rmtree(folder, ignore_errors=True)
    if "B" in summary:
        summary[f"B ({opts.label_b})"] = summary.pop("B")
    print(json.dumps(summary))
    recorded = argparse.Namespace(**{**vars(opts), "src_b": None if opts.src_b is None else "given"})  # no paths
    _results.write("runtime_restart_group" if opts.kill_group else "runtime_restart", summary, recorded)


if __name__ == "__main__":
    main()
