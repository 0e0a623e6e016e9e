"""Per-input actuator metrics of a sampled trajectory: time at a limit, travel, peak rate, high-frequency share.

Control effort (the integral of ``||u||_1``) does not tell a valve that chatters from one that
holds still at the same mean opening. These metrics do, input by input, from the applied input
``u`` at the samples:

- **time at a limit**: the share of the samples at which the input is at (or beyond) its lower or
  upper limit, within ``tol`` of the range's span;
- **travel**: the total variation ``sum_k |u[k+1] - u[k]|`` [input units], the distance the
  actuator moves;
- **peak rate**: ``max_k |u[k+1] - u[k]| / (t[k+1] - t[k])`` [input units / s];
- **high-frequency share**: the share of the input's power above ``f_cut`` (0.05 Hz): the one-sided
  periodogram (no window, ``scipy.signal.periodogram``) of the linearly detrended input, summed over
  the frequencies strictly above ``f_cut`` and divided by its sum over all frequencies above 0. It
  needs a uniform sample period; a constant (or linear) input has no power and a share of 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..models.actuators import Actuators

__all__ = [
    "ActuatorMetrics",
    "actuator_metrics",
    "time_at_limit",
    "travel",
    "peak_rate",
    "hf_share",
    "HF_CUTOFF_HZ",
]

#: Frequency above which an input's power counts as high-frequency [Hz] (a 20 s period: the GHX's
#: thermal dynamics are far slower, so power up there is chatter, not tracking).
HF_CUTOFF_HZ = 0.05


def _inputs(u: Any) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    if u.ndim != 2 or u.shape[0] < 2:
        raise ValidationError(f"actuator metrics: expected inputs of shape (N, m) with N >= 2, got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValidationError("actuator metrics: the inputs contain non-finite values")
    return u


def _times(t: Any, n: int) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.shape != (n,) or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValidationError(f"actuator metrics: t must be a finite, strictly increasing vector of {n} times")
    return t


def time_at_limit(u: Any, lower: Any, upper: Any, tol: float = 1e-6) -> np.ndarray:
    """Share of the samples at which each input is at or beyond one of its limits.

    Parameters
    ----------
    u : array_like, shape (N, m)
        Inputs at the samples.
    lower, upper : array_like, shape (m,)
        Limits (an infinite side is never reached).
    tol : float
        Relative slack: within ``tol * (upper - lower)`` of a limit counts as at it (``tol``
        absolute where the span is infinite).

    Returns
    -------
    ndarray, shape (m,)
        Fractions in [0, 1].
    """
    u = _inputs(u)
    lower = np.broadcast_to(np.asarray(lower, float), (u.shape[1],))
    upper = np.broadcast_to(np.asarray(upper, float), (u.shape[1],))
    span = upper - lower
    slack = np.where(np.isfinite(span), tol * span, tol)
    at = (u <= lower + slack) | (u >= upper - slack)
    return at.mean(axis=0)


def travel(u: Any) -> np.ndarray:
    """Total variation ``sum_k |u[k+1] - u[k]|`` of each input [input units], shape (m,)."""
    return np.abs(np.diff(_inputs(u), axis=0)).sum(axis=0)


def peak_rate(t: Any, u: Any) -> np.ndarray:
    """Largest ``|u[k+1] - u[k]| / (t[k+1] - t[k])`` of each input [input units / s], shape (m,)."""
    u = _inputs(u)
    t = _times(t, u.shape[0])
    return (np.abs(np.diff(u, axis=0)) / np.diff(t)[:, None]).max(axis=0)


def hf_share(t: Any, u: Any, f_cut: float = HF_CUTOFF_HZ) -> np.ndarray:
    """Share of each input's power above ``f_cut``: one-sided periodogram of the linearly detrended input.

    Parameters
    ----------
    t : array_like, shape (N,)
        Uniform sample times [s] (relative spread of the period at most 1e-6).
    u : array_like, shape (N, m)
        Inputs at the samples.
    f_cut : float
        Cut-off frequency [Hz]; bins strictly above it count as high-frequency.

    Returns
    -------
    ndarray, shape (m,)
        ``sum P(f > f_cut) / sum P(f > 0)``, 0 for an input without power after detrending.
    """
    u = _inputs(u)
    t = _times(t, u.shape[0])
    dt = np.diff(t)
    if dt.max() - dt.min() > 1e-6 * dt.mean():
        raise ValidationError("hf_share: the periodogram needs a uniform sample period; resample the input first")
    # scipy.signal.periodogram(u, window="boxcar", detrend="linear", scaling="spectrum") written out:
    # the least-squares line removed in closed form (scipy fits it by an SVD per call), then the
    # squared modulus of the real FFT, doubled in the bins the one-sided spectrum folds
    N = u.shape[0]
    k = np.arange(N, dtype=float)
    k -= k.mean()
    d = u - u.mean(axis=0)
    d -= k[:, None] * ((k[:, None] * d).sum(axis=0) / (k * k).sum())  # sums, not BLAS: no thread pool to wake
    X = np.fft.rfft(d, axis=0)
    p = (X.real * X.real + X.imag * X.imag) / float(N) ** 2  # not abs(): its SIMD and scalar loops differ
    p[1:N // 2 + (N % 2)] *= 2.0  # every bin but 0 and, for an even N, the Nyquist bin
    f = np.fft.rfftfreq(N, 1.0 / (1.0 / dt.mean()))  # periodogram's frequencies, fs = 1 / dt
    pos = f > 0
    total = p[pos].sum(axis=0)
    high = p[f > f_cut].sum(axis=0)
    scale = np.maximum(np.abs(u).max(axis=0), 1e-300) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 1e-24 * scale, high / total, 0.0)  # rounding-level power counts as none
    return share


@dataclass(frozen=True)
class ActuatorMetrics:
    """Actuator metrics of one trajectory, one entry per input.

    Attributes
    ----------
    names : tuple of str
        Input names.
    time_at_limit, travel, peak_rate, hf_share : ndarray, shape (m,)
        See the module docstring.
    u_min, u_max : ndarray, shape (m,)
        Smallest and largest input [input units].
    f_cut : float
        Cut-off of ``hf_share`` [Hz].
    """

    names: tuple[str, ...]
    time_at_limit: np.ndarray
    travel: np.ndarray
    peak_rate: np.ndarray
    hf_share: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    f_cut: float = HF_CUTOFF_HZ

    def to_dict(self) -> dict[str, Any]:
        """``{name: {"time_at_limit", "travel", "peak_rate", "hf_share", "u_min", "u_max"}}``."""
        keys = ("time_at_limit", "travel", "peak_rate", "hf_share", "u_min", "u_max")
        return {name: {k: float(getattr(self, k)[i]) for k in keys} for i, name in enumerate(self.names)}


def actuator_metrics(
    t: Any,
    u: Any,
    actuators: Actuators | None = None,
    *,
    names: tuple[str, ...] | None = None,
    f_cut: float = HF_CUTOFF_HZ,
    tol: float = 1e-6,
) -> ActuatorMetrics:
    """All per-input actuator metrics of a sampled trajectory.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s] (uniform, for ``hf_share``).
    u : array_like, shape (N, m)
        Applied inputs at the samples.
    actuators : Actuators, optional
        The limits for ``time_at_limit`` (none: the time at a limit is 0).
    names : tuple of str, optional
        Input names (default: the actuators' names, else ``u0..``).
    f_cut : float
        Cut-off of the high-frequency share [Hz].
    tol : float
        Relative slack of ``time_at_limit``.
    """
    u = _inputs(u)
    m = u.shape[1]
    act = actuators if actuators is not None else Actuators.unlimited(m)
    if act.n_inputs != m:
        raise ValidationError(f"actuator metrics: {m} inputs but actuators for {act.n_inputs}")
    if names is None:
        names = act.names or tuple(f"u{i}" for i in range(m))
    return ActuatorMetrics(
        names=tuple(names),
        time_at_limit=time_at_limit(u, act.lower, act.upper, tol),
        travel=travel(u),
        peak_rate=peak_rate(t, u),
        hf_share=hf_share(t, u, f_cut),
        u_min=u.min(axis=0),
        u_max=u.max(axis=0),
        f_cut=float(f_cut),
    )
