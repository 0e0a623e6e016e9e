"""Time ``adaptive-ies deploy`` on the real TEDS experiment (target: at most 120 s, issue 11).

Run from the repository root::

    python benchmarks/bench_deploy.py [--repeat 2] [--jobs 2,1]

Prints wall-clock and process CPU seconds of each whole command (data loading, every run, the
sweep, the tuning grid, figures and report), and writes them to ``benchmarks/results/deploy.json``
with the machine and the date. Timings depend on the machine and on what else runs
on it: compare only runs made back to back.
"""

from __future__ import annotations

import argparse
import os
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
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--jobs", default="2,1", help="comma-separated --jobs values, alternated within each repeat "
                                                 "(default 2,1: the worker process against one process, A/B)")
    _results.add_arguments(p)
    args = p.parse_args()
    if _results.experiment_missing(DATA):
        return 2
    cpu0 = 0.0
    runs = []
    jobs = [int(j) for j in args.jobs.split(",") if j.strip()]
    for k in range(args.repeat):
        for j in jobs:
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [sys.executable, "-m", "adaptive_ies", "deploy", "--data", str(DATA), "--out",
                       str(Path(tmp) / "out"), "--jobs", str(j)]
                load = os.getloadavg()[0]
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True)
                wall = time.perf_counter() - t0
            ru = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = ru.ru_utime + ru.ru_stime
            print(f"deploy --jobs {j} (repeat {k + 1}): wall {wall:.1f} s, CPU {cpu - cpu0:.1f} s, load {load:.1f}")
            runs.append({"jobs": j, "wall_s": wall, "cpu_s": cpu - cpu0, "load_1min_before": load})
            cpu0 = cpu
    _results.write("deploy", {"runs": runs, "data": DATA.name}, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
