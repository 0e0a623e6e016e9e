"""The paper's figures for the study: open loop (Fig. 2), trajectories (Fig. 3), sweep (Fig. 4),
parameter estimates and control inputs.

Every function takes ``ax=`` (or creates its own figure) and returns the matplotlib handles; none
calls ``plt.show()``. :func:`study_figures` writes them all as PNG with the Agg backend.
"""

from __future__ import annotations

import os
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from ..simulation.results import envelope
from .study import CASES, CONTROLLERS

__all__ = ["plot_open_loop", "plot_trajectories", "plot_sweep", "plot_parameters", "plot_inputs", "study_figures",
           "draw_open_loop"]

LABELS = {"lqr_nominal": "LQR nominal", "lqr_perturbed": "LQR perturbed", "mrac": "MRAC",
          "mrac_explicit_d": "MRAC explicit D"}
STYLES = {"lqr_nominal": dict(color="tab:blue"), "lqr_perturbed": dict(color="tab:red"),
          "mrac": dict(color="tab:green"), "mrac_explicit_d": dict(color="tab:purple", ls="-.")}
CASE_TITLES = {"no_disturbance": "no matched disturbance", "matched_disturbance": "matched disturbance"}
YLABELS = ("m_dot_bypass [kg/s]", "Q_ghx [kW]")


def _axes(ax: Any, rows: int, cols: int, size: tuple[float, float]) -> tuple[Any, np.ndarray]:
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(rows, cols, figsize=size, squeeze=False, sharex=True)
        return fig, ax
    ax = np.asarray(ax, dtype=object).reshape(rows, cols)
    return ax[0, 0].figure, ax


def _finish(axs: np.ndarray, xlabel: str, title: str) -> np.ndarray:
    """Bottom x labels, one legend, the figure title."""
    for a in axs[-1]:
        a.set_xlabel(xlabel)
    axs[0, 0].legend(loc="best", fontsize=7)
    axs[0, 0].figure.suptitle(title, fontsize=9)
    return axs


def plot_open_loop(experiment: Any, reference: Any, open_loop: np.ndarray, ax: Any = None) -> Any:
    """Paper Fig. 2: the SINDyC model driven open-loop, against the raw and filtered experiment.

    Parameters
    ----------
    experiment : Experiment
        Raw measurements.
    reference : ReferenceTrajectory
        The Savitzky–Golay filtered states (and the time grid).
    open_loop : ndarray, shape (N, n)
        From :func:`adaptive_ies.studies.reproduce.open_loop_response`.
    ax : array of 2 Axes, optional

    Returns
    -------
    ndarray of Axes
    """
    fig, axs = _axes(ax, 2, 1, (8, 5.5))
    t, n = reference.t, reference.n_samples
    for j in range(2):
        a = axs[j, 0]
        a.plot(*envelope(t, experiment.x[:n, j]), color="0.7", lw=0.6, label="experiment (raw)")
        a.plot(*envelope(t, reference.x_ref[:, j]), "k--", lw=1.0, label="experiment (Savitzky–Golay)")
        a.plot(*envelope(t, open_loop[:, j]), color="tab:orange", lw=1.2, label="SINDyC model (open loop)")
        a.set_ylabel(YLABELS[j])
        a.legend(loc="best", fontsize=7)
    axs[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"Open-loop SINDyC model vs experiment — {experiment.label()}", fontsize=9)
    return axs


def plot_trajectories(runs: dict[tuple[str, str], Any], ax: Any = None, title: str = "") -> Any:
    """Paper Fig. 3: both states in both cases, target and the four controllers."""
    _, axs = _axes(ax, 2, 2, (12, 6))
    for c, case in enumerate(CASES):
        first = runs[(case, CONTROLLERS[0])]
        for j in range(2):
            a = axs[j, c]
            a.plot(*envelope(first.t, first.target[:, j]), "k--", lw=1.0, label="target")
            for name in CONTROLLERS:
                r = runs[(case, name)]
                a.plot(*envelope(r.t, r.x[:, j]), lw=0.9, label=LABELS[name], **STYLES[name])
            a.set_ylabel(YLABELS[j])
        axs[0, c].set_title(CASE_TITLES[case], fontsize=9)
    return _finish(axs, "time [s]", f"Closed-loop trajectories, mu = 1.5 — {title}")


