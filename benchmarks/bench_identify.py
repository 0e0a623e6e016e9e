"""Benchmark: identification on the 80 shared TEDS runs (speed, cross-validated accuracy, calibration).

Run from the repository root::

    python benchmarks/bench_identify.py [--models 1000] [--runs 80] [--repeat 3] [--folds 5] [--quick]

Reads the shared runs in place from ``../shared/data/teds``. Measures

1. the ensemble's speed: ``--models`` MvG-SINDyC models with the exogenous inputs on ``--runs``
   runs (target: 1,000 models on 80 runs in at most 60 s), and the output-error refinement of the
   mean (only the mean is refined, not the members);
2. whole-run ``--folds``-fold cross-validation inside the runs: per-run open-loop MAE (from the
   true initial state, inputs held over each sample) of the SINDyC mean and of the refined model,
   and the coverage of the calibrated 95 % band (inflation chosen on the other folds);
3. the model fitted on all runs, on the real experiment (MAE and band coverage), against the
   paper's matrices and against identification from the real experiment alone (Savitzky–Golay
   smoothing, as the paper did);
4. with ``--bilinear``, the same cross-validation folds for the flow x temperature model of
   :mod:`adaptive_ies.models.bilinear` (each fold's refined affine model refined further with the
   bilinear terms); ``--bilinear-only`` runs just that part.

Prints a table and, as its last line, a JSON object with the figures (``--json FILE`` also writes it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from adaptive_ies.models.calibration import cross_validate
from adaptive_ies.models.coefficients import CoefficientGaussian, model_to_vector
from adaptive_ies.models.data import load_teds_csv
from adaptive_ies.models.identification import fit_ensemble, fit_sindyc, validate
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.output_error import OutputErrorOptions, refine_output_error

import _results

TEDS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds"
RUNS = TEDS / "simulated_runs"
EXOGENOUS = ("T_pump_in", "T_heater_out")


def _fmt(v: np.ndarray) -> str:
    return f"{v[0]:.4f} kg/s, {v[1]:.2f} kW"


def _bilinear_cv(runs: list, args: argparse.Namespace) -> dict:
    """The folds of :func:`cross_validate` (same seed, same permutation), with the bilinear model."""
    from adaptive_ies.models.bilinear import refine_bilinear, simulate_bilinear

    gen = np.random.default_rng(args.seed)
    groups = np.array_split(gen.permutation(len(runs)), args.folds)
    refine = OutputErrorOptions(start="measured")
    per_run, per_run_affine, seconds = {}, {}, []
    for held in groups:
        train = [runs[i] for i in range(len(runs)) if i not in set(held.tolist())]
        test = [runs[i] for i in held]
        ens = fit_ensemble(train, args.cv_models, gen, exogenous=EXOGENOUS)
        affine = refine_output_error(ens.mean_model(), train, options=refine)
        t0 = time.perf_counter()
        fit = refine_bilinear(affine.model, train, options=refine)
        seconds.append(time.perf_counter() - t0)
        xs = simulate_bilinear(fit.model, test)
        xa = validate(affine.model, test, start="measured")
        for j, i in enumerate(held):
            per_run[int(i)] = np.abs(xs[j] - test[j].x).mean(axis=0)
            per_run_affine[int(i)] = xa.cases[j].mae
    maes = np.array([per_run[i] for i in range(len(runs))])
    return {"mean_mae": maes.mean(axis=0).tolist(), "median_mae": np.median(maes, axis=0).tolist(),
            "max_mae": maes.max(axis=0).tolist(),
            "mean_mae_affine_same_folds": np.mean([per_run_affine[i] for i in range(len(runs))], axis=0).tolist(),
            "refine_seconds": [round(t, 1) for t in seconds],
            "runs": {runs[i].label(): per_run[i].tolist() for i in range(len(runs))}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=int, default=1000)
    ap.add_argument("--runs", type=int, default=80)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--cv-models", type=int, default=200)
    ap.add_argument("--band-samples", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="speed only (no cross-validation, no experiment)")
    ap.add_argument("--bilinear", action="store_true", help="also cross-validate the bilinear model")
    ap.add_argument("--bilinear-only", action="store_true", help="only cross-validate the bilinear model")
    ap.add_argument("--json", metavar="FILE", help="also write the JSON figures here")
    _results.add_arguments(ap)
    args = ap.parse_args()
    if not RUNS.is_dir():
        print(f"TEDS runs not found at {RUNS} (see shared/data/teds/README.md)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    runs = [load_teds_csv(RUNS / f"ghx_run{i}.csv", exogenous=EXOGENOUS) for i in range(args.runs)]
    load_s = time.perf_counter() - t0
    if args.bilinear_only:
        out = {"benchmark": "identify_bilinear", "bilinear": _bilinear_cv(runs, args),
               "load_average": list(os.getloadavg())}
        print(json.dumps(out))
        if args.json:
            Path(args.json).write_text(json.dumps(out) + "\n")
        _results.write("identify_bilinear", out, args)
        return 0
    times = []
    for r in range(args.repeat):
        t0 = time.perf_counter()
        ens = fit_ensemble(runs, args.models, np.random.default_rng(args.seed + r), exogenous=EXOGENOUS)
        times.append(time.perf_counter() - t0)
    refine = OutputErrorOptions(start="measured")
    fit = refine_output_error(ens.mean_model(), runs, options=refine)
    out: dict = {
        "benchmark": "identify", "n_models": ens.n_models, "n_runs": len(runs), "n_samples": runs[0].n_samples,
        "exogenous": list(EXOGENOUS), "ensemble_seconds": [round(t, 3) for t in times],
        "ensemble_seconds_best": round(min(times), 3), "target_seconds": 60, "within_target": min(times) <= 60,
        "refine_seconds": round(fit.seconds, 3), "refine_nfev": fit.nfev, "members_refined": False,
        "load_seconds": round(load_s, 3), "cpu_count": os.cpu_count(), "python": platform.python_version(),
        "load_average": list(os.getloadavg()),
    }
    rows = [
        ("runs x samples", f"{len(runs)} x {runs[0].n_samples}"),
        (f"ensemble of {ens.n_models} [s]", ", ".join(f"{t:.2f}" for t in times)),
        ("refinement of the mean [s]", f"{fit.seconds:.2f} ({fit.nfev} evaluations)"),
    ]
    if not args.quick:
        t0 = time.perf_counter()
        cv = cross_validate(runs, args.seed, folds=args.folds, n_models=args.cv_models, exogenous=EXOGENOUS,
                            refine=refine, band_samples=args.band_samples)
        cv_s = time.perf_counter() - t0
        maes = np.array([r.mae for r in cv.runs])
        out["cross_validation"] = dict(cv.to_dict(), seconds=round(cv_s, 1),
                                       mae_percentiles={"p50": np.percentile(maes, 50, axis=0).tolist(),
                                                        "p90": np.percentile(maes, 90, axis=0).tolist(),
                                                        "max": maes.max(axis=0).tolist()})
        rows += [
            (f"CV MAE, SINDyC mean ({args.folds} folds)", _fmt(cv.mean_mae_sindyc)),
            ("CV MAE, refined (mean over runs)", _fmt(cv.mean_mae)),
            ("CV MAE, refined (median, max)", f"{_fmt(np.median(maes, axis=0))}; {_fmt(maes.max(axis=0))}"),
            ("CV 95 % band coverage", f"{cv.mean_coverage:.1%} (inflation {cv.inflation:.3g})"),
            ("cross-validation [s]", f"{cv_s:.1f}"),
        ]
        exp = load_teds_csv(TEDS / "experiment_ghx_formatted.csv", exogenous=EXOGENOUS)
        g = CoefficientGaussian(ens.gaussian.names, model_to_vector(fit.model), cv.inflation**2 * ens.gaussian.covariance)
        v = validate(fit.model, exp, reference=ghx_model(), gaussian=g, n_samples=args.band_samples, rng=1)
        c = v.cases[0]
        alone = fit_sindyc(exp, exogenous=EXOGENOUS).model
        alone_plain = fit_sindyc(exp).model
        va = validate(alone, exp).cases[0]
        vp = validate(alone_plain, exp).cases[0]
        on_runs = validate(alone, runs[:20], start="measured")
        out["experiment"] = {
            "mae_refined_80_runs": c.mae.tolist(), "mae_paper": c.mae_reference.tolist(),
            "band_coverage": float(c.coverage.mean()), "band_coverage_per_state": c.coverage.tolist(),
            "mae_fitted_on_experiment_alone_with_w": va.mae.tolist(),
            "mae_fitted_on_experiment_alone_without_w": vp.mae.tolist(),
            "experiment_alone_model_on_runs_0_19": np.mean([k.mae for k in on_runs.cases], axis=0).tolist(),
        }
        rows += [
            ("experiment: refined model (80 runs)", _fmt(c.mae)),
            ("experiment: paper's matrices", _fmt(c.mae_reference)),
            ("experiment: band coverage", f"{c.coverage.mean():.1%}"),
            ("experiment alone (SG, with w)", _fmt(va.mae)),
            ("experiment alone (SG, no w)", _fmt(vp.mae)),
            ("experiment-alone model on runs 0-19", _fmt(out["experiment"]["experiment_alone_model_on_runs_0_19"])),
        ]
    if args.bilinear:
        out["bilinear"] = _bilinear_cv(runs, args)
        rows.append(("CV MAE, bilinear (mean over runs)", _fmt(np.array(out["bilinear"]["mean_mae"]))))
    width = max(len(k) for k, _ in rows)
    for k, val in rows:
        print(f"{k:<{width}}  {val}")
    text = json.dumps(out)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(text)
    _results.write("identify_quick" if args.quick else "identify", out, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
