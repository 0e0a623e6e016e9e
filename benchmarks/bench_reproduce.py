"""Time ``adaptive-ies reproduce`` on the real TEDS experiment (target: at most 60 s on 2 cores).

Run from the repository root::

    python benchmarks/bench_reproduce.py [--preset tuned] [--sweep-batches 1]

Prints wall-clock and process CPU seconds of the whole command (data loading, the 8 main runs,
the sweep, tables, figures and report), and writes them to ``benchmarks/results/reproduce.json``
with the machine and the date. Timings depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _results

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds" / "experiment_ghx_formatted.csv"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tuned")
    p.add_argument("--sweep-batches", default="1")
    _results.add_arguments(p)
    args = p.parse_args()
    if _results.experiment_missing(DATA):
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "adaptive_ies", "reproduce", "--data", str(DATA), "--preset", args.preset,
               "--sweep-batches", args.sweep_batches, "--out", str(Path(tmp) / "out"), "--quiet"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"reproduce --preset {args.preset} --sweep-batches {args.sweep_batches}: wall {wall:.1f} s, "
          f"CPU {ru.ru_utime + ru.ru_stime:.1f} s")
    _results.write("reproduce", {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "data": DATA.name}, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