def plot_sweep(sweep: list[dict[str, Any]], ax: Any = None, title: str = "") -> Any:
    """Paper Fig. 4: normalised CE and MAE against the multiplier, both cases.

    Diverged points are drawn as crosses at the top of their panel.
    """
    _, axs = _axes(ax, 3, 2, (11, 8))
    quantities = (("nce", None, "normalised CE"), ("nmae", 0, "normalised MAE m_dot_bypass"),
                  ("nmae", 1, "normalised MAE Q_ghx"))
    for c, case in enumerate(CASES):
        for row, (key, j, ylabel) in enumerate(quantities):
            a = axs[row, c]
            top = 1.0
            for name in CONTROLLERS:
                pts = [r for r in sweep if r["case"] == case and r["controller"] == name]
                mu = np.array([r["multiplier"] for r in pts])
                ok = np.array([not r.get("diverged") for r in pts], bool)
                val = np.array([(r[key] if j is None else r[key][j]) if ok[k] else np.nan for k, r in enumerate(pts)],
                               dtype=float)
                a.plot(mu, val, marker="o", ms=2.5, lw=1.0, label=LABELS[name], **STYLES[name])
                if np.any(np.isfinite(val)):
                    top = max(top, float(np.nanmax(val)))
                if np.any(~ok):
                    a.plot(mu[~ok], np.full((~ok).sum(), top * 1.05), "x", ms=7, color=STYLES[name]["color"],
                           label=f"{LABELS[name]} diverged")
            a.set_ylabel(ylabel)
        axs[0, c].set_title(CASE_TITLES[case], fontsize=9)
    return _finish(axs, "multiplier mu", f"Sweep over the multiplier — {title}")


def plot_parameters(runs: dict[tuple[str, str], Any], ax: Any = None, title: str = "") -> Any:
    """Adaptive parameter estimates over time against their ideal values (dashed), both MRAC variants."""
    fig, axs = _axes(ax, 2, 2, (12, 7))
    for c, case in enumerate(CASES):
        for row, name in enumerate(("mrac", "mrac_explicit_d")):
            a = axs[row, c]
            runs[(case, name)].plot_parameters(ax=a)
            a.set_title(f"{LABELS[name]}, {CASE_TITLES[case]}", fontsize=9)
    fig.suptitle(f"Parameter estimates (solid) and ideal values (dashed) — {title}", fontsize=9)
    return axs


def plot_inputs(runs: dict[tuple[str, str], Any], ax: Any = None, title: str = "") -> Any:
    """Control inputs over time for the four controllers, both cases."""
    _, axs = _axes(ax, 2, 2, (12, 6))
    for c, case in enumerate(CASES):
        for name in CONTROLLERS:
            r = runs[(case, name)]
            for j in range(r.u.shape[1]):
                axs[j, c].plot(*envelope(r.t, r.u[:, j]), lw=0.8, label=LABELS[name], **STYLES[name])
                axs[j, c].set_ylabel(r.input_names[j])
        axs[0, c].set_title(CASE_TITLES[case], fontsize=9)
    return _finish(axs, "time [s]", f"Control inputs — {title}")


#: CPU seconds each figure takes to draw on the 2-core machine (the study on the embedded default
#: data, best of 3): how :func:`study_figures` shares them between two processes.
DRAW_COST = {"fig2_open_loop.png": 0.26, "fig3_trajectories.png": 0.47, "fig4_sweep.png": 0.57,
             "fig5_parameters.png": 1.15, "fig6_inputs.png": 0.48}


