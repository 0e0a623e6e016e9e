"""Figures of the deployment study: inputs against their limits, tracking, the sweep and the Pareto front.

Every function takes a :class:`~adaptive_ies.studies.deploy.DeployResult` and an output folder,
writes PNG files with the Agg backend and returns their paths.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["deploy_figures", "parameter_figure_traces", "pareto_front", "sweep_ratio_traces"]

_STYLE = {"lqr_nominal": ("k", "-"), "lqr_perturbed": ("tab:gray", "-"), "mrac": ("tab:red", "-"),
          "mrac_protected": ("tab:blue", "-"), "mrac_cl": ("tab:cyan", "-"), "l1": ("tab:orange", "-."),
          "mpc_nominal": ("tab:green", "--"), "mpc_oracle": ("tab:purple", ":"), "optimal": ("k", "--"),
          "l1_governed": ("tab:orange", ":"), "mrac_protected_governed": ("tab:blue", ":"),
          "mpc_adaptive": ("tab:olive", "--"), "l1_aw": ("tab:brown", "-."), "mrac_hedged": ("tab:pink", "-"),
          "osa_nominal": ("tab:gray", "--"), "osa_adaptive": ("tab:cyan", "--"),
          "osa_rejecting": ("tab:olive", "--"), "osa_centred": ("tab:brown", "--"),
          "osa_banded": ("tab:pink", "--")}


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (travel ratio, nMAE) no other point beats in both (both minimised), by travel.

    The dominance test is the tuning search's (:func:`~adaptive_ies.studies.tuning.pareto_front`).
    """
    from .tuning import pareto_front as front

    rows = [{"objective": y, "worst_nce_ratio": x, "index": i} for i, (x, y) in enumerate(points) if np.isfinite(x)]
    return [p["index"] for p in front(rows)]


def _runs_at(result: Any, ref: str, rate: str) -> tuple[float, dict[tuple[str, str], Any]]:
    """The kept runs of ``ref`` at ``rate`` for the figure's multiplier: ``(case, controller) -> run``."""
    mus = sorted({k[3] for k in result.runs if k[1] == ref and k[2] == rate and k[4] != "lqr_nominal"})
    mu = min(mus, key=lambda m: (abs(m - 1.5) if ref == "paper" else -abs(m - 1.5)))
    out = {(k[0], k[4]): r for k, r in result.runs.items()
           if k[1] == ref and k[2] == rate and (k[3] == mu or k[4] == "lqr_nominal")}
    return mu, out


