"""Result objects: a run's trajectories and metrics, with CSV/pandas export and plots.

Plot methods take ``ax=`` and return the matplotlib handles; they never call ``plt.show()``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..io import atomic_write
from ..laws.registry import LAWS
from ..validation import unique_names
from .metrics import Metrics

__all__ = ["SimulationResult", "BatchResult", "envelope", "PLOT_BINS"]

#: Bins of :func:`envelope` for plotted time series: more than the pixel columns of any axes the
#: package draws (at most ~900 at its sizes and 110 dpi), so the drawn line is the same.
PLOT_BINS = 1000


def envelope(t: np.ndarray, y: np.ndarray, bins: int = PLOT_BINS) -> tuple[np.ndarray, np.ndarray]:
    """The samples of ``y(t)`` a plot of ``bins`` pixel columns can show: each bin's min and max.

    A line drawn through them covers the same pixels as the full series when ``bins`` is at
    least the axes' width in pixels, and matplotlib's later steps (legend placement, layout,
    drawing) cost in proportion to the points. Short series are returned unchanged.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Times [s].
    y : ndarray, shape (N,)
        Values.
    bins : int
        Number of bins.

    Returns
    -------
    t, y : ndarray
        The first and last sample and each bin's extremes, in time order.
    """
    t, y = np.asarray(t), np.asarray(y)
    N = t.size
    if N <= 2 * bins:
        return t, y
    size = -(-N // bins)
    yp = np.pad(y, (0, bins * size - N), mode="edge").reshape(bins, size)
    start = np.arange(bins) * size
    keep = np.concatenate([[0, N - 1], start + yp.argmin(axis=1), start + yp.argmax(axis=1)])
    keep = np.unique(np.minimum(keep, N - 1))
    return t[keep], y[keep]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Trajectories of one closed-loop run at the sample times.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Time [s].
    x, x_r, target : ndarray, shape (N, n)
        Plant state, reference-model state, and the target the metrics use (``x_ref``).
    u : ndarray, shape (N, m)
        Control input.
    theta : ndarray, shape (N, m, q)
        Parameter estimates over the blocks ``[r, phi, x, bias]``.
    metrics : Metrics
        MAE, ITAE, control effort and CPU time.
    """

    t: np.ndarray
    x: np.ndarray
    x_r: np.ndarray
    target: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    metrics: Metrics
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    theta_labels: tuple[str, ...] = ()
    theta_ideal: np.ndarray | None = None
    controller: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def columns(self) -> dict[str, np.ndarray]:
        """Named columns: ``t``, states, ``*_r``, ``*_ref``, inputs and ``Theta[u<i>;<regressor>]``.

        Raises
        ------
        ValidationError
            Two columns would have the same name (a state named like an input, say).
        """
        cols: list[tuple[str, np.ndarray]] = [("t", self.t)]
        cols += [(s, self.x[:, j]) for j, s in enumerate(self.state_names)]
        cols += [(f"{s}_r", self.x_r[:, j]) for j, s in enumerate(self.state_names)]
        cols += [(f"{s}_ref", self.target[:, j]) for j, s in enumerate(self.state_names)]
        cols += [(s, self.u[:, j]) for j, s in enumerate(self.input_names)]
        flat = self.theta.reshape(self.t.size, -1)
        labels = self.theta_labels or tuple(f"Theta{k}" for k in range(flat.shape[1]))
        if len(labels) != flat.shape[1]:
            raise ValidationError(f"the result has {flat.shape[1]} gains but {len(labels)} gain labels")
        cols += [(lab, flat[:, k]) for k, lab in enumerate(labels)]
        prefixes = tuple(law.output_prefix for law in LAWS if law.outputs)
        for key, v in self.extra.items():  # the added laws' outputs, under their declared prefixes
            if key.startswith(prefixes):
                v = np.asarray(v).reshape(self.t.size, -1)
                cols += [(key if v.shape[1] == 1 else f"{key}{j}", v[:, j]) for j in range(v.shape[1])]
        unique_names("the result's columns", [name for name, _ in cols])
        return dict(cols)

    def to_pandas(self) -> Any:
        """A :class:`pandas.DataFrame` of :meth:`columns` (needs pandas)."""
        import pandas as pd  # optional dependency

        return pd.DataFrame(self.columns())

    def to_csv(self, path: str | PathLike[str]) -> None:
        """Write :meth:`columns` to a CSV file (atomically)."""
        cols = self.columns()
        data = np.column_stack(list(cols.values()))

        def write(tmp: str) -> None:
            np.savetxt(tmp, data, delimiter=",", header=",".join(cols), comments="", fmt="%.10g")

        atomic_write(path, write)

    def plot(self, ax: Any = None, *, label: str | None = None, show_target: bool = True) -> list[Any]:
        """Plot each state (and its target) against time.

        Parameters
        ----------
        ax : sequence of matplotlib Axes, optional
            One axis per state; a new figure if omitted.
        label : str, optional
            Legend label of this run (the controller name by default).

        Returns
        -------
        list
            The axes used.
        """
        return self._plot_columns(ax, self.x, self.state_names, label or self.controller or "plant",
                                  self.target if show_target else None)

    def plot_inputs(self, ax: Any = None, *, label: str | None = None) -> list[Any]:
        """Plot each control input against time; returns the axes."""
        return self._plot_columns(ax, self.u, self.input_names, label or self.controller, None)

    def _plot_columns(self, ax: Any, values: np.ndarray, names: tuple[str, ...], label: str,
                      target: np.ndarray | None) -> list[Any]:
        """One axis per column of ``values`` against time (a new figure when ``ax`` is None)."""
        import matplotlib.pyplot as plt

        k = values.shape[1]
        if ax is None:
            _, ax = plt.subplots(k, 1, sharex=True, figsize=(8, 2.5 * k), squeeze=False)
            ax = list(ax[:, 0])
        ax = list(np.atleast_1d(ax))
        for j in range(k):
            if target is not None:
                ax[j].plot(*envelope(self.t, target[:, j]), "k--", lw=1.0, label="target")
            ax[j].plot(*envelope(self.t, values[:, j]), lw=1.1, label=label)
            ax[j].set_ylabel(names[j])
            ax[j].legend(loc="best", fontsize=8)
        ax[-1].set_xlabel("time [s]")
        return ax

    def plot_parameters(self, ax: Any = None, *, ideal: bool = True) -> Any:
        """Plot the adapting parameter estimates (and their ideal values, dashed); returns the axis."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(8, 4))
        flat = self.theta.reshape(self.t.size, -1)
        moving = np.flatnonzero(np.ptp(flat, axis=0) > 0)
        labels = self.theta_labels or tuple(f"Theta{k}" for k in range(flat.shape[1]))
        ideal_flat = None if self.theta_ideal is None else np.asarray(self.theta_ideal).reshape(-1)
        for k in moving:
            (line,) = ax.plot(*envelope(self.t, flat[:, k]), lw=1.0, label=labels[k])
            if ideal and ideal_flat is not None and np.isfinite(ideal_flat[k]):
                ax.axhline(ideal_flat[k], color=line.get_color(), ls="--", lw=0.8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("estimate")
        if len(moving):
            ax.legend(loc="best", fontsize=6, ncol=2)
        return ax


@dataclass(frozen=True, eq=False)
class BatchResult:
    """Metrics (and optionally trajectories) of a batch of runs.

    Attributes
    ----------
    metrics : list of Metrics
        One per run (for a diverged run: the metrics up to the divergence).
    diverged : ndarray of bool, shape (b,)
        Runs that diverged.
    divergence_time : ndarray, shape (b,)
        When [s] (NaN for runs that did not).
    causes : list of str
        Why, for diverged runs.
    runs : list of SimulationResult, optional
        Trajectories, when kept.
    cpu_s : float
        CPU seconds for the whole batch.
    """

    metrics: list[Metrics]
    diverged: np.ndarray
    divergence_time: np.ndarray
    causes: list[str]
    runs: list[SimulationResult] | None
    cpu_s: float
