"""The one-step-ahead law's compiled step on the real TEDS data, optionally A/B against another tree (issue 22).

Run from the repository root::

    python benchmarks/bench_one_step_step.py [--mus 1.0,1.5,2.0] [--rows osa_nominal,osa_adaptive,osa_rejecting]
        [--samples 500] [--rounds 4] [--repeats 15] [--baseline OTHER_TREE]

For each case (without and with the matched disturbance) and mu it runs ``osa_nominal``,
``osa_adaptive`` and ``osa_rejecting`` (``--rows``; the deploy study's designs,
:func:`~adaptive_ies.studies.deploy.one_step_design`) in closed loop on the ``feasible`` reference at
1 s, once, in this tree, and saves the runs. Each tree then replays those same runs in its own fresh
process: ``repeats`` times :meth:`~adaptive_ies.control.one_step.OneStepController.compiled_step_seconds`
(the deploy study's figure: the run's first ``samples`` samples through the compiled step, one
replay each here), a fresh controller each time. With ``--baseline`` the trees run alternately, back
to back, for ``rounds`` rounds (this tree first in even rounds, the baseline first in odd ones), so a
change in the machine's load touches both alike. Printed and written
(``benchmarks/results/one_step_step.json``): per tree, row, case and mu the median over every replay
[us per sample], the least, the spread (25th to 75th percentile), each round's median and the
deploy study's own figure (the least of three replays); with a baseline, the ratio of the medians
per round (this tree over the baseline: below 1 is faster), and whether every tree stepped the same
law: the commands of the whole closed loop replayed through :meth:`step`, the final estimate and
covariance, compared bit for bit (their SHA-256). The load average is recorded
before and after each process.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

import _results

DATA = _results.EXPERIMENT
HERE = Path(__file__).resolve()
TREE = HERE.parents[1]
#: The rows timed by default (the deploy study's one-step rows).
ROWS = "osa_nominal,osa_adaptive,osa_rejecting"


def _controller(row: str, case: str, mu: float, span: np.ndarray, u0: np.ndarray):
    from adaptive_ies.control.one_step import OneStepController
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.studies.deploy import THETA_LR, one_step_design
    from adaptive_ies.studies.study import ghx_case

    c = ghx_case(case, mu, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
    return c, OneStepController(c.nominal, ghx_actuators(), one_step_design(row), span=span, u0=u0)


def _record(path: Path, mus: list[float], rows: list[str]) -> list[str]:
    """Run every row's closed loop in this tree and save the runs (the data every tree replays)."""
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.models.data import load_teds_csv
    from adaptive_ies.online.sampled import simulate_sampled
    from adaptive_ies.studies.deploy import CASES
    from adaptive_ies.studies.references import feasible_reference
    from adaptive_ies.studies.reproduce import study_reference
    from adaptive_ies.studies.study import ghx_case

    act = ghx_actuators()
    ref = feasible_reference(study_reference(load_teds_csv(DATA), None), ghx_case().nominal, act)
    span = np.ptp(ref.x_ref, axis=0)
    u0 = act.clip(ref.u_ref[0])
    arrays = {"t": ref.t, "x_ref": ref.x_ref, "span": span, "u0": u0, "mus": np.array(mus)}
    keys = []
    for row in rows:
        for case in CASES:
            for mu in mus:
                c, ctl = _controller(row, case, mu, span, u0)
                run = simulate_sampled([c.plants["lqr_perturbed"]], [ctl], ref, actuators=act).runs[0]
                key = f"{row}|{case}|{mu:g}"
                arrays[key + "|x"], arrays[key + "|u"] = run.x, run.u
                arrays[key + "|proj"] = np.array([ctl.projections])
                keys.append(key)
    np.savez(path, keys=np.array(keys), **arrays)
    return keys


def _worker(path: Path, samples: int, repeats: int) -> dict:
    """In a fresh process of one tree: time the replays of every saved run, and digest the law it steps."""
    import adaptive_ies

    d = np.load(path)
    t, xr, span, u0 = d["t"], d["x_ref"], d["span"], d["u0"]
    out = {"package": str(Path(adaptive_ies.__file__).resolve().parents[2]), "load_before": list(os.getloadavg()),
           "runs": {}}
    for key in d["keys"]:
        row, case, mu = str(key).split("|")
        x, u = d[f"{key}|x"], d[f"{key}|u"]
        times = []
        for _ in range(repeats):
            ctl = _controller(row, case, float(mu), span, u0)[1]
            times.append(ctl.compiled_step_seconds(t, x, xr, u, repeats=1, samples=samples))
        ctl = _controller(row, case, float(mu), span, u0)[1]
        deploy = ctl.compiled_step_seconds(t, x, xr, u, repeats=3, samples=samples)  # the study's own figure
        # the law it steps: the whole run's commands through step(), then the estimate and covariance
        ctl = _controller(row, case, float(mu), span, u0)[1]
        h = hashlib.sha256()
        for k in range(t.size):
            h.update(ctl.step(float(t[k]), x[k], xr[k:k + ctl.N + 1], u_applied=u[k - 1] if k else None).tobytes())
        h.update(np.ascontiguousarray(ctl.theta_).tobytes())
        h.update(np.ascontiguousarray(ctl.P).tobytes())
        out["runs"][str(key)] = {"us": [1e6 * v for v in times], "deploy_us": 1e6 * deploy, "digest": h.hexdigest(),
                                 "projections": ctl.projections}
    out["load_after"] = list(os.getloadavg())
    return out


