"""The soak's tick cost and missed deadlines, A/B: this tree against another copy of the package.

Run: ``python benchmarks/bench_runtime_soak.py --plant-seconds 20000 --speed 200 --src-b OLD/src
--label-b COMMIT``. Each variant runs the soak of ``benchmarks/soak_runtime.py`` (plant server and
runtime as two processes over OPC UA on loopback, faults injected, the server stopped for ten periods
and killed and restarted mid-run) with ``PYTHONPATH`` pointing at its ``src``, one after the other on
the same machine. Figures per variant: the share of periods missed (skipped because the previous
tick ran past its deadline), the whole tick's p50/p99 (read, both controller steps, the log record
made durable, the checkpoint, the command write), the lateness p50/p99, and the soak's checks
(exit status, torn or duplicated records, every tick accounted for). The last line printed is one
JSON object, also written to ``benchmarks/results/runtime_soak.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _results  # noqa: E402
import soak_runtime  # noqa: E402

KEYS = ("exit_status", "tick_records", "missed_deadlines", "torn_last_line", "duplicated_ticks", "ticks_accounted",
        "late_p50_ms", "late_p99_ms", "compute_p50_ms", "compute_p99_ms", "tick_p50_ms", "tick_p99_ms", "wall_s",
        "restart_took_wall_s")


def _variant(src: Path, plant_seconds: float, speed: float) -> dict:
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(src)
    try:
        with tempfile.TemporaryDirectory(prefix="aies-soak-") as folder:
            res = soak_runtime.soak(Path(folder), plant_seconds, speed)
            log_mb = (Path(folder) / "run.jsonl").stat().st_size / 1e6
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old
    out = {k: res[k] for k in KEYS}
    periods = res["tick_records"] + res["missed_deadlines"]
    out["missed_share"] = round(res["missed_deadlines"] / periods, 4) if periods else None
    out["log_mb"] = round(log_mb, 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant-seconds", type=float, default=20000.0)
    ap.add_argument("--speed", type=float, default=200.0)
    ap.add_argument("--src-b", type=Path, default=None, help="another copy of the package's src folder (B)")
    ap.add_argument("--label-b", default="B", help="what B is, for the figures (e.g. its commit)")
    _results.add_arguments(ap)
    opts = ap.parse_args()
    variants = {"A": HERE.parent / "src"}
    if opts.src_b is not None:
        variants[f"B ({opts.label_b})"] = opts.src_b.resolve()
    summary = {}
    for name, src in variants.items():
        summary[name] = _variant(src, opts.plant_seconds, opts.speed)
        print(name, json.dumps(summary[name]), flush=True)
    print(json.dumps(summary))
    recorded = argparse.Namespace(**{**vars(opts), "src_b": None if opts.src_b is None else "given"})  # no paths
    _results.write("runtime_soak", summary, recorded)


if __name__ == "__main__":
    main()
