"""Decentralised PID baseline: one PID per input, each paired with one state, under actuator limits.

Input ``i`` is driven by the error of its paired state ``j = pairing[i]``:

    u_i = u_ref,i + kp_i e_i + ki_i z_i - kd_i d/dt(x_j filtered),   e_i = x_ref,j - x_j,

with ``z_i`` the integral of ``e_i`` and the derivative taken on the measurement through a
first-order filter of time constant ``tau`` (``v' = (x_j - v) / tau``, derivative ``(x_j - v) / tau``),
so a reference step gives no derivative kick.

* :class:`PIDController` is the discrete controller for a sampled loop (sample and hold): magnitude
  and rate limits applied to the command, and anti-windup by back-calculation
  (Astrom & Hagglund): the integral relaxes towards the applied input with time constant ``Tt``.
* :func:`pid_reference_system` is the continuous "reference system" for an MRAC: the nominal model
  under the (unlimited) PID, integrator and filter states included, ``dxi/dt = A_m xi + B_m r + d_m``
  with ``xi = [x; z; v]`` and ``r = [x_ref; u_ref]``.

GHX default (:func:`ghx_pid_settings`): PV006 -> m_dot_bypass, pump -> Q_ghx, PI gains
``kp = (-6.94, 0.113)``, ``ki = (-0.0411, 0.00129)`` (units below), found by a seeded Nelder-Mead search
that maximises the nominal closed loop's stability margin with every pole within 0.02 rad/s and damping
at least 0.7, then rounded to three digits. Nominal poles: ``-0.0185 +- 0.0064j``, ``-0.0177`` and
``-0.0223`` [1/s] (time constants 45-56 s). This pairing has a
steady-state relative gain of -1.61 (the RGA of ``-A^-1 B``): the loops work only together (open one and
the other goes unstable); the opposite pairing (``pairing=(1, 0)``) has +2.61.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..models.linear import LinearModel
from ..validation import as_scalar, as_vector
from .mpc import _limits, project_input

__all__ = ["GHX_PID_GAINS", "PIDController", "PIDReferenceSystem", "PIDSettings", "ghx_pid_settings",
           "pid_reference_system"]

#: GHX default gains: kp [input unit / state unit], ki [input unit / (state unit s)], kd [input unit s / state unit].
#: PV006 [-] on m_dot_bypass [kg/s]; pump [kg/s] on Q_ghx [kW].
GHX_PID_GAINS = {"kp": (-6.94, 0.113), "ki": (-0.0411, 0.00129), "kd": (0.0, 0.0)}


@dataclass(frozen=True)
class PIDSettings:
    """Gains, pairing, limits and anti-windup of the decentralised PID.

    Parameters
    ----------
    kp, ki, kd : array_like (m,)
        Proportional [input unit / state unit], integral [input unit / (state unit s)] and
        derivative [input unit s / state unit] gains, one per input (a scalar is broadcast).
    pairing : sequence of int or str, optional
        The state each input controls (index or state name); input ``i`` -> state ``i`` if omitted.
        Each state at most once.
    tau : float
        Derivative filter time constant [s] (used where ``kd != 0``).
    sample_time : float
        Nominal sample period [s] (the first call's interval, when nothing came before).
    lower, upper : array_like (m,) or None
        Input magnitude limits [input units]; None or infinite entries mean none.
    rate : array_like (m,) or None
        Input rate limits [input units / s]; None or infinite entries mean none.
    tracking_time : array_like (m,) or None
        Back-calculation time constant ``Tt`` [s] per input; ``None``: ``Ti = kp / ki`` where that is
        positive, else the sample time. ``inf`` disables anti-windup (for comparison).
    """

    kp: Any
    ki: Any = 0.0
    kd: Any = 0.0
    pairing: Sequence[int | str] | None = None
    tau: float = 10.0
    sample_time: float = 1.0
    lower: Any = None
    upper: Any = None
    rate: Any = None
    tracking_time: Any = None


def ghx_pid_settings(**changes: Any) -> PIDSettings:
    """The GHX default PID (module docstring), with any field of :class:`PIDSettings` replaced."""
    base = PIDSettings(kp=GHX_PID_GAINS["kp"], ki=GHX_PID_GAINS["ki"], kd=GHX_PID_GAINS["kd"], pairing=(0, 1))
    return replace(base, **changes)


def _gains(name: str, value: Any, m: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1) if not isinstance(value, bool) else np.array([np.nan])
    if arr.size == 1:
        arr = np.full(m, arr[0])
    if arr.size != m or not np.isfinite(arr).all():
        raise ValidationError(f"PIDSettings.{name}: expected {m} finite gains (one per input), got {value!r}")
    return arr


def _pairing(value: Any, model: LinearModel) -> np.ndarray:
    n, m = model.n_states, model.n_inputs
    if value is None:
        if m > n:
            raise ValidationError(f"PIDSettings.pairing: {m} inputs and {n} states; say which state each input controls")
        return np.arange(m)
    items = list(value) if not isinstance(value, (str, int)) else [value]
    if len(items) != m:
        raise ValidationError(f"PIDSettings.pairing: expected one state per input ({m}), got {items}")
    out = []
    for it in items:
        if isinstance(it, str):
            if it not in model.state_names:
                raise ValidationError(f"PIDSettings.pairing: unknown state {it!r}; states are {', '.join(model.state_names)}")
            out.append(model.state_names.index(it))
        elif isinstance(it, (int, np.integer)) and not isinstance(it, bool) and 0 <= it < n:
            out.append(int(it))
        else:
            raise ValidationError(f"PIDSettings.pairing: {it!r} is not a state index in 0..{n - 1} or a state name")
    if len(set(out)) != len(out):
        raise ValidationError(f"PIDSettings.pairing: a state is paired with two inputs ({items}); pair each state once")
    return np.array(out)


@dataclass(frozen=True, eq=False)
class _Resolved:
    pairing: np.ndarray
    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    tau: float
    Ts: float
    lower: np.ndarray
    upper: np.ndarray
    rate: np.ndarray
    Tt: np.ndarray


def _resolve(model: LinearModel, settings: PIDSettings) -> _Resolved:
    if not isinstance(model, LinearModel):
        raise ValidationError(f"PID: model must be a LinearModel, got {type(model).__name__}")
    if not isinstance(settings, PIDSettings):
        raise ValidationError(f"PID: settings must be PIDSettings, got {type(settings).__name__}")
    m = model.n_inputs
    pairing = _pairing(settings.pairing, model)
    kp, ki, kd = (_gains(k, getattr(settings, k), m) for k in ("kp", "ki", "kd"))
    tau = as_scalar("PIDSettings.tau", settings.tau, minimum=0.0, strict=True)
    Ts = as_scalar("PIDSettings.sample_time", settings.sample_time, minimum=0.0, strict=True)
    lower = _limits("lower", settings.lower, m, -math.inf)
    upper = _limits("upper", settings.upper, m, math.inf)
    if np.any(lower >= upper):
        raise ValidationError(f"PIDSettings: every lower limit must be below its upper limit, got {lower.tolist()} "
                              f"and {upper.tolist()}")
    rate = _limits("rate", settings.rate, m, math.inf)
    if np.any(~(rate > 0)):
        raise ValidationError(f"PIDSettings.rate: every rate limit must be > 0 input units per second, got {rate.tolist()}")
    if settings.tracking_time is None:
        with np.errstate(divide="ignore", invalid="ignore"):
            Ti = kp / ki
        Tt = np.where((ki != 0) & (Ti > 0), Ti, Ts)
    else:
        Tt = _limits("tracking_time", settings.tracking_time, m, math.inf)
        if np.any(~(Tt > 0)):
            raise ValidationError(f"PIDSettings.tracking_time: must be > 0 seconds per input, got {Tt.tolist()}")
    return _Resolved(pairing, kp, ki, kd, float(tau), float(Ts), lower, upper, rate, Tt)


@dataclass(frozen=True, eq=False)
class PIDReferenceSystem:
    """The nominal model under the continuous PID: ``dxi/dt = A_m xi + B_m r + d_m``, ``u = K_xi xi + K_r r``.

    ``xi = [x (n); z (m); v (p)]``: plant states, the integral of each input's error, and the
    derivative-filter states of the ``p`` inputs with ``kd != 0``; ``r = [x_ref (n); u_ref (m)]``.

    Parameters
    ----------
    A_m : ndarray (n + m + p, n + m + p)
    B_m : ndarray (n + m + p, n + m)
    d_m : ndarray (n + m + p,)
        ``[D; 0; 0]`` [state units / s].
    B_u : ndarray (n + m + p, m)
        How an extra input enters the augmented state (``[B; 0; 0]``): the matched direction an
        adaptive law acts along.
    K_xi : ndarray (m, n + m + p)
    K_r : ndarray (m, n + m)
        The PID law in state form.
    n_states : int
        ``n``, the leading block of ``xi``.
    pairing : ndarray of int (m,)
        The state each input controls (its integrator ``z_i`` integrates ``x_ref,j - x_j``).
    filtered : ndarray of int (p,)
        The inputs with a derivative filter (``kd != 0``), in the order of the ``v`` block.
    """

    A_m: np.ndarray
    B_m: np.ndarray
    d_m: np.ndarray
    B_u: np.ndarray
    K_xi: np.ndarray
    K_r: np.ndarray
    n_states: int
    pairing: np.ndarray
    filtered: np.ndarray

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A_m`` [1/s]."""
        return np.linalg.eigvals(self.A_m)


def pid_reference_system(model: LinearModel, settings: PIDSettings) -> PIDReferenceSystem:
    """The continuous closed loop of ``model`` under the PID of ``settings``, limits ignored.

    Raises
    ------
    ValidationError
        Bad gains, pairing or model.
    """
    r = _resolve(model, settings)
    n, m = model.n_states, model.n_inputs
    A, B = model.A, model.B
    Sel = np.zeros((m, n))
    Sel[np.arange(m), r.pairing] = 1.0
    dcols = np.flatnonzero(r.kd != 0)
    p = dcols.size
    # u = u_ref + Kp Sel (x_ref - x) + Ki z - Kd (Sel x - v) / tau  (derivative on the filtered measurement)
    Kd = np.zeros((m, p))
    Kd[dcols, np.arange(p)] = r.kd[dcols] / r.tau
    Sd = Sel[dcols]
    Kx = -np.diag(r.kp) @ Sel - Kd @ Sd
    K_xi = np.hstack([Kx, np.diag(r.ki), Kd])
    K_r = np.hstack([np.diag(r.kp) @ Sel, np.eye(m)])
    N = n + m + p
    Ax = np.zeros((N, N))
    Ax[n:n + m, :n] = -Sel
    Ax[n + m:, :n] = Sd / r.tau
    Ax[n + m:, n + m:] = -np.eye(p) / r.tau
    Bx = np.zeros((N, n + m))
    Bx[n:n + m, :n] = Sel
    B_u = np.vstack([B, np.zeros((m + p, m))])
    A_m = Ax + B_u @ K_xi
    A_m[:n, :n] += A
    B_m = Bx + B_u @ K_r
    d_m = np.concatenate([model.D, np.zeros(m + p)])
    return PIDReferenceSystem(A_m, B_m, d_m, B_u, K_xi, K_r, n, r.pairing.copy(), dcols)


class PIDController:
    """The discrete PID, one sample at a time (the sampled-data twin of :func:`pid_reference_system`).

    Parameters
    ----------
    model : LinearModel
        Gives the sizes and state names (the PID itself uses no model).
    settings : PIDSettings
        Gains, pairing, limits.
    u0 : array_like (m,), optional
        Input applied before the first call (sets the first rate limit).

    Notes
    -----
    At call ``k`` after ``dt = t_k - t_{k-1}``: the integral ``I = ki z`` [input units] advances by
    ``dt ki e_{k-1}`` and then relaxes towards the applied input by the factor
    ``1 - exp(-dt / Tt)`` of the last gap ``u_{k-1} - u_unsat,{k-1}`` (back-calculation); the filter
    state advances exactly, ``v += (1 - exp(-dt / tau)) (x_j - v)``; the command
    ``u_unsat = u_ref + kp e + I - kd (x_j - v) / tau`` is clipped to the magnitude limits and then
    to ``u_{k-1} +- rate dt``.
    """

    def __init__(self, model: LinearModel, settings: PIDSettings, *, u0: Any = None):
        self.model, self.settings = model, settings
        self._r = _resolve(model, settings)
        self.n, self.m = model.n_states, model.n_inputs
        self.Ts = self._r.Ts
        self._u = None if u0 is None else as_vector("u0", u0, self.m).copy()
        self._I = np.zeros(self.m)
        self._v: np.ndarray | None = None
        self._e: np.ndarray | None = None
        self._gap = np.zeros(self.m)
        self._t: float | None = None
        self.counts = {"saturated": 0, "rate_limited": 0, "missing": 0}

    @property
    def integral(self) -> np.ndarray:
        """The integral terms ``ki z`` [input units]."""
        return self._I.copy()

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any) -> np.ndarray:
        """Advance to ``t`` with measurement ``x`` and return the input to hold.

        Parameters
        ----------
        t : float
            Time [s], non-decreasing (an equal time returns the last input).
        x : array_like (n,) or None
            Measured state; None or non-finite holds the last input (the integral is frozen).
        x_ref : array_like (n,)
            State reference at ``t``.
        u_ref : array_like (m,)
            Feed-forward at ``t``.

        Raises
        ------
        ValidationError
            Time going backwards or references of the wrong size.
        """
        t = as_scalar("step: t", t)
        if self._t is not None and t < self._t:
            raise ValidationError(f"step: time went backwards ({t} s after {self._t} s); give non-decreasing times")
        if self._t is not None and t == self._t and self._u is not None:
            return self._u.copy()
        r, m = self._r, self.m
        xr = as_vector("x_ref", x_ref, self.n)
        ur = as_vector("u_ref", u_ref, m)
        xm = None if x is None else np.asarray(x, dtype=float).reshape(-1)
        if xm is not None and xm.shape != (self.n,):
            raise ValidationError(f"step: x must have {self.n} entries, got shape {np.shape(x)}")
        dt = self.Ts if self._t is None else t - self._t
        if xm is None or not np.isfinite(xm).all():
            self.counts["missing"] += 1
            u = self._u.copy() if self._u is not None else project_input(ur, r.lower, r.upper, None, r.rate * dt)
            self._t, self._u, self._e = t, u, None
            return u.copy()
        y = xm[r.pairing]
        if self._e is not None:
            self._I = self._I + dt * r.ki * self._e
            self._I = self._I + (1.0 - np.exp(-dt / r.Tt)) * self._gap
        self._v = y.copy() if self._v is None else self._v + (1.0 - math.exp(-dt / r.tau)) * (y - self._v)
        e = xr[r.pairing] - y
        u_unsat = ur + r.kp * e + self._I - r.kd * (y - self._v) / r.tau
        u_mag = np.minimum(np.maximum(u_unsat, r.lower), r.upper)
        u = project_input(u_unsat, r.lower, r.upper, self._u, r.rate * dt)
        self.counts["saturated"] += int(np.any(u_mag != u_unsat))
        self.counts["rate_limited"] += int(np.any(u != u_mag))
        self._gap = np.where(r.ki != 0, u - u_unsat, 0.0)
        self._t, self._u, self._e = t, u, e
        return u.copy()
