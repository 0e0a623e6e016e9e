"""``adaptive-ies identify``: identify an affine model and its coefficient Gaussian from runs.

Writes into ``--out``: ``model.json`` (the model, its calibrated Gaussian, ranking, data; loads with
``LinearModel.from_json`` and ``CoefficientGaussian.from_json``), ``validation.json``,
``report.md`` and the figures ``prediction_*.png`` and ``coefficients.png``.

The model is the MvG-SINDyC ensemble mean, refined on the open-loop simulation error of the
training runs (``--refine-evals 0`` keeps the SINDyC mean); its Gaussian is the ensemble's
covariance inflated by a factor fitted on held-out runs by whole-run cross-validation
(``--calibrate-folds``; 0 leaves the ensemble's covariance as it is).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..io import atomic_write, write_json, write_text
from ..models.data import (
    TEDS_INPUT_COLUMNS,
    TEDS_STATE_COLUMNS,
    TEDS_TIME_COLUMN,
    load_teds_csv,
)
from ..models.linear import ghx_model
from .args import input_file, integer, name, output_dir, real, refuse_given, seed

__all__ = ["register", "run"]

_MAX_FIGURES = 4  # prediction figures per group (held-out runs, experiment)


def register(subparsers: Any) -> None:
    """Add the ``identify`` parser."""
    p = subparsers.add_parser(
        "identify",
        help="identify a SINDyC model and its coefficient Gaussian (MvG-SINDyC) from TEDS-format runs",
        description=(
            "Fit dx/dt = A x + B u + E w + D with pysindy (library [1, x, u, w], w the --exogenous columns) on "
            "Savitzky-Golay smoothed runs, an ensemble on bootstrap resamples of runs and time windows, a "
            "multivariate Gaussian on its coefficients; refine the mean on the open-loop simulation error, "
            "calibrate the Gaussian by whole-run cross-validation; validate open loop (inputs held over each "
            "sample) on held-out runs and --experiment."
        ),
    )
    p.add_argument("runs", nargs="+", metavar="RUN.csv", type=input_file(suffixes=(".csv",)), help="TEDS-format CSV runs of equal length")
    p.add_argument("--experiment", metavar="CSV", type=input_file(suffixes=(".csv",)), help="a real experiment to validate on (not used for fitting)")
    p.add_argument("--states", nargs="+", type=name(), default=list(TEDS_STATE_COLUMNS), metavar="COL",
                   help="state columns (default: %(default)s)")
    p.add_argument("--inputs", nargs="+", type=name(), default=list(TEDS_INPUT_COLUMNS), metavar="COL",
                   help="input columns (default: %(default)s)")
    p.add_argument("--exogenous", nargs="+", type=name(), default=[], metavar="COL",
                   help="measured exogenous input columns w, e.g. T_pump_in T_heater_out (default: none)")
    p.add_argument("--time", type=name(), default=TEDS_TIME_COLUMN, metavar="COL", help="time column [s] (default: %(default)s)")
    p.add_argument("--ensemble", type=integer(2, 100_000), default=1000, metavar="N", help="ensemble size (default: %(default)s)")
    p.add_argument("--seed", type=seed(), default=0, metavar="S", help="random seed (default: %(default)s)")
    p.add_argument("--holdout", type=real(0.0, 1.0, strict_max=True), default=0.2, metavar="F",
                   help="fraction of the runs held out for validation (default: %(default)s)")
    p.add_argument("--window-fraction", type=real(0.0, 1.0, strict_min=True), default=0.5, metavar="F",
                   help="bootstrap time-window length as a fraction of a run (default: %(default)s)")
    p.add_argument("--threshold", type=real(0.0), default=1e-6, help="STLSQ sparsity threshold (default: %(default)s)")
    p.add_argument("--savgol-window", type=integer(3, 1_000_001), default=501, metavar="W",
                   help="Savitzky-Golay window [samples] (default: %(default)s)")
    p.add_argument("--band-samples", type=integer(2, 100_000), default=200, metavar="K",
                   help="models drawn from the Gaussian for the 95%% band (default: %(default)s)")
    p.add_argument("--hold", choices=["zoh", "linear"], default="zoh",
                   help="inputs between samples in predictions: held (zoh, as the TEDS data were produced) or "
                        "linearly interpolated (default: %(default)s)")
    p.add_argument("--start", choices=["smoothed", "measured"], default="smoothed",
                   help="initial state of predictions: Savitzky-Golay x_ref(0) or the first measured sample "
                        "(default: %(default)s)")
    p.add_argument("--refine-evals", type=integer(0, 100_000), default=400, metavar="N",
                   help="largest number of residual evaluations of the output-error refinement; 0 skips it "
                        "(default: %(default)s)")
    p.add_argument("--calibrate-folds", type=integer(0, 100), default=5, metavar="K",
                   help="whole-run cross-validation folds for the band's covariance inflation; 0 skips it "
                        "(default: %(default)s)")
    p.add_argument("--cv-ensemble", type=integer(2, 100_000), default=None, metavar="N",
                   help="ensemble size inside each cross-validation fold (default: 200)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--out", type=output_dir(), default="out/identify", metavar="DIR", help="output folder (default: %(default)s)")
    p.set_defaults(func=run)


def _load(paths: list[str], args: argparse.Namespace) -> list[Any]:
    return [load_teds_csv(p, states=args.states, inputs=args.inputs, time=args.time, exogenous=args.exogenous)
            for p in paths]


def _split(n_runs: int, holdout: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if not 0 <= holdout < 1:
        raise ValidationError(f"--holdout must be in [0, 1), got {holdout}")
    n_out = int(np.floor(holdout * n_runs))
    order = rng.permutation(n_runs)
    return np.sort(order[n_out:]), np.sort(order[:n_out])


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _report(doc: dict[str, Any], val: dict[str, Any], agreement: str | None, state_names: list[str]) -> str:
    d = doc["data"]
    lines = [
        "# Identification report (adaptive-ies identify)",
        "",
        f"Ensemble of {d['ensemble_size']} SINDyC models (pysindy {d['pysindy_version']}, library "
        f"[{', '.join(d['library'])}]) on bootstrap resamples of {d['n_runs']} training runs "
        f"({d['n_samples']} samples each, windows of {d['window_samples']} samples), "
        f"Savitzky-Golay window {d['savgol_window']}, seed {d['seed']}."
        + (f" Exogenous inputs: {', '.join(d['exogenous'])}." if d.get("exogenous") else "")
        + (" The data are synthetic." if d.get("synthetic") else ""),
        "",
        "## Model",
        "",
        d.get("model_note", "The ensemble mean."),
        "",
        f"A = {doc['A']}",
        "",
        f"B = {doc['B']}",
        "",
        *([f"E = {doc['E']} (columns {', '.join(doc['exogenous'])})", ""] if doc.get("exogenous") else []),
        f"D = {doc['D']}",
        "",
        "## Predictive distribution",
        "",
        d.get("calibration_note", ""),
        "",
        "## Ranking by coefficient of variation (most uncertain first)",
        "",
        "| rank | coefficient | mean | std | cv |",
        "|---|---|---|---|---|",
    ]
    for i, r in enumerate(doc["ranking"], 1):
        cv = "inf" if r["cv"] is None else _fmt(r["cv"])
        lines.append(f"| {i} | {r['coefficient']} | {_fmt(r['mean'])} | {_fmt(r['std'])} | {cv} |")
    if d.get("n_models_with_all_zero_row"):
        lines += ["", f"Warning: in {d['n_models_with_all_zero_row']} models the threshold removed every term of "
                  "a state's equation; lower --threshold."]
    if agreement:
        lines += ["", agreement]
    hold = val.get("hold", "zoh")
    lines += ["", "## Open-loop validation (MAE per state against the measured states)", "",
              "Predictions are open loop from the run's initial state, driven by the measured inputs "
              + ("held over each sample (zero-order hold, as the data were produced)." if hold == "zoh"
                 else "interpolated linearly between samples."), ""]
    head = "| run | " + " | ".join(f"MAE {s} (ours / paper)" for s in state_names) + " | 95 % band coverage |"
    lines += [head, "|---" * (len(state_names) + 2) + "|"]
    for group in ("held_out", "experiment"):
        for c in val.get(group, {}).get("cases", []):
            cells = []
            for s in state_names:
                ref = c.get("mae_reference", {}).get(s)
                cells.append(_fmt(c["mae"][s]) + (f" / {_fmt(ref)}" if ref is not None else ""))
            cov = c.get("band_coverage_all")
            tag = " (experiment)" if group == "experiment" else ""
            lines.append(f"| {c['source']}{tag} | " + " | ".join(cells) + f" | {'-' if cov is None else f'{cov:.1%}'} |")
    if not val.get("held_out") and not val.get("experiment"):
        lines.append("No held-out runs and no --experiment: nothing was validated.")
    return "\n".join(lines) + "\n"


def _save_figure(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    atomic_write(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


def _plot_prediction(case: Any, state_names: list[str]) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = case.x.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), sharex=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        if case.band is not None:
            ax.fill_between(case.t, case.band[0, :, i], case.band[1, :, i], color="C0", alpha=0.25,
                            label="95 % band (Gaussian samples)")
        ax.plot(case.t, case.x[:, i], "k", lw=0.8, label="measured")
        ax.plot(case.t, case.x_model[:, i], "C0", lw=1.2, label="identified (mean)")
        if case.x_reference is not None:
            ax.plot(case.t, case.x_reference[:, i], "C3--", lw=1.0, label="paper model")
        ax.set_ylabel(state_names[i])
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    axes[0, 0].set_title(f"open-loop prediction: {case.source}")
    fig.tight_layout()
    return fig


def _plot_coefficients(ens: Any) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = ens.coefficients.shape[1]
    cols = 5 if k >= 5 else k
    rows = int(np.ceil(k / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.2 * rows), squeeze=False)
    g = ens.gaussian
    for j, ax in enumerate(axes.ravel()):
        if j >= k:
            ax.axis("off")
            continue
        c = ens.coefficients[:, j]
        ax.hist(c, bins=30, density=True, color="C0", alpha=0.6)
        s = g.std[j]
        if s > 0:
            xs = np.linspace(c.min(), c.max(), 200)
            ax.plot(xs, np.exp(-0.5 * ((xs - g.mean[j]) / s) ** 2) / (s * np.sqrt(2 * np.pi)), "C3", lw=1)
        ax.set_title(g.names[j], fontsize=9)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"coefficient distributions ({ens.n_models} models) and the fitted Gaussian", fontsize=10)
    fig.tight_layout()
    return fig


def run(args: argparse.Namespace) -> int:
    """Run ``adaptive-ies identify``; returns 0."""
    from ..models.calibration import cross_validate
    from ..models.coefficients import CoefficientGaussian, model_to_vector
    from ..models.identification import (
        SINDyCOptions,
        _check_runs,
        fit_ensemble,
        paper_agreement,
        validate,
    )
    from ..models.output_error import OutputErrorOptions, refine_output_error

    options = SINDyCOptions(threshold=args.threshold, savgol_window=args.savgol_window)
    if args.calibrate_folds == 1:
        raise ValidationError("--calibrate-folds: 0 (skip the calibration) or at least 2, got 1")
    if args.calibrate_folds == 0:
        refuse_given(args, ("cv_ensemble",), "--cv-ensemble sizes the calibration's ensembles, and --calibrate-folds is 0")
    args.cv_ensemble = 200 if args.cv_ensemble is None else args.cv_ensemble
    refine = (OutputErrorOptions(max_nfev=args.refine_evals, hold=args.hold, start=args.start,
                                 savgol_window=args.savgol_window) if args.refine_evals else None)
    runs = _load(args.runs, args)
    _check_runs(tuple(runs), args.exogenous)  # data errors first, before any fit
    experiment = _load([args.experiment], args) if args.experiment else None
    rng = np.random.default_rng(args.seed)
    train, held = _split(len(runs), args.holdout, rng)
    train_runs = [runs[i] for i in train]
    cv = None
    if args.calibrate_folds:
        folds = min(args.calibrate_folds, len(train_runs))
        if folds < 2:
            raise ValidationError("--calibrate-folds needs at least 2 training runs; give more runs or --calibrate-folds 0")
        cv = cross_validate(train_runs, rng, folds=folds, n_models=args.cv_ensemble, exogenous=args.exogenous,
                            options=options, window_fraction=args.window_fraction, refine=refine,
                            band_samples=max(args.band_samples, 10))
    ens = fit_ensemble(train_runs, args.ensemble, rng, options=options,
                       window_fraction=args.window_fraction, name="identified", exogenous=args.exogenous)
    model = ens.mean_model()
    fit = refine_output_error(model, train_runs, options=refine) if refine is not None else None
    if fit is not None:
        model = fit.model
    inflation = cv.inflation if cv is not None else 1.0
    gaussian = CoefficientGaussian(ens.gaussian.names, model_to_vector(model), inflation**2 * ens.gaussian.covariance)
    model_note = (
        f"The ensemble mean refined on the open-loop simulation error of the {len(train)} training runs "
        f"(output-error least squares, {fit.nfev} evaluations, cost {fit.cost_initial:.4g} -> {fit.cost:.4g}); "
        "only the mean is refined, the ensemble's members are not."
        if fit is not None else "The ensemble mean (no output-error refinement)."
    )
    calibration_note = (
        f"N(model, c^2 Sigma_ensemble) with the covariance inflation c = {inflation:.4g} fitted on held-out runs "
        f"({cv.settings['folds']}-fold cross-validation over whole training runs); the cross-validated 95 % band "
        f"covers {cv.mean_coverage:.1%} of the held-out samples (each fold's band with c chosen on the other folds)."
        if cv is not None else
        "The ensemble's Gaussian, centred on the model, not inflated (--calibrate-folds 0): it describes "
        "resampling spread only, not model-form error."
    )
    data = dict(ens.data, seed=args.seed, held_out_runs=[runs[i].label() for i in held],
                columns={"time": args.time, "states": list(args.states), "inputs": list(args.inputs),
                         "exogenous": list(args.exogenous)},
                experiment=Path(args.experiment).name if args.experiment else None,
                hold=args.hold, start=args.start, model_note=model_note, calibration_note=calibration_note,
                # wall time is left out of model.json so that one seed gives the same bytes
                refinement=None if fit is None else {k: v for k, v in dict(fit.to_dict(), options=refine.to_dict()).items()
                                                     if k != "seconds"},
                cross_validation=None if cv is None else cv.to_dict())
    ens = type(ens)(ens.coefficients, ens.gaussian, ens.ranking, ens.template, ens.sources, data)
    default_columns = tuple(args.states) == TEDS_STATE_COLUMNS and tuple(args.inputs) == TEDS_INPUT_COLUMNS
    paper = ghx_model() if default_columns else None
    if paper is not None:
        model = model.with_matrices(state_units=paper.state_units, input_units=paper.input_units)
    doc = ens.to_dict()
    doc.update(model.to_dict())
    doc["uncertainty"] = dict(gaussian.to_dict(), calibration={
        "method": "covariance inflation fitted on held-out runs (whole-run cross-validation)" if cv is not None
                  else "none (the ensemble's resampling covariance)",
        "inflation": inflation,
        "cross_validated_coverage": None if cv is None else cv.mean_coverage,
        "ensemble_covariance": ens.gaussian.covariance.tolist(),
    })
    out = Path(args.out)
    write_json(out / "model.json", doc)

    common = dict(reference=paper, gaussian=gaussian, n_samples=args.band_samples, rng=rng,
                  savgol_window=args.savgol_window, hold=args.hold, start=args.start)
    results = {}
    if held.size:
        results["held_out"] = validate(model, [runs[i] for i in held], **common)
    if args.experiment:
        results["experiment"] = validate(model, experiment, **common)
    agreement = paper_agreement(ens.ranking) if paper is not None else None
    val: dict[str, Any] = {k: v.to_dict() for k, v in results.items()}
    val["hold"] = args.hold
    val["ranking_agreement"] = agreement
    if cv is not None:
        val["cross_validation"] = cv.to_dict()
    write_json(out / "validation.json", val)
    names = list(model.state_names)
    write_text(out / "report.md", _report(doc, val, agreement, names))
    if not args.no_figures:
        _save_figure(_plot_coefficients(ens), out / "coefficients.png")
        for group, res in results.items():
            for i, case in enumerate(res.cases[:_MAX_FIGURES]):
                _save_figure(_plot_prediction(case, names), out / f"prediction_{group}_{i}.png")
    print(f"wrote {out / 'model.json'} ({ens.n_models} models on {len(train)} runs), validation and report in {out}")
    if agreement:
        print(agreement)
    return 0
