"""How long a restarted runtime takes to resume: process start to the first tick it logs; and how long
a standby runtime (``run --standby``) takes to take over a killed one.

Run: ``python benchmarks/bench_runtime_restart.py --rounds 6 [--src-b OTHER/src]``. The shipped pair of
``examples/live/`` (secure: Basic256Sha256 SignAndEncrypt, user and password) is copied into a
temporary folder with fresh certificates and free loopback ports; the plant server runs free at
speed 1 (a 1 s period). Each round starts ``adaptive-ies run`` (``python -m adaptive_ies``), waits
for its first tick record after the resume, and kills it with SIGKILL, so every round after the
first resumes from the checkpoint. With ``--src-b`` the rounds alternate between this tree's
``src`` (A) and another copy of the package (B, e.g. ``git archive`` of an older commit), on the
same machine at the same moment. From each round's log: ``start`` (the process start to the
``start`` event: the interpreter, the imports, the run file, the controllers' design and the
checkpoint), ``connected`` (the OPC UA connect and secure handshake), ``first_tick`` (the first tick
record, the resume time), and ``skipped`` (the periods the resumed run skipped to rejoin the plant's
clock, from its ``missed_deadline`` event). Then ``--failover`` rounds of this tree only: a runtime
and a standby beside it; the running one is killed with SIGKILL after a tick and ``failover`` is the
wall time from the kill to the standby's first tick record (the standby then runs on, and a new
standby is started beside it for the next round). The last line printed is one JSON object with the
medians per variant, also written to ``benchmarks/results/runtime_restart.json``
(``benchmarks/_results.py``).
"""

from __future__ import annotations

import argparse
import json
import os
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


def _round(folder: Path, src: Path, env: dict, timeout: float) -> dict:
    log = folder / "out" / "run.jsonl"
    t0 = time.time()  # records from before (a resume may cut some) are told apart by their wall time
    proc = subprocess.Popen([sys.executable, "-m", "adaptive_ies", "run", "run.toml", "--duration", "1e9"],
                            cwd=folder, env={**env, "PYTHONPATH": str(src)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    marks: dict[str, float] = {}
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and "first_tick" not in marks:
            for rec in (r for r in _records(log) if r["wall"] >= t0):
                key = rec.get("event", "first_tick") if rec.get("event") in ("start", "connected", None) else None
                if key is not None and key not in marks:
                    marks[key] = rec["wall"] - t0
                if rec.get("event") == "missed_deadline" and rec.get("reason") == "resumed":
                    marks["skipped"] = rec["skipped"]
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return marks


def _start(folder: Path, src: Path, env: dict, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "adaptive_ies", "run", "run.toml", "--duration", "1e9", *extra],
                            cwd=folder, env={**env, "PYTHONPATH": str(src)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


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
    ap.add_argument("--failover", type=int, default=6, help="standby take-over rounds (this tree only)")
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
    results: dict[str, list[dict]] = {k: [] for k in variants}
    try:
        time.sleep(3.0)
        for name, src in variants.items():  # warm-up: the first start of each (a fresh run, numba's cache filled)
            _round(folder, src, env, opts.timeout)
        for i in range(opts.rounds):
            order = list(variants) if i % 2 == 0 else list(variants)[::-1]
            for name in order:
                marks = _round(folder, variants[name], env, opts.timeout)
                results[name].append(marks)
                print(name, json.dumps({k: round(v, 3) for k, v in marks.items()}), flush=True)
        failover = _failover(folder, variants["A"], env, opts.failover, opts.timeout) if opts.failover else []
    finally:
        plant.send_signal(signal.SIGTERM)
        try:
            plant.wait(10)
        except subprocess.TimeoutExpired:
            plant.kill()
            plant.wait()
    summary = {}
    for name, rows in results.items():
        summary[name] = {k: round(statistics.median(r[k] for r in rows if k in r), 3)
                         for k in ("start", "connected", "first_tick", "skipped") if any(k in r for r in rows)}
        summary[name]["rounds"] = len(rows)
        summary[name]["missing_first_tick"] = sum("first_tick" not in r for r in rows)
    if failover:
        summary["A"]["failover"] = round(statistics.median(failover), 3)
        summary["A"]["failover_max"] = round(max(failover), 3)
        summary["A"]["failover_rounds"] = len(failover)
    ticks = [r["tick"] for r in _records(folder / "out" / "run.jsonl") if "event" not in r]
    summary["log"] = {"ticks": len(ticks), "duplicated": len(ticks) - len(set(ticks))}
    shutil.rmtree(folder, ignore_errors=True)
    if "B" in summary:
        summary[f"B ({opts.label_b})"] = summary.pop("B")
    print(json.dumps(summary))
    recorded = argparse.Namespace(**{**vars(opts), "src_b": None if opts.src_b is None else "given"})  # no paths
    _results.write("runtime_restart", summary, recorded)


if __name__ == "__main__":
    main()
