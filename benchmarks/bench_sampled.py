"""Benchmark the sampled-data loop at the plant's 1 s: the compiled loop against the per-step path,
A/B in one process, and ``montecarlo --rate 1s``.

Workload: the real TEDS experiment (5,251 samples at 1 s, from ``../shared/data/teds``; the embedded
synthetic experiment if that folder is missing), the deployable preset (``mrac_protected``) on the
paper's perturbed plant (mu = 1.5) with the GHX actuators (magnitude and rate limits) and the
supervisor; the continuous loop of the same controller (magnitude limits only) for scale. Then,
unless ``--montecarlo 0``, the Monte Carlo study at the ``1s`` rate over that many perturbed plants
(the paper's four coefficients, box +-50 %, three controllers per draw, the embedded synthetic
experiment as the CLI's default) on ``--workers`` local processes, with its progress bar on stderr.

Run ``python benchmarks/bench_sampled.py`` (``--montecarlo 10000`` for the issue's figure;
``--no-loop`` runs the Monte Carlo alone, ``--per-step-repeats 1`` shortens the slow per-step
path). Wall and process CPU times are both recorded: on a shared machine the CPU time is the
steadier figure. The last line printed is one JSON object; no time limit is asserted. For an A/B
of two source trees, run the script once per tree (``PYTHONPATH=<tree>/src``, each with its own
``NUMBA_CACHE_DIR``) back to back, with ``--no-results`` for the other tree.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from adaptive_ies.control.mrac import mrac_controller
from adaptive_ies.models.actuators import Actuators, ghx_actuators
from adaptive_ies.models.data import load_teds_csv, synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.simulation.simulate import simulate
from adaptive_ies.studies.deploy import PROTECTED_SUPERVISOR, protected_settings
from adaptive_ies.studies.montecarlo import MonteCarloSettings, box_uncertainty, run_montecarlo
from adaptive_ies.studies.study import ghx_case, load_preset

import _results

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds" / "experiment_ghx_formatted.csv"


def _best(fn, repeats):
    """Best wall and best process CPU time of ``repeats`` calls [s]."""
    wall, cpu = np.inf, np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return wall, cpu


def _loop_figures(args) -> dict:
    """One 5,251-sample run: the continuous loop, the per-step path and the compiled loop."""
    exp = load_teds_csv(DATA) if DATA.is_file() else synthetic_experiment()
    ref = exp.reference()
    preset = load_preset("tuned")
    sc = ghx_case("no_disturbance", 1.5, preset)
    plant = sc.plants["mrac_explicit_d"]
    dep = mrac_controller(plant, protected_settings(), tracker=sc.tracker, name="mrac_protected")
    act = ghx_actuators()
    limits = Actuators(act.lower, act.upper, names=act.names)
    kw = dict(actuators=act, supervisor=PROTECTED_SUPERVISOR)
    load_before = list(os.getloadavg())
    # first calls compile (or load numba's cache); both paths warmed before the A/B
    simulate(plant, dep, ref, actuators=limits)
    fast = simulate_sampled([plant], [dep], ref, engine="compiled", **kw)
    slow = simulate_sampled([plant], [dep], ref, engine="python", **kw)
    gap = max(float(np.max(np.abs(getattr(fast.runs[0], f) - getattr(slow.runs[0], f)))) for f in ("x", "u", "theta"))
    cont = _best(lambda: simulate(plant, dep, ref, actuators=limits), args.repeats)
    comp = _best(lambda: simulate_sampled([plant], [dep], ref, engine="compiled", **kw), args.repeats)
    step = _best(lambda: simulate_sampled([plant], [dep], ref, engine="python", **kw), args.per_step_repeats)
    comp_after = _best(lambda: simulate_sampled([plant], [dep], ref, engine="compiled", **kw), args.repeats)
    comp = (min(comp[0], comp_after[0]), min(comp[1], comp_after[1]))  # before and after the per-step runs
    figures = {
        "samples": int(ref.n_samples), "data": exp.label(),
        "continuous_ms": cont[0] * 1e3, "continuous_cpu_ms": cont[1] * 1e3,
        "sampled_per_step_ms": step[0] * 1e3, "sampled_per_step_cpu_ms": step[1] * 1e3,
        "sampled_compiled_ms": comp[0] * 1e3, "sampled_compiled_cpu_ms": comp[1] * 1e3,
        "speedup_wall": step[0] / comp[0], "speedup_cpu": step[1] / comp[1],
        "max_abs_difference_compiled_vs_per_step": gap, "load_before": load_before,
    }
    rows = [("deployable preset, continuous, limits", cont), ("sampled 1 s, actuators + supervisor, per-step path", step),
            ("sampled 1 s, actuators + supervisor, compiled loop", comp)]
    for label, (w, c) in rows:
        print(f"{label:<56s} {w * 1e3:9.2f} ms wall {c * 1e3:9.2f} ms CPU")
    print(f"speed-up {figures['speedup_wall']:.1f}x wall, {figures['speedup_cpu']:.1f}x CPU; "
          f"largest difference {gap:.3g}; load {load_before}")
    return figures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--montecarlo", type=int, default=0, help="perturbed plants of the 1s Monte Carlo (0: skip)")
    ap.add_argument("--workers", type=int, default=2, help="local processes of the Monte Carlo (default 2)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the compiled and continuous runs (default 5)")
    ap.add_argument("--per-step-repeats", type=int, default=2, help="repeats of the per-step path (default 2)")
    ap.add_argument("--no-loop", action="store_true", help="skip the single-run figures (the Monte Carlo alone)")
    _results.add_arguments(ap)
    args = ap.parse_args(argv)

    # a part not run this time keeps its figures from the last file (its keys listed as not remeasured)
    previous = args.results_dir / "sampled.json"
    figures: dict = json.loads(previous.read_text())["figures"] if previous.is_file() else {}
    measured = []
    if not args.no_loop:
        figures.update(_loop_figures(args))
        measured.append("loop")
    if args.montecarlo:
        measured.append("montecarlo")
        preset = load_preset("tuned")
        mc_ref = synthetic_experiment().reference()
        settings = MonteCarloSettings(samples=args.montecarlo, seed=0, preset=preset, rate="1s")
        # the workers' first chunk compiles (or loads numba's cache): a small study first, not timed
        run_montecarlo(mc_ref, box_uncertainty(ghx_model()), MonteCarloSettings(samples=4, seed=0, preset=preset,
                                                                               rate="1s", chunk_size=2),
                       workers=args.workers)
        load0 = list(os.getloadavg())
        t0 = time.perf_counter()
        res = run_montecarlo(mc_ref, box_uncertainty(ghx_model()), settings, workers=args.workers, progress=True)
        wall = time.perf_counter() - t0
        figures.update({"montecarlo_1s_samples": args.montecarlo, "montecarlo_1s_runs": 3 * args.montecarlo,
                        "montecarlo_1s_workers": args.workers, "montecarlo_1s_wall_s": wall,
                        "montecarlo_1s_ms_per_run": wall / (3 * args.montecarlo) * 1e3,
                        "montecarlo_1s_load_before": load0, "montecarlo_1s_load_after": list(os.getloadavg()),
                        "montecarlo_1s_divergent_fraction": res.diverged.mean(axis=0).tolist(),
                        "montecarlo_1s_wmae_p50": {k: v["wmae"]["p50"] for k, v in res.summary().items()},
                        "montecarlo_1s_summary": res.summary()})
        print(f"montecarlo --rate 1s, {args.montecarlo} plants x 3 controllers on {args.workers} processes: "
              f"{wall:.1f} s wall; load {load0} -> {figures['montecarlo_1s_load_after']}")
    figures["parts_measured_in_this_run"] = measured
    print(json.dumps(figures))
    _results.write("sampled", figures, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
