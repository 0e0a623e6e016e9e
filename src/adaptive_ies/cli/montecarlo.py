"""``adaptive-ies montecarlo``: robustness of LQR and LQR + MRAC over many perturbed plants."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..io import atomic_write, write_json
from ..models.data import load_teds_csv, synthetic_experiment
from ..models.linear import ghx_model
from ..studies.montecarlo import (
    MC_RATES,
    MonteCarloSettings,
    box_uncertainty,
    gaussian_uncertainty,
    load_uncertainty,
    run_montecarlo,
)
from ..studies.study import load_preset
from .args import address, choice_text, input_file, integer, name, output_dir, real, refuse_given, seed


#: Most perturbed plants one run takes: each draw keeps a row of metrics in memory.
MAX_SAMPLES = 1_000_000
#: The paper's four perturbed coefficients.
DEFAULT_COEFFICIENTS = "A[1,0],B[1,0],B[1,1],D[1]"


def register(subparsers: Any) -> None:
    """Add the ``montecarlo`` sub-command."""
    p = subparsers.add_parser("montecarlo", help="Monte Carlo robustness over perturbed plants",
                              description=__doc__)
    p.add_argument("--data", metavar="CSV", type=input_file(suffixes=(".csv",)), help="TEDS experiment CSV (default: the embedded synthetic experiment)")
    p.add_argument("--samples", type=integer(1, MAX_SAMPLES), default=1000, help="number of perturbed plants (default 1000)")
    p.add_argument("--uncertainty", default="box", type=choice_text(("box", "gaussian"), files=True), metavar="box|gaussian|FILE",
                   help="box: uniform +-FRACTION around the coefficients; gaussian: normal with REL_STD; "
                        "FILE: the 'uncertainty' block of a model.json (default box)")
    p.add_argument("--coefficients", default=None, type=name(),
                   help="comma-separated coefficients for box/gaussian (default: the paper's four)")
    p.add_argument("--fraction", type=real(0.0, 1.0, strict_min=True, strict_max=True), default=None,
                   help="half-width of the box, relative (default 0.5)")
    p.add_argument("--rel-std", type=real(0.0, 1.0, strict_min=True), default=None,
                   help="relative std of the gaussian (default 0.2)")
    p.add_argument("--seed", type=seed(), default=0, help="seed of all draws (default 0)")
    p.add_argument("--preset", default="tuned", type=choice_text(("tuned", "paper"), files=True), help="preset name (paper, tuned) or JSON file (default tuned)")
    p.add_argument("--matched-disturbance", action="store_true", help="add the matched nonlinearity B_r sin(x)")
    p.add_argument("--horizon", type=integer(2, 10_000_000), default=None, metavar="SAMPLES", help="use only the first SAMPLES samples")
    p.add_argument("--workers", type=integer(1, 256), default=None, help="local processes (default: CPU count)")
    p.add_argument("--chunk-size", type=integer(1, 100_000), default=128, help="draws per task (default 128)")
    p.add_argument("--rate", default="continuous", type=choice_text(MC_RATES), metavar="continuous|1s",
                   help="continuous: the continuous-time loop; 1s: the online controllers at the plant's 1 s samples "
                        "with the GHX actuators (rate and magnitude limits), adding the actuator metrics "
                        "(default continuous)")
    p.add_argument("--engine", default="auto", choices=("auto", "numba", "python", "numpy"),
                   help="simulation engine (numpy: the former name of python)")
    p.add_argument("--scheduler", metavar="ADDRESS", type=address(), help="run the chunks on a Dask cluster (tcp://HOST:PORT)")
    p.add_argument("--out", type=output_dir(), default="out/montecarlo", metavar="DIR", help="output folder (default out/montecarlo)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the study and write ``montecarlo.json``, the table of draws and three figures."""
    if args.uncertainty != "box":
        refuse_given(args, ("fraction",), "--fraction is the half-width of --uncertainty box")
    if args.uncertainty != "gaussian":
        refuse_given(args, ("rel_std",), "--rel-std is the spread of --uncertainty gaussian")
    if args.uncertainty not in ("box", "gaussian"):
        refuse_given(args, ("coefficients",), "an uncertainty FILE names its own coefficients")
    if args.scheduler is not None:
        refuse_given(args, ("workers",), "--workers sets local processes; a --scheduler's cluster has its own")
    args.fraction = 0.5 if args.fraction is None else args.fraction
    args.rel_std = 0.2 if args.rel_std is None else args.rel_std
    args.coefficients = args.coefficients or DEFAULT_COEFFICIENTS
    nominal = ghx_model()
    exp = load_teds_csv(args.data) if args.data else synthetic_experiment()
    ref = exp.reference()
    if args.horizon:
        ref = ref.truncate(args.horizon)
    # split on the commas outside brackets: "A[1,0],D[1]" -> ["A[1,0]", "D[1]"]
    coeffs = [c.strip() for c in re.split(r",(?![^\[]*\])", args.coefficients) if c.strip()]
    if args.uncertainty == "box":
        unc = box_uncertainty(nominal, coeffs, args.fraction)
    elif args.uncertainty == "gaussian":
        unc = gaussian_uncertainty(nominal, coeffs, rel_std=args.rel_std)
    else:
        unc = load_uncertainty(args.uncertainty, nominal)
    settings = MonteCarloSettings(samples=args.samples, seed=args.seed, preset=load_preset(args.preset),
                                  matched_disturbance=args.matched_disturbance, chunk_size=args.chunk_size,
                                  engine="python" if args.engine == "numpy" else args.engine, rate=args.rate)
    res = run_montecarlo(ref, unc, settings, nominal=nominal, workers=args.workers, scheduler=args.scheduler,
                         progress=not args.no_progress and sys.stderr.isatty())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"data": exp.label(),
           **res.info, "baseline_lqr_nominal": res.baseline, "controllers": res.summary()}
    write_json(out / "montecarlo.json", doc)
    table = _write_table(res.columns(), out)
    _write_figures(res, out)
    s = res.summary()
    for controller, e in s.items():
        print(f"{controller:16s} nMAE[{res.state_names[0]}] p50={_f(e['nmae'][res.state_names[0]]['p50'])} "
              f"nCE p50={_f(e['nce']['p50'])} wmae p5/p50/p95={_q(e['wmae'])} divergent={e['divergent_fraction']:.3f} "
              f"out-of-bounds={e['out_of_bounds_fraction']:.3f}")
        for u, metrics in e.get("actuators", {}).items():
            print(f"{'':16s} {u}: " + ", ".join(f"{k} p50={_f(v['p50'])}" for k, v in metrics.items()))
    print(f"wrote {out / 'montecarlo.json'}, {table} and figures to {out}")
    return 0


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def _q(p: dict[str, float | None]) -> str:
    return "/".join(_f(p[k]) for k in ("p5", "p50", "p95"))


