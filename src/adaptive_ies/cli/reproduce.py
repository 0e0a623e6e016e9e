"""``adaptive-ies reproduce``: the paper's study, tables, figures, sweep and report."""

from __future__ import annotations

import argparse
import sys
import time

from .args import choice_text, input_file, integer, output_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` sub-command."""
    p = subparsers.add_parser(
        "reproduce",
        help="reproduce the paper's GHX study (tables, figures, sweep, report)",
        description="Run the paper's study (two cases at mu = 1.5, four controllers, and the sweep of mu "
                    "from 1.0 to 2.0) and write metrics.json, tables, figures and report.md into DIR. "
                    "Without --data it uses the embedded SYNTHETIC experiment.",
    )
    p.add_argument("--data", metavar="CSV", type=input_file(suffixes=(".csv",)), help="TEDS-format CSV, e.g. ../shared/data/teds/experiment_ghx_formatted.csv "
                   "(default: the embedded synthetic experiment)")
    p.add_argument("--preset", default="tuned", type=choice_text(("tuned", "paper"), files=True), help="hyper-parameters: 'tuned' (default) or 'paper'")
    p.add_argument("--out", metavar="DIR", type=output_dir(), default="reproduce-out", help="output folder (default: reproduce-out)")
    p.add_argument("--n-samples", type=integer(2, 10_000_000), default=None, metavar="N",
                   help="simulate only the first N samples (quick looks, tests)")
    p.add_argument("--sweep-batches", type=integer(1, 1000), default=1, metavar="K",
                   help="split the sweep into K batched integrations, one progress tick each (default 1: fastest)")
    p.add_argument("--no-sweep", action="store_true", help="skip the sweep over the multiplier")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load the data and preset (all validation first), run the study, write DIR atomically."""
    from ..exceptions import ValidationError
    from ..models.data import load_teds_csv, synthetic_experiment
    from ..studies.figures import draw_open_loop
    from ..studies.reproduce import SWEEP_MULTIPLIERS, run_study, warm_up, write_study
    from ..studies.study import load_preset

    start = time.perf_counter()
    # everything that can fail on bad input fails here, before DIR is touched
    if args.n_samples is not None and args.n_samples < 2:
        raise ValidationError(f"--n-samples must be at least 2, got {args.n_samples}")
    if args.sweep_batches < 1:
        raise ValidationError(f"--sweep-batches must be at least 1, got {args.sweep_batches}")
    preset = load_preset(args.preset)
    multipliers = () if args.no_sweep else SWEEP_MULTIPLIERS
    # a first run compiles the driver in a child process and this one (studies.reproduce.warm_up),
    # which then reads or generates the data and draws Fig. 2
    warm = warm_up(preset, multipliers=multipliers, sweep_batches=args.sweep_batches)
    drawn: dict[str, bytes] = {}

    def ready(reference, open_loop) -> None:  # see run_study
        if warm.compiling:  # Fig. 2 needs no simulation: drawn while the child compiles
            drawn.update(draw_open_loop(experiment, reference, open_loop))
        warm.join()

    try:
        warm.share()  # first: the child loads this share of the compile when it gets there
        experiment = load_teds_csv(args.data) if args.data else synthetic_experiment()
        result = run_study(experiment, preset, n_samples=args.n_samples,
                           multipliers=multipliers,
                           sweep_batches=args.sweep_batches, progress=not args.quiet, ready=ready)
    finally:
        warm.cancel()  # the data were refused: stop compiling for them
    files = write_study(result, args.out, drawn=drawn)
    print(f"wrote {len(files)} files to {args.out} ({experiment.label()}, preset {preset.name}, "
          f"{time.perf_counter() - start:.1f} s)", file=sys.stderr)
    return 0
