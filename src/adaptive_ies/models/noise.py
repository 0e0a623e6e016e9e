"""Measurement noise with the spectrum measured on an experiment (issue 22, item 4).

The noise of each measured state is what the Savitzky-Golay reference (spec section 3) leaves of
it: ``r_i = x_i - savgol(x_i)``. :func:`estimate_noise` fits one autoregressive model per state to
that residual,

    r_k = a_1 r_{k-1} + ... + a_p r_{k-p} + e_k,   e_k ~ N(0, s^2) white,

and :meth:`NoiseModel.sample` draws noise with the same spectrum from a seeded
:class:`numpy.random.Generator`.

Why an AR model, not a Welch PSD shaped onto white noise: on the real experiment the residual is
mostly slow (lag-1 autocorrelation 0.999, the filter's own smoothing error) with a small white
floor, so its spectrum spans four decades over the band; an AR model of low order carries both the
slow part and the floor with a handful of numbers, gives the spectrum, the variance and a
generator in closed form (a recursive filter started in its stationary distribution, so a draw has
no start-up transient), and its order is chosen from the data (BIC). A PSD shaped by FFT would need
the segment length as a further choice and gives periodic draws of one fixed length.

The states are modelled as independent (one model each), which is what "noise per state" asks.
That is a simplification the data do not support fully: on the real experiment the two residuals'
correlation is -0.84 (the filter lags both states at the same valve strokes, so its smoothing errors
move together); :func:`estimate_noise_details` reports it (``cross_correlation``). A vector AR model
would carry it; it is not built.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import DataError, ValidationError
from .data import Experiment, savgol_reference

__all__ = ["MAX_ORDER", "NoiseModel", "estimate_noise", "estimate_noise_details", "fit_ar"]

#: The largest AR order :func:`estimate_noise` considers. On the real experiment BIC has its minimum
#: at order 10 for both states (orders 8 and 12 give spectra within 25 % of it at every frequency);
#: on the embedded synthetic data (white noise over the filter's slow smoothing error) BIC keeps
#: falling slowly up to 16, and the cap keeps the model small.
MAX_ORDER = 12


@dataclass(frozen=True, eq=False)
class NoiseModel:
    """Independent autoregressive noise per state, sampled every ``dt``.

    Attributes
    ----------
    ar : tuple of ndarray
        Per state ``i`` the coefficients ``(a_1, ..., a_p)`` of ``r_k = sum_j a_j r_{k-j} + e_k``.
    innovation_std : ndarray (n,)
        Standard deviation ``s_i`` of the white innovation ``e_k`` [state units].
    dt : float
        Sample period [s].
    source : str
        Where the model was estimated (the experiment's label), or how it was made.
    state_names : tuple of str
        The states' names.
    residual_std : ndarray (n,), optional
        The standard deviation of the residual it was fitted to (for comparison with :attr:`std`).
    """

    ar: tuple[np.ndarray, ...]
    innovation_std: np.ndarray
    dt: float = 1.0
    source: str = ""
    state_names: tuple[str, ...] = ()
    residual_std: np.ndarray | None = None

    def __post_init__(self) -> None:
        ar = tuple(np.atleast_1d(np.asarray(a, dtype=float)) for a in self.ar)
        s = np.atleast_1d(np.asarray(self.innovation_std, dtype=float))
        if not ar or s.shape != (len(ar),):
            raise ValidationError(f"NoiseModel: give one AR coefficient vector and one innovation_std per state "
                                  f"({len(ar)} vectors, innovation_std of shape {s.shape})")
        if not (np.all(np.isfinite(s)) and np.all(s >= 0)):
            raise ValidationError(f"NoiseModel: innovation_std must be finite and >= 0, got {s.tolist()}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValidationError(f"NoiseModel: dt must be a positive number of seconds, got {self.dt}")
        for i, a in enumerate(ar):
            if a.ndim != 1 or not np.all(np.isfinite(a)):
                raise ValidationError(f"NoiseModel: the AR coefficients of state {i} must be a finite vector")
            if _spectral_radius(a) >= 1.0:
                raise ValidationError(f"NoiseModel: the AR model of state {i} is not stationary (a root of "
                                      f"1 - sum a_j z^-j lies on or outside the unit circle); refit it")
        object.__setattr__(self, "ar", ar)
        object.__setattr__(self, "innovation_std", s)
        names = tuple(self.state_names) or tuple(f"x{i}" for i in range(len(ar)))
        object.__setattr__(self, "state_names", names)
        if self.residual_std is not None:
            object.__setattr__(self, "residual_std", np.asarray(self.residual_std, dtype=float))

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return len(self.ar)

    @property
    def orders(self) -> tuple[int, ...]:
        """The AR order of each state."""
        return tuple(a.size for a in self.ar)

    @property
    def std(self) -> np.ndarray:
        """The stationary standard deviation of each state's noise [state units]."""
        return np.sqrt(np.array([_stationary_cov(a, s)[0, 0] for a, s in zip(self.ar, self.innovation_std)]))

    def psd(self, f: Any) -> np.ndarray:
        """One-sided power spectral density at the frequencies ``f`` (F,) [Hz] -> (F, n) [units^2/Hz].

        ``S(f) = 2 dt s^2 / |1 - sum_j a_j exp(-2 pi i f j dt)|^2`` (``f`` in ``(0, 1 / (2 dt))``; the
        factor 2 folds the negative frequencies in, as :func:`scipy.signal.welch` does).
        """
        f = np.atleast_1d(np.asarray(f, dtype=float))
        out = np.empty((f.size, self.n_states))
        for i, (a, s) in enumerate(zip(self.ar, self.innovation_std)):
            z = np.exp(-2j * np.pi * np.outer(f * self.dt, np.arange(1, a.size + 1)))
            out[:, i] = 2.0 * self.dt * s ** 2 / np.abs(1.0 - z @ a) ** 2
        return out

    def sample(self, n_samples: int, rng: np.random.Generator, runs: int | None = None) -> np.ndarray:
        """Draw noise at ``n_samples`` samples: (n_samples, n), or (runs, n_samples, n) with ``runs``.

        Each state's recursion starts from a draw of its stationary distribution, so the noise is
        stationary from the first sample (no start-up transient). Same generator state, same bytes.

        Parameters
        ----------
        n_samples : int
            Samples to draw (>= 1).
        rng : numpy.random.Generator
            The seeded generator.
        runs : int, optional
            Independent draws (a leading axis).
        """
        from scipy.signal import lfilter, lfiltic  # imported when used: scipy.signal slows the package's import

        if not isinstance(rng, np.random.Generator):
            raise ValidationError(f"NoiseModel.sample: rng must be a numpy.random.Generator "
                                  f"(numpy.random.default_rng(seed)), got {type(rng).__name__}")
        n_samples = int(n_samples)
        if n_samples < 1 or (runs is not None and int(runs) < 1):
            raise ValidationError(f"NoiseModel.sample: n_samples and runs must be >= 1, got {n_samples}, {runs}")
        b = 1 if runs is None else int(runs)
        out = np.empty((b, n_samples, self.n_states))
        for i, (a, s) in enumerate(zip(self.ar, self.innovation_std)):
            if s == 0.0:
                out[:, :, i] = 0.0
                continue
            den = np.concatenate([[1.0], -a])
            L = np.linalg.cholesky(_stationary_cov(a, s))
            for r in range(b):
                past = L @ rng.standard_normal(a.size)  # (r_{-1}, ..., r_{-p}) in the stationary law
                e = s * rng.standard_normal(n_samples)
                out[r, :, i] = lfilter([1.0], den, e, zi=lfiltic([1.0], den, past))[0]
        return out[0] if runs is None else out

    def scaled(self, factor: float) -> "NoiseModel":
        """The same spectrum times ``factor**2`` (the noise times ``factor``)."""
        factor = float(factor)
        if not (np.isfinite(factor) and factor >= 0):
            raise ValidationError(f"NoiseModel.scaled: factor must be a finite number >= 0, got {factor}")
        return NoiseModel(self.ar, self.innovation_std * factor, self.dt, f"{self.source} (x {factor:g})",
                          self.state_names, None if self.residual_std is None else self.residual_std * factor)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary: per state the order, coefficients, innovation and stationary std."""
        std = self.std
        states = {}
        for i, name in enumerate(self.state_names):
            states[name] = {"order": int(self.ar[i].size), "ar": self.ar[i].tolist(),
                            "innovation_std": float(self.innovation_std[i]), "std": float(std[i]),
                            **({"residual_std": float(self.residual_std[i])} if self.residual_std is not None else {})}
        return {"model": "AR(p) per state, order by BIC", "dt": self.dt, "source": self.source, "states": states}


def _spectral_radius(a: np.ndarray) -> float:
    return float(np.max(np.abs(np.roots(np.concatenate([[1.0], -a]))))) if a.size else 0.0


def _companion(a: np.ndarray) -> np.ndarray:
    p = a.size
    F = np.zeros((p, p))
    F[0] = a
    F[1:, :-1] = np.eye(p - 1)
    return F


def _stationary_cov(a: np.ndarray, s: float) -> np.ndarray:
    """Stationary covariance of ``(r_k, ..., r_{k-p+1})``: ``P = F P F^T + s^2 e_1 e_1^T``."""
    from scipy.linalg import solve_discrete_lyapunov

    Q = np.zeros((a.size, a.size))
    Q[0, 0] = s ** 2
    P = solve_discrete_lyapunov(_companion(a), Q)
    return 0.5 * (P + P.T)


def fit_ar(r: Any, max_order: int = MAX_ORDER) -> tuple[np.ndarray, float, dict[str, Any]]:
    """Fit an AR model to one zero-mean series ``r`` by least squares, the order by BIC.

    For each order ``p = 1 .. max_order`` the conditional least-squares fit on the same samples
    (the first ``max_order`` are the lags of all), ``BIC = N log s^2 + p log N``; an order whose
    fit is not stationary is skipped (the Yule-Walker fit replaces it, which always is).

    Parameters
    ----------
    r : array_like (N,)
        The series [units]; its mean is removed.
    max_order : int
        The largest order considered.

    Returns
    -------
    a : ndarray (p,)
    s : float
        The innovation's standard deviation [units].
    info : dict
        ``order``, ``bic`` per order, ``method`` (``"least_squares"`` or ``"yule_walker"``).
    """
    y = np.asarray(r, dtype=float).ravel()
    max_order = int(max_order)
    if max_order < 1:
        raise ValidationError(f"fit_ar: max_order must be >= 1, got {max_order}")
    if y.size < 10 * max_order or not np.all(np.isfinite(y)):
        raise DataError(f"fit_ar: need at least {10 * max_order} finite samples for order up to {max_order}, "
                        f"got {y.size}")
    y = y - y.mean()
    if not np.any(y):
        return np.zeros(1), 0.0, {"order": 1, "bic": [], "method": "zero"}
    P = max_order
    Y = y[P:]
    lags = np.column_stack([y[P - j:y.size - j] for j in range(1, P + 1)])
    best: tuple[float, np.ndarray, float, str] | None = None
    bics = []
    for p in range(1, P + 1):
        a, *_ = np.linalg.lstsq(lags[:, :p], Y, rcond=None)
        method = "least_squares"
        if _spectral_radius(a) >= 1.0:
            a, method = _yule_walker(y, p), "yule_walker"
        s2 = float(np.mean((Y - lags[:, :p] @ a) ** 2))
        bic = Y.size * np.log(max(s2, 1e-300)) + p * np.log(Y.size)
        bics.append(float(bic))
        if best is None or bic < best[0]:
            best = (bic, a, s2, method)
    assert best is not None
    _, a, s2, method = best
    return a, float(np.sqrt(s2)), {"order": int(a.size), "bic": bics, "method": method}


def _yule_walker(y: np.ndarray, p: int) -> np.ndarray:
    from scipy.linalg import solve_toeplitz

    c = np.array([y[:y.size - k] @ y[k:] for k in range(p + 1)]) / y.size
    return solve_toeplitz(c[:p], c[1:])


def estimate_noise(experiment: Experiment, *, window: int = 501, polyorder: int = 2, max_order: int = MAX_ORDER,
                   state_names: Sequence[str] | None = None) -> NoiseModel:
    """The measurement noise of each state of ``experiment``: an AR model of ``x - savgol(x)``.

    Works on any experiment: on the real TEDS file it measures the real sensors' residual; on the
    embedded synthetic experiment (the default without data) it measures that experiment's seeded
    noise plus the same filter's smoothing error, and the model's ``source`` says it is synthetic.

    Parameters
    ----------
    experiment : Experiment
        Measured states ``x`` at a uniform period.
    window, polyorder : int
        The Savitzky-Golay reference's (spec section 3: 501 and 2).
    max_order : int
        The largest AR order (:data:`MAX_ORDER`).
    state_names : sequence of str, optional
        Names for the states (``x0, x1, ...`` if omitted).

    Returns
    -------
    NoiseModel
        With ``residual_std`` the residual's sample standard deviation (the fits' BIC and the
        residuals' correlations: :func:`estimate_noise_details`).
    """
    model, _ = estimate_noise_details(experiment, window=window, polyorder=polyorder, max_order=max_order,
                                      state_names=state_names)
    return model


def estimate_noise_details(experiment: Experiment, *, window: int = 501, polyorder: int = 2,
                           max_order: int = MAX_ORDER,
                           state_names: Sequence[str] | None = None) -> tuple[NoiseModel, dict[str, Any]]:
    """:func:`estimate_noise` and what it measured: per state the fit's ``info`` (:func:`fit_ar`), the
    residual's lag-1 autocorrelation and the residuals' ``cross_correlation`` matrix."""
    if not isinstance(experiment, Experiment):
        raise ValidationError(f"estimate_noise: expected an Experiment, got {type(experiment).__name__}")
    dt = np.diff(experiment.t)
    if not np.allclose(dt, dt[0], rtol=1e-6, atol=0.0):
        raise DataError("estimate_noise: the experiment's samples are not uniform; resample it first")
    r = experiment.x - savgol_reference(experiment.x, window, polyorder)
    fits = [fit_ar(r[:, i], max_order) for i in range(r.shape[1])]
    names = tuple(state_names) if state_names is not None else ()
    model = NoiseModel(tuple(f[0] for f in fits), np.array([f[1] for f in fits]), float(dt[0]),
                       experiment.label(), names, r.std(axis=0))
    rc = r - r.mean(axis=0)
    details = {"fits": [f[2] for f in fits],
               "lag1_autocorrelation": [float(rc[1:, i] @ rc[:-1, i] / (rc[:, i] @ rc[:, i])) for i in range(r.shape[1])],
               "cross_correlation": np.corrcoef(r.T).tolist() if r.shape[1] > 1 else [[1.0]],
               "window": int(window), "polyorder": int(polyorder)}
    return model, details