def _write_table(cols: dict[str, np.ndarray], out: Path) -> Path:
    """Parquet when pandas and pyarrow are installed, CSV otherwise (atomically either way)."""
    try:
        import pandas as pd
        import pyarrow  # noqa: F401
    except ImportError:
        path = out / "draws.csv"
        names = list(cols)

        def write(tmp: str) -> None:
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(",".join(names) + "\n")
                for row in zip(*(cols[k] for k in names)):
                    fh.write(",".join(f"{v:.10g}" if isinstance(v, (float, np.floating)) else str(v) for v in row) + "\n")

        atomic_write(path, write)
        return path
    path = out / "draws.parquet"
    atomic_write(path, lambda tmp: pd.DataFrame(cols).to_parquet(tmp, index=False))
    return path


def _write_figures(res: Any, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(res.state_names)
    for stem, method in (("mae_cdf", res.plot_cdf), ("mae_vs_ce", res.plot_scatter)):
        fig, axes = plt.subplots(1, n, figsize=(6 * n, 4), squeeze=False)
        for j in range(n):
            method(ax=axes[0, j], state=j)
        fig.tight_layout()
        atomic_write(out / f"{stem}.png", lambda tmp: fig.savefig(tmp, format="png", dpi=120))
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    res.plot_wmae_cdf(ax=ax)
    fig.tight_layout()
    atomic_write(out / "wmae_cdf.png", lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    plt.close(fig)
