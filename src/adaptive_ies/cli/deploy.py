"""``adaptive-ies deploy``: the deployment study under the actuators' limits (metrics, figures, report)."""

from __future__ import annotations

import argparse
import sys
import time

from .args import choice_text, input_file, integer, output_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``deploy`` sub-command."""
    p = subparsers.add_parser(
        "deploy",
        help="what is deployable on TEDS within the actuators' limits (metrics, figures, report)",
        description="Run every controller (LQR, MRAC, protected MRAC, concurrent-learning MRAC, L1, MPC) behind the "
                    "GHX actuators on the paper's and the feasible reference, continuous and at 1 s (the MPCs and "
                    "the concurrent-learning MRAC at 1 s only), at mu = 1.5 and over the sweep of mu from 1.0 to "
                    "2.0, beside the physical limit of tracking (optimal: the clairvoyant bound within the actuators, "
                    "cached on disk under $ADAPTIVE_IES_CACHE or ~/.cache/adaptive-ies); compare the adaptive laws' "
                    "parameters with the ideal ones; write metrics.json, figures and report.md (with the controller "
                    "to deploy per case and mu) into DIR. Without --data it uses the embedded SYNTHETIC experiment.",
    )
    p.add_argument("--data", metavar="CSV", type=input_file(suffixes=(".csv",)), help="TEDS-format CSV, e.g. ../shared/data/teds/experiment_ghx_formatted.csv "
                   "(default: the embedded synthetic experiment)")
    p.add_argument("--out", metavar="DIR", type=output_dir(), default="deploy-out", help="output folder (default: deploy-out)")
    p.add_argument("--preset", default="tuned", type=choice_text(("tuned", "paper"), files=True), help="LQR and unprotected-MRAC hyper-parameters: 'tuned' (default), "
                   "'paper' or a preset .json")
    p.add_argument("--n-samples", type=integer(2, 10_000_000), default=None, metavar="N",
                   help="simulate only the first N samples (quick looks, tests)")
    p.add_argument("--no-sweep", action="store_true", help="mu = 1.5 only (no sweep over the multiplier)")
    p.add_argument("--no-tuning", action="store_true", help="skip the tuning grid (no Pareto figure)")
    p.add_argument("--jobs", type=integer(1, 64), default=None, metavar="N",
                   help="processes: N above 1 runs the MPC rows in N - 1 worker processes beside the rest "
                        "(default: 2 where the machine has two cores or more); the results are the same")
    p.add_argument("--long", action="store_true", help="the noisy case at mu = 1.0, 1.2, 1.5, 2.0 (not only 1.5) and the "
                   "long run: the adaptive laws over the feasible reference repeated 10 times with measurement noise "
                   "(parameter drift, first and last period's MAE; several minutes)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load the data and preset (all validation first), run the study, write DIR atomically."""
    from ..exceptions import ValidationError
    from ..models.data import load_teds_csv, synthetic_experiment
    from ..studies.deploy import SWEEP_MULTIPLIERS, run_deploy
    from ..studies.deploy_report import write_deploy
    from ..studies.noisy import add_noisy_case
    from ..studies.study import load_preset

    start = time.perf_counter()
    # everything that can fail on bad input fails here, before DIR is touched
    if args.n_samples is not None and args.n_samples < 2:
        raise ValidationError(f"--n-samples must be at least 2, got {args.n_samples}")
    preset = load_preset(args.preset)
    experiment = load_teds_csv(args.data) if args.data else synthetic_experiment()
    result = run_deploy(experiment, preset=preset, n_samples=args.n_samples,
                        multipliers=() if args.no_sweep else SWEEP_MULTIPLIERS, tuning=not args.no_tuning,
                        clock_start=start, jobs=args.jobs)
    add_noisy_case(result, preset=preset, long=args.long, clock_start=start)
    files = write_deploy(result, args.out)
    print(f"wrote {len(files)} files to {args.out} ({experiment.label()}, {time.perf_counter() - start:.1f} s)",
          file=sys.stderr)
    return 0
