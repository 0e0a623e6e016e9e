"""Tracking and effort metrics of spec section 4, accumulated sample by sample.

Per state, against the target at the samples: ``MAE = mean |e|``, ``ITAE = trapezoid of t |e| dt``;
control effort ``CE = trapezoid of ||u||_1 dt`` (and ``||u||_2``). Normalised metrics divide by
the same metric of a baseline run (the paper: LQR on the nominal model).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._lazy import njit
from .equations import ACC_SIZE, O_TG, O_U, W_SIZE, acc_layout, accumulate, layout


@functools.lru_cache(maxsize=64)
def _frozen_layout(n: int, m: int, p: int, pp: int, k: int) -> np.ndarray:
    """:func:`~adaptive_ies.simulation.equations.layout` of these sizes, read-only, computed once a process."""
    out = layout(n, m, p, pp, k)
    out.flags.writeable = False
    return out


def cached_layout(n: int, m: int, p: int, pp: int, k: int) -> np.ndarray:
    """A copy of :func:`~adaptive_ies.simulation.equations.layout` ``(n, m, p, pp, k)`` (no law's blocks),
    computed once a process: the sampled loop's plant and metrics ask for the same few at every run."""
    return _frozen_layout(int(n), int(m), int(p), int(pp), int(k)).copy()

__all__ = ["Metrics", "MetricAccumulator", "compute_metrics"]


@dataclass(frozen=True)
class Metrics:
    """Metrics of one run.

    Attributes
    ----------
    mae : ndarray, shape (n,)
        Mean absolute tracking error per state [state units].
    itae : ndarray, shape (n,)
        Integral of time-weighted absolute error per state [state units s^2].
    ce_l1, ce_l2 : float
        Control effort, integral of ``||u||_1`` and ``||u||_2`` [input units s].
    cpu_s : float
        Process CPU time spent on the run [s] (a batch's time shared equally).
    duration_s : float
        Simulated time [s].
    """

    mae: np.ndarray
    itae: np.ndarray
    ce_l1: float
    ce_l2: float
    cpu_s: float = float("nan")
    duration_s: float = float("nan")

    @property
    def cpu_s_per_physical_s(self) -> float:
        """CPU seconds per simulated second."""
        return self.cpu_s / self.duration_s if self.duration_s > 0 else float("nan")

    def normalised(self, baseline: "Metrics") -> dict[str, Any]:
        """``nmae``, ``nitae`` (per state) and ``nce`` (from ``ce_l1``) relative to ``baseline``;
        None where the baseline's figure is zero (a ratio to nothing is not a number to report)."""
        def ratio(a: Any, b: Any) -> list[float | None]:
            return [None if bb == 0 else float(aa / bb) for aa, bb in zip(np.ravel(a), np.ravel(b))]

        return {"nmae": ratio(self.mae, baseline.mae), "nitae": ratio(self.itae, baseline.itae),
                "nce": ratio([self.ce_l1], [baseline.ce_l1])[0]}

    def to_dict(self, baseline: "Metrics | None" = None) -> dict[str, Any]:
        """JSON-ready mapping; with ``baseline``, the normalised metrics too."""
        d = {
            "mae": np.asarray(self.mae).tolist(),
            "itae": np.asarray(self.itae).tolist(),
            "ce_l1": float(self.ce_l1),
            "ce_l2": float(self.ce_l2),
            "cpu_s": float(self.cpu_s),
            "cpu_s_per_physical_s": float(self.cpu_s_per_physical_s),
        }
        if baseline is not None:
            d.update(self.normalised(baseline))
        return d


class MetricAccumulator:
    """Streams the metrics of a batch: feed it each sample, read the result at the end.

    Memory is O(batch), whatever the number of samples. The arithmetic is
    :func:`adaptive_ies.simulation.equations.accumulate`, as in the compiled simulators.
    """

    def __init__(self, batch: int, n: int):
        self.count = 0
        self.n, self._m = n, None
        self._acc: np.ndarray | None = None
        self._t_prev = 0.0
        self._batch = batch

    def _setup(self, m: int) -> None:
        self._m = m
        self._I = cached_layout(self.n, m, 0, 0, 0)
        # read-only, as the compiled drivers' constant layout: the same argument types, so
        # accumulate compiled for the simulation serves here too (no third compile of it)
        self._I.flags.writeable = False
        self._W = np.zeros(int(self._I[W_SIZE]))
        self._acc = np.zeros((self._batch, ACC_SIZE(self.n, m)))
        self._lay = acc_layout(self.n, m)

    def add(self, t: float, e: np.ndarray, u: np.ndarray) -> None:
        """Add one sample: time [s], errors ``(b, n)``, inputs ``(b, m)``."""
        self.add_series(np.array([float(t)]), np.asarray(e, dtype=float)[None], np.asarray(u, dtype=float)[None])

    def add_series(self, t: np.ndarray, e: np.ndarray, u: np.ndarray) -> None:
        """Add consecutive samples at once: times ``(S,)`` [s], errors ``(S, b, n)``, inputs ``(S, b, m)``."""
        t = np.ascontiguousarray(t, dtype=float)
        e = np.ascontiguousarray(e, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        if t.size == 0:
            return
        if self._acc is None:
            self._setup(u.shape[2])
        _add(self._acc, self.count, t, self._t_prev if self.count else float(t[0]), e, u, self._I, self._W)
        self.count += t.size
        self._t_prev = float(t[-1])

    def buffers(self, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(acc, I, W)`` for a compiled loop that adds every sample itself with :func:`add_sample`
        (from the first sample; then call :meth:`mark`): the accumulator (b, ...), its layout and
        work vector."""
        if self._acc is None:
            self._setup(m)
        return self._acc, self._I, self._W

    def mark(self, t: np.ndarray) -> None:
        """Record that the samples at times ``t`` [s] were added through :meth:`buffers`."""
        self.count += int(np.size(t))
        self._t_prev = float(t[-1])

    @property
    def abs_sum(self) -> np.ndarray:
        """``sum |e|`` per run and state."""
        return self._acc[:, self._lay["abs_sum"]]

    @property
    def itae(self) -> np.ndarray:
        """ITAE per run and state [state units s^2]."""
        return self._acc[:, self._lay["itae"]]

    @property
    def ce1(self) -> np.ndarray:
        """Trapezoid of ``||u||_1`` per run."""
        return self._acc[:, self._lay["ce"]][:, 0]

    @property
    def ce2(self) -> np.ndarray:
        """Trapezoid of ``||u||_2`` per run."""
        return self._acc[:, self._lay["ce"]][:, 1]

    def result(self, i: int, cpu_s: float = float("nan"), duration_s: float = float("nan")) -> Metrics:
        """The metrics of run ``i``."""
        return Metrics(self.abs_sum[i] / max(self.count, 1), self.itae[i].copy(), float(self.ce1[i]),
                       float(self.ce2[i]), cpu_s, duration_s)


@njit(cache=True, no_cfunc_wrapper=True)
def add_sample(acc, k, t, t_prev, e, u, I, W):
    """Sample ``k`` of one run: time ``t`` [s] (the previous sample's ``t_prev``), error ``e`` (n,) (the
    target is zero), input ``u`` (m,) into the run's accumulator row ``acc`` (the compiled sampled loop
    calls it per sample on whole rows, so it makes no view of a batch per sample)."""
    for j in range(e.shape[0]):
        W[I[O_TG] + j] = 0.0
    for a in range(u.shape[0]):
        W[I[O_U] + a] = u[a]
    accumulate(acc, k, t, t_prev, e, 0, W, I)


@njit(cache=True, no_cfunc_wrapper=True)
def _add(acc, k0, t, t_prev, e, u, I, W):
    """Samples ``k0, k0 + 1, ...`` of every run: ``t`` (S,), errors ``e`` (S, b, n) (the target is
    zero), inputs ``u`` (S, b, m); ``t_prev`` is the time of the sample before ``t[0]``."""
    for s in range(t.shape[0]):
        tp = t_prev if s == 0 else t[s - 1]
        for i in range(e.shape[1]):
            add_sample(acc[i], k0 + s, t[s], tp, e[s, i], u[s, i], I, W)


def compute_metrics(t: np.ndarray, x: np.ndarray, target: np.ndarray, u: np.ndarray,
                    cpu_s: float = float("nan")) -> Metrics:
    """Metrics of one sampled trajectory (the batch-free form of :class:`MetricAccumulator`).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Time [s].
    x, target : ndarray, shape (N, n)
        States and their target.
    u : ndarray, shape (N, m)
        Inputs.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(x, dtype=float) - np.asarray(target, dtype=float)
    acc = MetricAccumulator(1, e.shape[1])
    acc.add_series(t, e[:, None], np.asarray(u, dtype=float)[:, None])
    return acc.result(0, cpu_s, float(t[-1] - t[0]))
