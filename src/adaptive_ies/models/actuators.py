"""Actuators: per-input magnitude limits, rate limits and an optional first-order lag.

A plant's inputs are physical devices: the GHX's PV006 is a valve opening in [0, 1], its pump
delivers a bounded mass flow and neither moves instantly. :class:`Actuators` holds those limits;
the functions at the end of this module apply them over one step and are written in "kernel
style" (plain loops over float64 1-D arrays, ``math`` only, results written into ``out``) so
that ``numba.njit`` compiles them unchanged for the simulation loop.

The actuator model, per input ``i`` with commanded input ``u_cmd`` and applied input ``u``::

    lag:         du/dt = (u_cmd - u) / tau        (tau = 0: u follows u_cmd at once)
    rate limit:  |du/dt| <= rate                  (rate = inf: no limit)
    magnitude:   lower <= u <= upper              (the applied input stops at a limit)

Over one step of length ``dt`` with ``u_cmd`` held: ``u = clip(rate_limit(lag(u_cmd)))``, i.e.
the exact solution of the lag, its increment limited to ``rate * dt``, then clipped to the range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._lazy import register_jitable
from ..exceptions import ValidationError

__all__ = [
    "Actuators",
    "ghx_actuators",
    "GHX_VALVE_RATE",
    "GHX_PUMP_RATE",
    "actuator_clip",
    "actuator_step",
    "actuator_rate",
    "apply_actuators",
]

#: Default rate limit of PV006 [1/s]. The real TEDS experiment opens and closes the valve over two
#: 1 s samples, moving it by at most 0.587 per second (0 -> 0.555 -> 1 and 1 -> 0.413 -> 0): 0.6/s
#: lets the measured inputs through and refuses the controller anything faster than a full
#: stroke in about 1.7 s.
GHX_VALVE_RATE = 0.6
#: Default rate limit of the pump's mass flow [kg/s per s]. The experiment's largest change is
#: 0.078 kg/s in one second (99.9th percentile 0.041 kg/s per s); 0.1 kg/s per s lets the measured
#: inputs through, and sweeps the assumed range [0.15, 0.85] kg/s in 7 s.
GHX_PUMP_RATE = 0.1


def _vector(name: str, value: Any, m: int | None, *, allow_inf: bool) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(f"actuators.{name}: expected numbers, got {type(value).__name__}") from None
    if arr.ndim == 0 and m is not None:
        arr = np.full(m, float(arr))
    if arr.ndim != 1:
        raise ValidationError(f"actuators.{name}: expected one number per input (a vector), got shape {arr.shape}")
    if m is not None and arr.size != m:
        raise ValidationError(f"actuators.{name}: expected {m} entries (one per input), got {arr.size}")
    if np.any(np.isnan(arr)):
        raise ValidationError(f"actuators.{name}: contains NaN at index {int(np.argmax(np.isnan(arr)))}; give numbers")
    if not allow_inf and not np.all(np.isfinite(arr)):
        raise ValidationError(f"actuators.{name}: must be finite, got {arr.tolist()}")
    return np.ascontiguousarray(arr)


@dataclass(frozen=True, eq=False)
class Actuators:
    """Per-input limits of the applied input ``u`` and the actuators' first-order lag.

    Parameters
    ----------
    lower, upper : array_like, shape (m,)
        Magnitude limits of each input [input units]; ``-inf`` / ``inf`` for none. ``lower < upper``.
    rate : array_like, shape (m,), optional
        Rate limits [input units / s], positive; ``inf`` for none (default: none).
    tau : array_like, shape (m,), optional
        Time constants of the first-order lag [s], ``>= 0``; 0 (or None) for no lag.
    names : sequence of str, optional
        Input names, for reports.

    Raises
    ------
    ValidationError
        Wrong sizes, NaN, ``lower >= upper``, a rate that is not positive, a negative or infinite tau.
    """

    lower: np.ndarray
    upper: np.ndarray
    rate: np.ndarray | None = None
    tau: np.ndarray | None = None
    names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        lower = _vector("lower", self.lower, None, allow_inf=True)
        m = lower.size
        if m == 0:
            raise ValidationError("actuators.lower: give one limit per input (got none)")
        upper = _vector("upper", self.upper, m, allow_inf=True)
        rate = np.full(m, np.inf) if self.rate is None else _vector("rate", self.rate, m, allow_inf=True)
        tau = np.zeros(m) if self.tau is None else _vector("tau", self.tau, m, allow_inf=False)
        if np.any(lower == np.inf) or np.any(upper == -np.inf):
            raise ValidationError("actuators: a lower limit of +inf or an upper limit of -inf leaves no admissible input")
        bad = np.nonzero(~(lower < upper))[0]
        if bad.size:
            i = int(bad[0])
            raise ValidationError(
                f"actuators: input {i} has lower = {lower[i]:g} >= upper = {upper[i]:g}; "
                "each lower limit must be below its upper limit"
            )
        if np.any(~(rate > 0)):
            i = int(np.argmax(~(rate > 0)))
            raise ValidationError(f"actuators.rate: input {i} has rate {rate[i]:g}; rate limits must be > 0 (inf for none)")
        if np.any(tau < 0):
            i = int(np.argmax(tau < 0))
            raise ValidationError(f"actuators.tau: input {i} has tau {tau[i]:g} s; time constants must be >= 0 (0 for no lag)")
        names = None if self.names is None else tuple(str(s) for s in self.names)
        if names is not None and len(names) != m:
            raise ValidationError(f"actuators.names: expected {m} names, got {len(names)}")
        for arr in (lower, upper, rate, tau):
            arr.setflags(write=False)
        for k, v in (("lower", lower), ("upper", upper), ("rate", rate), ("tau", tau), ("names", names)):
            object.__setattr__(self, k, v)

    @classmethod
    def unlimited(cls, m: int) -> "Actuators":
        """Ideal actuators for ``m`` inputs: no limits, no rate limit, no lag."""
        return cls(np.full(int(m), -np.inf), np.full(int(m), np.inf))

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return int(self.lower.size)

    @property
    def has_lag(self) -> bool:
        """True when some input has a lag (``tau > 0``): the applied input is then a state."""
        return bool(np.any(self.tau > 0))

    @property
    def has_rate_limit(self) -> bool:
        """True when some input has a finite rate limit."""
        return bool(np.any(np.isfinite(self.rate)))

    @property
    def is_unlimited(self) -> bool:
        """True for ideal actuators (no magnitude or rate limit, no lag)."""
        return bool(np.all(np.isinf(self.lower)) and np.all(np.isinf(self.upper)) and not self.has_rate_limit
                    and not self.has_lag)

    @property
    def span(self) -> np.ndarray:
        """``upper - lower`` per input [input units] (inf where a side is open)."""
        return self.upper - self.lower

    def clip(self, u: Any) -> np.ndarray:
        """Clip inputs of shape ``(..., m)`` to the magnitude limits."""
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (self.n_inputs,):
            raise ValidationError(f"actuators: expected inputs with {self.n_inputs} entries, got shape {u.shape}")
        return np.clip(u, self.lower, self.upper)

    def outside(self, u: Any, tol: float = 0.0) -> np.ndarray:
        """Boolean mask ``(..., m)``: where ``u`` is below ``lower - tol`` or above ``upper + tol``."""
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (self.n_inputs,):
            raise ValidationError(f"actuators: expected inputs with {self.n_inputs} entries, got shape {u.shape}")
        return (u < self.lower - tol) | (u > self.upper + tol)

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(lower, upper, rate, tau)`` as contiguous float64 arrays, for the kernel-style functions."""
        return tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (self.lower, self.upper, self.rate, self.tau))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (infinite values as the strings ``"inf"`` / ``"-inf"``)."""

        def enc(a: np.ndarray) -> list[float | str]:
            return [float(v) if np.isfinite(v) else ("inf" if v > 0 else "-inf") for v in a]

        d: dict[str, Any] = {"lower": enc(self.lower), "upper": enc(self.upper), "rate": enc(self.rate),
                             "tau": enc(self.tau)}
        if self.names is not None:
            d["names"] = list(self.names)
        return d

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> "Actuators":
        """Inverse of :meth:`to_dict` (also accepts plain numbers, with ``inf`` as float or string)."""
        bad = [k for k in doc if k not in ("lower", "upper", "rate", "tau", "names")]
        if bad:
            raise ValidationError(f"actuators.{bad[0]}: unknown key; allowed: lower, upper, rate, tau, names")
        if "lower" not in doc or "upper" not in doc:
            raise ValidationError("actuators: give both lower and upper (use -inf / inf for an open side)")

        def dec(v: Any) -> Any:
            if isinstance(v, (list, tuple)):
                return [float(s) if isinstance(s, str) else s for s in v]
            return float(v) if isinstance(v, str) else v

        return cls(dec(doc["lower"]), dec(doc["upper"]), dec(doc.get("rate")), dec(doc.get("tau")),
                   doc.get("names"))

    def describe(self) -> str:
        """One line per input: range, rate limit and lag."""
        out = []
        for i in range(self.n_inputs):
            name = self.names[i] if self.names else f"u{i}"
            rate = "no rate limit" if np.isinf(self.rate[i]) else f"rate <= {self.rate[i]:g}/s"
            lag = "no lag" if self.tau[i] == 0 else f"lag tau = {self.tau[i]:g} s"
            out.append(f"{name}: [{self.lower[i]:g}, {self.upper[i]:g}], {rate}, {lag}")
        return "\n".join(out)


def ghx_actuators(*, rate: Sequence[float] | None = None, tau: Sequence[float] | None = None) -> Actuators:
    """Default actuators of the TEDS GHX: PV006 in [0, 1], pump in [0.15, 0.85] kg/s.

    The valve range is physical (PV006 is an opening; INL's Modelica TEDS models treat it as a
    linear valve, 0..1). The pump range is an **assumption**: the experiment runs the pump at
    0.16-0.80 kg/s, widened a little. Default rate limits :data:`GHX_VALVE_RATE` (0.6 /s) and
    :data:`GHX_PUMP_RATE` (0.1 kg/s per s) pass the measured inputs of the real experiment;
    no lag by default.

    Parameters
    ----------
    rate : sequence of float, optional
        Rate limits [1/s, kg/s per s] instead of the defaults.
    tau : sequence of float, optional
        Lag time constants [s] (default none).
    """
    return Actuators(
        lower=np.array([0.0, 0.15]),
        upper=np.array([1.0, 0.85]),
        rate=np.array([GHX_VALVE_RATE, GHX_PUMP_RATE]) if rate is None else rate,
        tau=tau,
        names=("PV006", "m_dot_pump_out"),
    )


# --- kernel-style functions: float64 1-D arrays and floats in, results in ``out``; math only ---------


def actuator_clip(u_cmd, lower, upper, out):
    """Magnitude limits only: ``out[i] = min(max(u_cmd[i], lower[i]), upper[i])``.

    The algebraic actuator (no lag, no rate limit) of a continuous-time loop.

    Parameters
    ----------
    u_cmd : ndarray, shape (m,)
        Commanded input.
    lower, upper : ndarray, shape (m,)
        Limits (may be infinite).
    out : ndarray, shape (m,)
        Written with the applied input; may be ``u_cmd`` itself.
    """
    for i in range(u_cmd.shape[0]):
        v = u_cmd[i]
        if v < lower[i]:
            v = lower[i]
        elif v > upper[i]:
            v = upper[i]
        out[i] = v


def actuator_step(u_prev, u_cmd, lower, upper, rate, tau, dt, out):
    """Applied input after one step of ``dt`` seconds with ``u_cmd`` held: clip(rate-limit(lag(u_cmd))).

    Per input: the lag's exact solution ``v = u_prev + (u_cmd - u_prev) (1 - exp(-dt / tau))``
    (``v = u_cmd`` when ``tau == 0``); the increment ``v - u_prev`` limited to ``+- rate * dt``;
    then clipped to ``[lower, upper]``.

    Parameters
    ----------
    u_prev : ndarray, shape (m,)
        Applied input at the start of the step [input units].
    u_cmd : ndarray, shape (m,)
        Commanded input, held over the step.
    lower, upper, rate, tau : ndarray, shape (m,)
        As :meth:`Actuators.kernel_arrays` returns them.
    dt : float
        Step length [s], > 0.
    out : ndarray, shape (m,)
        Written with the applied input at the end of the step; may be ``u_prev`` itself.
    """
    for i in range(u_prev.shape[0]):
        u0 = u_prev[i]
        if tau[i] > 0.0:
            v = u0 + (u_cmd[i] - u0) * -math.expm1(-dt / tau[i])
        else:
            v = u_cmd[i]
        dmax = rate[i] * dt
        dv = v - u0
        if dv > dmax:
            v = u0 + dmax
        elif dv < -dmax:
            v = u0 - dmax
        if v < lower[i]:
            v = lower[i]
        elif v > upper[i]:
            v = upper[i]
        out[i] = v


def actuator_rate(u, u_cmd, lower, upper, rate, tau, out):
    """``du/dt`` of the applied input for a continuous-time loop, for inputs with a lag (``tau > 0``).

    Per input: ``(u_cmd - u) / tau`` limited to ``+- rate``, and set to 0 where it would push
    ``u`` past a limit it has reached (so ``[lower, upper]`` is invariant). This is the limit
    of :func:`actuator_step` as ``dt -> 0``. Inputs with ``tau == 0`` have no dynamics: ``out``
    is 0 there, and the caller uses :func:`actuator_clip` (no rate limit) or
    :func:`actuator_step` at each sample (a rate limit without a lag is a sampled-data notion).

    Parameters
    ----------
    u : ndarray, shape (m,)
        Applied input (the actuators' state).
    u_cmd : ndarray, shape (m,)
        Commanded input.
    lower, upper, rate, tau : ndarray, shape (m,)
        As :meth:`Actuators.kernel_arrays` returns them.
    out : ndarray, shape (m,)
        Written with ``du/dt`` [input units / s].
    """
    for i in range(u.shape[0]):
        out[i] = lag_rate(u[i], u_cmd[i], lower[i], upper[i], rate[i], tau[i])


@register_jitable
def lag_rate(u, u_cmd, lower, upper, rate, tau):
    """``du/dt`` of one lagged input: ``(u_cmd - u) / tau`` within ``+- rate``, 0 where it would
    push ``u`` past a limit it has reached (0 for ``tau == 0``: no dynamics). Scalars; the one
    definition :func:`actuator_rate` and the closed loop's equations use."""
    if tau <= 0.0:
        return 0.0
    d = (u_cmd - u) / tau
    if d > rate:
        d = rate
    elif d < -rate:
        d = -rate
    if (u >= upper and d > 0.0) or (u <= lower and d < 0.0):
        d = 0.0
    return d


def apply_actuators(actuators: Actuators, t: Any, u_cmd: Any, u0: Any | None = None) -> np.ndarray:
    """Applied inputs at the samples for commanded inputs held between them (zero-order hold).

    Parameters
    ----------
    actuators : Actuators
        The limits and lags.
    t : array_like, shape (N,)
        Sample times [s], strictly increasing.
    u_cmd : array_like, shape (N, m)
        Commanded input at each sample, held until the next.
    u0 : array_like, shape (m,), optional
        Applied input at ``t[0]`` (default: ``u_cmd[0]`` clipped to the range).

    Returns
    -------
    ndarray, shape (N, m)
        Applied input at each sample: ``u[k+1] = actuator_step(u[k], u_cmd[k], ..., t[k+1] - t[k])``.
    """
    t = np.asarray(t, dtype=float)
    u_cmd = np.ascontiguousarray(u_cmd, dtype=float)
    m = actuators.n_inputs
    if u_cmd.ndim != 2 or u_cmd.shape != (t.size, m):
        raise ValidationError(f"apply_actuators: expected u_cmd of shape ({t.size}, {m}), got {u_cmd.shape}")
    if t.size < 1 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise ValidationError("apply_actuators: t must be finite and strictly increasing")
    lo, hi, rate, tau = actuators.kernel_arrays()
    u = np.empty_like(u_cmd)
    if u0 is None:
        actuator_clip(u_cmd[0], lo, hi, u[0])
    else:
        u[0] = _vector("u0", u0, m, allow_inf=False)
    for k in range(t.size - 1):
        actuator_step(u[k], u_cmd[k], lo, hi, rate, tau, float(t[k + 1] - t[k]), u[k + 1])
    return u
