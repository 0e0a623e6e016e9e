"""``adaptive-ies tune``: the documented search behind the ``tuned`` preset."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .args import floats, input_file, integer, output_file

#: Most grid points one ``tune`` run takes (each is a pair of simulations).
MAX_GRID_POINTS = 2000


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``tune`` sub-command."""
    p = subparsers.add_parser(
        "tune",
        help="search Gamma, Q_lyap and sigma for the tuned preset",
        description="Grid search over Gamma, Q_lyap and sigma minimising the mean normalised MAE of the "
                    "adaptive controllers subject to normalised CE <= 2.6 (no disturbance) and 4.0 (with), and "
                    "optionally to a largest actuator travel and peak rate per input. "
                    "Writes a preset JSON that records the whole search.",
    )
    p.add_argument("--data", metavar="CSV", type=input_file(suffixes=(".csv",)), help="TEDS-format CSV (default: the embedded synthetic experiment)")
    p.add_argument("--out", metavar="FILE", type=output_file(), default="tuned.json", help="preset file to write (default: tuned.json)")
    p.add_argument("--gammas", type=floats(0.0, strict_min=True), default=None, help="comma-separated Gamma values")
    p.add_argument("--q-lyaps", type=floats(0.0, strict_min=True), default=None, help="comma-separated Q_lyap values")
    p.add_argument("--sigmas", type=floats(0.0), default=None, help="comma-separated sigma values [1/s]")
    p.add_argument("--max-travel", type=floats(0.0, strict_min=True), default=None, metavar="T",
                   help="largest travel (total variation) of each input of every adaptive run [input units]: one "
                        "number, or comma-separated per input (inf: none); candidates over it are infeasible")
    p.add_argument("--max-peak-rate", type=floats(0.0, strict_min=True), default=None, metavar="R",
                   help="largest peak rate of each input of every adaptive run [input units / s], likewise")
    p.add_argument("--n-samples", type=integer(2, 10_000_000), default=None, metavar="N", help="use only the first N samples")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the search and write the preset (with its record) atomically."""
    from ..exceptions import ValidationError
    from ..io import write_json
    from ..models.data import load_teds_csv, synthetic_experiment
    from ..studies.tuning import DEFAULT_GRID, EffortLimits, TuneGrid

    grid = TuneGrid(gammas=args.gammas or DEFAULT_GRID.gammas, q_lyaps=args.q_lyaps or DEFAULT_GRID.q_lyaps,
                    sigmas=args.sigmas if args.sigmas is not None else DEFAULT_GRID.sigmas)
    points = len(grid.gammas) * len(grid.q_lyaps) * len(grid.sigmas)
    if points > MAX_GRID_POINTS:
        raise ValidationError(f"the grid has {points} points (--gammas x --q-lyaps x --sigmas); at most "
                              f"{MAX_GRID_POINTS} per run: give fewer values")
    experiment = load_teds_csv(args.data) if args.data else synthetic_experiment()
    from ..studies.tuning import tune

    limits = EffortLimits(max_travel=args.max_travel, max_peak_rate=args.max_peak_rate)
    result = tune(experiment, grid, n_samples=args.n_samples, progress=not args.quiet, limits=limits)
    preset = result.preset("tuned")
    doc = {"name": "tuned",
           "description": "Found by `adaptive-ies tune` (see 'search'): lowest mean normalised MAE of the adaptive "
                          "controllers with normalised CE within the paper's 2.6 / 4.0. The shipped preset comes from "
                          "`adaptive-ies tune --data ../shared/data/teds/experiment_ghx_formatted.csv "
                          "--out src/adaptive_ies/presets/tuned.json` (default grid).",
           **preset.to_dict(), "search": result.to_dict()}
    write_json(args.out, doc)
    b = result.best
    refused = sum(1 for c in result.candidates if c["violations"] and np.isfinite(c["objective"]))
    if limits.active:
        print(f"{refused} of {len(result.candidates)} candidates exceed the travel / peak-rate limits", file=sys.stderr)
    print(f"best: gamma={b['gamma']:g} q_lyap={b['q_lyap']:g} sigma={b['sigma']:g} objective={b['objective']:.4f} "
          f"worst CE ratio={b['worst_nce_ratio']:.3f}; wrote {args.out}", file=sys.stderr)
    return 0