def deploy_figures(result: Any, out_dir: str | Path) -> list[Path]:
    """Write the study's figures into ``out_dir``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .deploy import CASES, CONTROLLERS

    out = Path(out_dir)
    files: list[Path] = []
    act = result.actuators
    for ref in ("paper", "feasible"):
        mu, runs = _runs_at(result, ref, "1s")
        some = next(iter(runs.values()))
        for kind in ("inputs", "tracking"):
            names = some.input_names if kind == "inputs" else some.state_names
            fig, axes = plt.subplots(len(names), len(CASES), figsize=(11, 6), sharex=True, squeeze=False)
            for col, case in enumerate(CASES):
                for row, label in enumerate(names):
                    ax = axes[row, col]
                    if kind == "tracking":
                        ax.plot(some.t, result.references[ref].x_ref[:, row], color="orange", lw=2.5, alpha=0.6,
                                label="reference")
                    for name in CONTROLLERS:
                        run = runs.get((case, name))
                        if run is None:
                            continue
                        color, ls = _STYLE[name]
                        y = run.u[:, row] if kind == "inputs" else run.x[:, row]
                        ax.plot(run.t, y, color=color, ls=ls, lw=0.8, label=name)
                    if kind == "inputs":
                        for lim in (act.lower[row], act.upper[row]):
                            ax.axhline(lim, color="k", lw=1.2, ls="--")
                    ax.set_ylabel(label)
                    if row == 0:
                        ax.set_title(f"{case}, mu = {mu:g}")
                axes[-1, col].set_xlabel("time [s]")
            axes[0, 0].legend(fontsize=7, loc="best")
            what = "applied inputs (dashed: actuator limits)" if kind == "inputs" else "tracking"
            files.append(_finish(plt, fig, out / f"deploy_{kind}_{ref}.png", f"{ref} reference, 1 s sampling: {what}"))
    files.append(_sweep_figure(result, out, plt))
    if result.parameters:
        files.append(_parameter_figure(result, out, plt))
    if result.pareto:
        files.append(_pareto_figure(result, out, plt))
    return files


def _finish(plt: Any, fig: Any, path: Path, title: str) -> Path:
    """Title, lay out, save and close ``fig``; returns ``path``."""
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _mean_nmae(nmae: list[Any]) -> float:
    vals = [v for v in nmae if v is not None]
    return float(np.mean(vals)) if vals else float("nan")


def sweep_ratio_traces(metrics: dict[str, Any]) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """What the sweep figure draws: per case, per controller, ``(mu, y)`` on the feasible reference at 1 s.

    ``y`` is the ``wmae_ratio`` (``wmae`` over ``optimal``'s) where the bound is non-zero, and the
    absolute ``wmae`` where it is zero (drawn as hollow markers; spec section 8); points where
    ``optimal`` was not computed are left out.
    """
    sweep = [r for r in metrics["sweep"] if r["reference"] == "feasible" and r["rate"] == "1s"]
    bounds = {(r["case"], r["multiplier"]) for r in sweep if r["controller"] == "optimal"}
    out: dict[str, dict[str, list[tuple[float, float]]]] = {}
    for r in sweep:
        if r["controller"] in ("optimal", "lqr_nominal") or (r["case"], r["multiplier"]) not in bounds:
            continue
        y = r["wmae_ratio"] if r.get("wmae_ratio") is not None else r.get("wmae")
        if y is None:
            continue
        key = r["controller"] if r.get("wmae_ratio") is not None else f"{r['controller']} (wmae, optimal = 0)"
        out.setdefault(r["case"], {}).setdefault(key, []).append((r["multiplier"], float(y)))
    return {c: {n: sorted(v) for n, v in d.items()} for c, d in out.items()}


def _sweep_figure(result: Any, out: Path, plt: Any) -> Path:
    from .deploy import CASES

    traces = sweep_ratio_traces(result.metrics)
    fig, axes = plt.subplots(1, len(CASES), figsize=(12, 4.5), squeeze=False)
    for col, case in enumerate(CASES):
        ax = axes[0, col]
        for key, rows in traces.get(case, {}).items():
            name = key.split(" ")[0]
            color, ls = _STYLE[name]
            hollow = key != name
            ax.plot(*zip(*rows), marker="o", ms=4, color=color, ls=":" if hollow else ls, lw=0.8 if hollow else 1.2,
                    mfc="none" if hollow else color, label=key)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.axhline(1.2, color="k", lw=0.8, ls="--")
        ax.set_yscale("log")
        ff = sorted((f["multiplier"], f["feasible_fraction"]) for f in result.metrics["feasibility"]
                    if f["case"] == case and f["reference"] == "feasible")
        ax2 = ax.twinx()
        ax2.plot(*zip(*ff), color="orange", lw=2, alpha=0.5)
        ax2.set_ylabel("feasible fraction (orange)")
        ax2.set_ylim(0, 1.05)
        ax.set_xlabel("multiplier mu")
        ax.set_ylabel("wmae / optimal's (log; hollow: wmae where optimal = 0)")
        ax.set_title(case)
    axes[0, 0].legend(fontsize=6, loc="upper left")
    return _finish(plt, fig, out / "deploy_sweep.png",
                   "feasible reference, 1 s: tracking against the physical limit (solid 1, dashed 1.2)")


def _pareto_figure(result: Any, out: Path, plt: Any) -> Path:
    from .deploy import CASES

    fig, axes = plt.subplots(1, len(CASES), figsize=(11, 4), squeeze=False)
    for col, case in enumerate(CASES):
        ax = axes[0, col]
        pts = [(p["cases"][case]["travel_ratio"], _mean_nmae(p["cases"][case]["nmae"])) for p in result.pareto]
        ax.scatter(*zip(*pts), color="tab:gray", s=18, label="grid point")
        front = pareto_front(pts)
        ax.plot([pts[i][0] for i in front], [pts[i][1] for i in front], color="tab:blue", marker="o", label="Pareto front")
        for k, (p, (x, y)) in enumerate(zip(result.pareto, pts)):
            if k in front:  # label the front only: the grid's other points crowd the plot
                ax.annotate(f"G={p['gamma']:g}, s={p['sigma']:g}", (x, y), fontsize=6)
            if p["protected"]:
                ax.scatter([x], [y], marker="*", s=140, color="tab:red", zorder=5, label="mrac_protected")
        ax.axvline(2.0, color="k", ls="--", lw=0.8)
        ax.axhline(0.5, color="k", ls="--", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("travel / lqr_nominal's travel (worst input)")
        ax.set_ylabel("nMAE, mean of the states")
        ax.set_title(f"{case}, mu = {result.pareto[0]['multiplier']:g}")
    axes[0, 0].legend(fontsize=7)
    return _finish(plt, fig, out / "deploy_pareto.png",
                   "mrac_protected tuning grid (Gamma x sigma), feasible reference, 1 s (dashed: the targets)")


def parameter_figure_traces(result: Any) -> tuple[str, str, float, dict[tuple[str, str], dict[str, np.ndarray]]]:
    """What the parameter figure draws: ``(reference, rate, mu, {(case, law): traces})``.

    The ``feasible`` reference at ``1s``, at the largest mu (other than 1.5) the study kept, where
    the task is feasible: the deployable point; mu = 1.5 when the run kept no other. ``traces`` are
    :func:`~adaptive_ies.studies.deploy.parameter_traces` of each adaptive law.
    """
    from .deploy import MAIN_MULTIPLIER

    ref, rate = "feasible", "1s"
    mus = sorted({k[3] for k in result.parameters if k[1] == ref and k[2] == rate})
    others = [m for m in mus if not np.isclose(m, MAIN_MULTIPLIER)]
    mu = max(others) if others else MAIN_MULTIPLIER
    return ref, rate, mu, {(k[0], k[4]): v for k, v in result.parameters.items()
                           if k[1] == ref and k[2] == rate and np.isclose(k[3], mu)}


#: Values below this are drawn at it on the parameter figure's log axes (an exact zero has no logarithm).
_FLOOR = 1e-6


def _parameter_figure(result: Any, out: Path, plt: Any) -> Path:
    """Distance to the ideal over time: ``||Theta - Theta*||`` (MRAC laws) and, on one scale for the
    three laws, the law's input against the matching input; L1's estimate against the plant's
    uncertainty, and the uncertainty's size."""
    from .deploy import ADAPTIVE_LAWS, CASES

    ref, rate, mu, traces = parameter_figure_traces(result)
    fig, axes = plt.subplots(2, len(CASES), figsize=(11, 7), sharex=True, squeeze=False)
    for col, case in enumerate(CASES):
        top, bottom = axes[0, col], axes[1, col]
        for name in ADAPTIVE_LAWS:
            tr = traces.get((case, name))
            if tr is None:
                continue
            color, ls = _STYLE[name]
            if "theta_distance" in tr:
                top.plot(tr["t"], np.maximum(tr["theta_distance"], _FLOOR), color=color, ls=ls, lw=1.0, label=name)
            bottom.plot(tr["t"], np.maximum(tr["input_mismatch"], _FLOOR), color=color, ls=ls, lw=0.8,
                        label=f"{name}: ||u_law - u*||")
            if "estimate_distance" in tr:
                bottom.plot(tr["t"], np.maximum(tr["estimate_distance"], _FLOOR), color=color, ls=":", lw=0.8,
                            label=f"{name}: ||sigmahat - eta*||")
                bottom.plot(tr["t"], np.maximum(tr["uncertainty"], _FLOOR), color="tab:gray", lw=0.8, alpha=0.7,
                            label="||eta*|| (the uncertainty)")
        top.set_yscale("log")
        bottom.set_yscale("log")
        top.set_ylabel("||Theta - Theta*||_F")
        bottom.set_ylabel("input units")
        top.set_title(f"{case}, mu = {mu:g}")
        bottom.set_xlabel("time [s]")
        top.legend(fontsize=7, loc="best")
        bottom.legend(fontsize=6, loc="best")
    return _finish(plt, fig, out / "deploy_parameters.png",
                   f"{ref} reference, {rate}: distance of each adaptive law to the ideal")