def study_figures(result: Any, out_dir: str | PathLike[str], *, workers: int | None = None,
                  drawn: dict[str, bytes] | None = None) -> dict[str, str]:
    """Write every figure of the study as PNG into ``out_dir``.

    Parameters
    ----------
    result : StudyResult
        From :func:`adaptive_ies.studies.reproduce.run_study`.
    out_dir : path-like
        Folder for the PNG files.
    workers : int, optional
        Processes that draw (default: 2 where the machine has two cores or more and ``os.fork``
        exists, else 1). Drawing is single-threaded CPU work (layout, text, rasterising), so a
        forked child drawing part of the figures shares the wall time; the files are the same.
    drawn : dict, optional
        ``{file name: PNG bytes}`` of figures drawn already (:func:`draw_open_loop`), written as
        they are.

    Returns
    -------
    dict
        ``{caption: file name}``, in report order.
    """
    import matplotlib

    matplotlib.use("Agg")  # files only, no display

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    label = result.experiment.label()
    drawings = [
        ("fig2_open_loop.png", "Fig. 2: open-loop SINDyC model against the raw and filtered experiment",
         lambda: plot_open_loop(result.experiment, result.reference, result.open_loop)),
        ("fig3_trajectories.png", "Fig. 3: trajectories of both states, both cases (mu = 1.5)",
         lambda: plot_trajectories(result.runs, title=label)),
        ("fig4_sweep.png", "Fig. 4: normalised CE and MAE against the multiplier",
         lambda: plot_sweep(result.metrics["sweep"], title=label)),
        ("fig5_parameters.png", "Adaptive parameter estimates against their ideal values",
         lambda: plot_parameters(result.runs, title=label)),
        ("fig6_inputs.png", "Control inputs over time", lambda: plot_inputs(result.runs, title=label)),
    ]
    drawn = drawn or {}
    for name, png in drawn.items():
        (out / name).write_bytes(png)
    todo = [i for i, (name, _, _) in enumerate(drawings) if name not in drawn]
    if workers is None:
        workers = 2 if hasattr(os, "fork") and (os.cpu_count() or 1) >= 2 else 1
    child = _shares([drawings[i][0] for i in todo])[1] if workers > 1 and len(todo) > 1 else []
    child = [i for i in todo if drawings[i][0] in child]
    pid = _fork_drawing([drawings[i] for i in child], out) if child else 0
    for i in todo:
        if pid <= 0 or i not in child:
            _draw_to(drawings[i][2], out / drawings[i][0])
    if pid > 0:
        _, status = os.waitpid(pid, 0)
        for i in child:  # the child failed or was killed: draw its figures here, raising what it hit
            if status != 0 or not (out / drawings[i][0]).exists():
                _draw_to(drawings[i][2], out / drawings[i][0])
    suffix = " (synthetic data)" if result.experiment.synthetic else ""
    return {caption + suffix: name for name, caption, _ in drawings}


def _shares(names: list[str]) -> tuple[list[str], list[str]]:
    """``names`` split into two sets of about equal drawing time (:data:`DRAW_COST`), largest first."""
    sets: tuple[list[str], list[str]] = ([], [])
    load = [0.0, 0.0]
    for name in sorted(names, key=lambda n: -DRAW_COST.get(n, 1.0)):
        k = int(load[1] < load[0])
        sets[k].append(name)
        load[k] += DRAW_COST.get(name, 1.0)
    return sets


def draw_open_loop(experiment: Any, reference: Any, open_loop: np.ndarray) -> dict[str, bytes]:
    """Fig. 2 as PNG bytes, ready for :func:`study_figures` (``drawn=``): it needs no simulation,
    so it can be drawn while the driver compiles.

    Parameters
    ----------
    experiment, reference, open_loop
        As :func:`plot_open_loop`.

    Returns
    -------
    dict
        ``{"fig2_open_loop.png": PNG bytes}``, the bytes :func:`study_figures` would write.
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    buf = io.BytesIO()
    _draw_to(lambda: plot_open_loop(experiment, reference, open_loop), buf)
    return {"fig2_open_loop.png": buf.getvalue()}


def _draw_to(draw: Any, path: Any) -> None:
    """Draw one figure and write it as PNG (a path: atomically; or a binary file object), then close it."""
    import matplotlib.pyplot as plt

    from ..io import atomic_write

    axs = draw()
    fig = np.asarray(axs).flat[0].figure
    try:
        fig.tight_layout()
        # tight_layout leaves a placeholder layout engine, for which savefig lays the whole figure
        # out once more (text, ticks, the legends' "best" places) before its own draw; the layout is
        # done: without an engine the same pixels come out of one draw fewer (measured: same bytes)
        fig.set_layout_engine(None)
        if isinstance(path, Path):
            atomic_write(path, lambda p: fig.savefig(p, dpi=110, format="png"))
        else:
            fig.savefig(path, dpi=110, format="png")
    finally:
        plt.close(fig)


def _fork_drawing(drawings: list[tuple[str, str, Any]], out: Path) -> int:
    """Fork a child that draws ``drawings`` into ``out`` and exits; returns its pid (-1: no fork).

    The child only draws and writes files, then leaves by ``os._exit`` (no interpreter clean-up
    of the parent's state); any failure is its exit status, and the parent draws again.
    """
    import matplotlib.pyplot as plt  # imported before the fork: the child inherits it

    del plt
    try:
        pid = os.fork()
    except OSError:
        return -1
    if pid == 0:  # pragma: no cover - runs in the child
        code = 0
        try:
            for name, _, draw in drawings:
                _draw_to(draw, out / name)
        except Exception:  # noqa: BLE001 - the parent draws it again and raises it there
            code = 1
        finally:
            os._exit(code)
    return pid