def _spawn(tree: Path, path: Path, samples: int, repeats: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree / "src") + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    # each tree its own numba cache, outside the trees (the baseline's checkout is not written to)
    tag = hashlib.sha256(str(tree.resolve()).encode()).hexdigest()[:10]
    env["NUMBA_CACHE_DIR"] = str(Path(tempfile.gettempdir()) / f"bench-one-step-numba-{tag}")
    cmd = [sys.executable, str(HERE), "--worker", str(path), "--samples", str(samples), "--repeats", str(repeats)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise SystemExit(f"worker in {tree} failed:\n{res.stderr}")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if Path(out["package"]) != tree.resolve():
        raise SystemExit(f"the worker for {tree} imported the package from {out['package']}")
    return out


def _stats(values: list[float]) -> dict:
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "min": float(v.min()), "p25": float(np.percentile(v, 25)),
            "p75": float(np.percentile(v, 75)), "count": int(v.size)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mus", default="1.0,1.5,2.0", help="comma-separated multipliers")
    p.add_argument("--rows", default=ROWS, help="comma-separated one-step rows of the deploy study")
    p.add_argument("--samples", type=int, default=500, help="samples per replay (the deploy study's: 500)")
    p.add_argument("--rounds", type=int, default=4, help="rounds of one process per tree")
    p.add_argument("--repeats", type=int, default=15, help="replays per run in each process")
    p.add_argument("--baseline", type=Path, default=None, help="another checkout (its src/ is imported) to A/B against")
    p.add_argument("--baseline-label", default=None,
                   help="what the results file calls the baseline (default: its folder's name; no path is written)")
    p.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    _results.add_arguments(p)
    args = p.parse_args()
    if args.worker is not None:
        print(json.dumps(_worker(args.worker, args.samples, args.repeats)))
        return 0
    if _results.experiment_missing(DATA):
        return 2
    if args.baseline is not None and not (args.baseline / "src" / "adaptive_ies").is_dir():
        print(f"--baseline {args.baseline}: no src/adaptive_ies there", file=sys.stderr)
        return 2
    mus = _results.floats(args.mus)
    from adaptive_ies.studies.deploy import ONE_STEP_ROWS

    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    if not rows or any(r not in ONE_STEP_ROWS for r in rows):
        print(f"--rows {args.rows}: give some of {', '.join(ONE_STEP_ROWS)}", file=sys.stderr)
        return 2
    trees = {"this": TREE} if args.baseline is None else {"this": TREE, "baseline": args.baseline.resolve()}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "runs.npz"
        keys = _record(path, mus, rows)
        done: dict[str, list[dict]] = {name: [] for name in trees}
        for k in range(max(args.rounds, 1)):
            order = list(trees) if k % 2 == 0 else list(reversed(trees))
            for name in order:
                res = _spawn(trees[name], path, args.samples, args.repeats)
                done[name].append(res)
                print(f"round {k} {name:8s} load {res['load_before'][0]:.2f} -> {res['load_after'][0]:.2f}",
                      file=sys.stderr)
    figures: dict = {"rows": rows, "samples": args.samples, "rounds": args.rounds, "repeats": args.repeats,
                     "multipliers": mus, "data": DATA.name, "unit": "us per sample", "trees": {}, "ratio": {},
                     "same_law": {}}
    for name, results in done.items():
        figures["trees"][name] = {
            "load": [[r["load_before"][0], r["load_after"][0]] for r in results],
            "runs": {key: {**_stats([v for r in results for v in r["runs"][key]["us"]]),
                           "round_medians": [float(np.median(r["runs"][key]["us"])) for r in results],
                           "deploy_us": [r["runs"][key]["deploy_us"] for r in results],
                           "projections": results[0]["runs"][key]["projections"],
                           "digest": results[0]["runs"][key]["digest"]}
                     for key in keys}}
    for key in keys:
        a = figures["trees"]["this"]["runs"][key]
        line = (f"{key:42s} this {a['median']:.3f} (min {a['min']:.3f}, {a['p25']:.3f}-{a['p75']:.3f}) "
                f"proj {a['projections']}")
        if "baseline" in trees:
            b = figures["trees"]["baseline"]["runs"][key]
            ratios = [x / y for x, y in zip(a["round_medians"], b["round_medians"])]
            figures["ratio"][key] = {"median": float(np.median(ratios)), "min": float(min(ratios)),
                                     "max": float(max(ratios)), "rounds": ratios}
            # the same law: every round's digest in both trees equal
            digests = {r["runs"][key]["digest"] for rs in done.values() for r in rs}
            figures["same_law"][key] = len(digests) == 1
            line += (f" | baseline {b['median']:.3f} (min {b['min']:.3f}, {b['p25']:.3f}-{b['p75']:.3f}) | ratio "
                     f"{np.median(ratios):.3f} [{min(ratios):.3f}, {max(ratios):.3f}] same law "
                     f"{figures['same_law'][key]}")
        print(line)
    if args.baseline is not None:  # the results name no machine path
        figures["baseline"] = args.baseline_label or args.baseline.resolve().name
        args.baseline = figures["baseline"]
    _results.write("one_step_step", figures, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
