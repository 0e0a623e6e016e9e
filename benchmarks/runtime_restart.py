"""How long a restarted runtime takes to resume: process start to the first tick it logs.

Run: ``python benchmarks/runtime_restart.py --rounds 6 [--src-b OTHER/src]``. The shipped pair of
``examples/live/`` (secure: Basic256Sha256 SignAndEncrypt, user and password) is copied into a
temporary folder with fresh certificates and free loopback ports; the plant server runs free at
speed 1 (a 1 s period). Each round starts ``adaptive-ies run`` (``python -m adaptive_ies``), waits
for its first tick record after the resume, and kills it with SIGKILL, so every round after the
first resumes from the checkpoint. With ``--src-b`` the rounds alternate between this tree's
``src`` (A) and another copy of the package (B, e.g. ``git archive`` of an older commit), on the
same machine at the same moment. From each round's log: ``start`` (the process start to the
``start`` event: the interpreter, the imports, the run file, the controllers' design and the
checkpoint), ``connected`` (the OPC UA connect and secure handshake), ``first_tick`` (the first tick
record, the resume time). The last line printed is one JSON object with the medians per variant,
also written to ``benchmarks/results/runtime_restart.json`` (``benchmarks/_results.py``).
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
    seen = len(_records(log))
    t0 = time.time()
    proc = subprocess.Popen([sys.executable, "-m", "adaptive_ies", "run", "run.toml", "--duration", "1e9"],
                            cwd=folder, env={**env, "PYTHONPATH": str(src)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    marks: dict[str, float] = {}
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and "first_tick" not in marks:
            for rec in _records(log)[seen:]:
                key = rec.get("event", "first_tick") if rec.get("event") in ("start", "connected", None) else None
                if key is not None and key not in marks:
                    marks[key] = rec["wall"] - t0
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return marks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6, help="rounds per variant (after one warm-up each)")
    ap.add_argument("--src-b", type=Path, default=None, help="another copy of the package's src folder (B)")
    ap.add_argument("--label-b", default="B", help="what B is, for the figures (e.g. its commit)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds a round may take")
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
                         for k in ("start", "connected", "first_tick") if any(k in r for r in rows)}
        summary[name]["rounds"] = len(rows)
        summary[name]["missing_first_tick"] = sum("first_tick" not in r for r in rows)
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
