"""A stateful MRAC/LQR controller for a live loop that only sees samples.

Sampled-data definition (one code path for the live loop and :func:`adaptive_ies.sampled.simulate_sampled`):

* At call ``k`` (time ``t_k``) the controller receives the measurement ``x_k`` and the references
  ``x_ref(t_k)``, ``u_ref(t_k)``, forms ``r_k = K_r x_ref + u_ref`` and advances its own states
  over the elapsed ``dt = t_k - t_{k-1}`` (any ``dt >= 0``: irregular sampling is allowed):

  - reference model ``dx_r/dt = A_m x_r + B_m r + d_m`` with ``r`` linear between ``r_{k-1}`` and
    ``r_k``: solved exactly, ``x_r,k = Phi x_r,k-1 + G0 r_{k-1} + G1 r_k + g_d`` (matrix
    exponentials of an augmented matrix, cached per ``dt``);
  - adaptive law ``dTheta/dt = -G e xi^T - sigma Theta``: trapezoidal rule on the forcing with the
    exact leakage factor ``a = exp(-sigma dt)``:
    ``Theta_k = a Theta_{k-1} - dt/2 (a G e_{k-1} xi_{k-1}^T + G e_k xi_k^T)`` (masked blocks fixed).

* It returns ``u_k = Theta_k xi_k``, ``xi_k = [r_k; phi(x_k); x_k; 1]``, which the plant holds
  until the next call (zero-order hold).

Measurement faults (missing, non-finite, stale, out of range) never touch the estimates: the
adaptation freezes (and restarts one clean sample after the fault clears), the input is the last
applied one (``"hold"``) or the nominal LQR law on the last good measurement (``"nominal"``), and
while faulted the input moves at most ``rate_limit * dt`` per call, and after the fault the gap to the
adaptive command closes at that rate.

The per-call arithmetic is plain Python on floats: for the GHX (n = m = 2) this is faster than
numpy's per-operation overhead; larger plants still work, only slower.
"""

from __future__ import annotations

import math
import re
from operator import mul
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.linalg import expm

from .basis import Basis
from .exceptions import ValidationError
from .mrac import Controller

__all__ = ["FaultSettings", "OnlineController", "FAULT_KINDS", "STATE_FORMAT", "STATE_VERSION"]

#: Kinds of measurement fault, as counted in :attr:`OnlineController.faults`.
FAULT_KINDS = ("missing", "nonfinite", "stale", "out_of_range")
#: Identifies a serialised controller state (see :mod:`adaptive_ies.checkpoint`).
STATE_FORMAT = "adaptive-ies/online-controller"
STATE_VERSION = 1
_DT_CACHE_SIZE = 64


@dataclass(frozen=True)
class FaultSettings:
    """How the online controller detects and rides through measurement faults.

    Parameters
    ----------
    lower, upper : sequence of float, optional
        Per-state bounds [state units]; a measurement outside them is ``out_of_range``.
        ``None`` (or +-inf entries) means unbounded.
    max_age : float
        A measurement older than this (``t - t_meas``) [s] is ``stale``. A measurement whose
        timestamp is not newer than the last accepted one is always stale.
    fallback : {"hold", "nominal"}
        Input during a fault: the last applied input, or the nominal law
        ``u = r - K_r x`` (``-K (x - x_ref) + u_ref`` under the LQR tracker) on the last good
        measurement (``x_ref`` if none yet).
    rate_limit : float or sequence of float, optional
        Largest input change per second [input units / s] while faulted and until the adaptive
        command is reached again after a fault; ``None`` means no limit.
    """

    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None
    max_age: float = math.inf
    fallback: Literal["hold", "nominal"] = "hold"
    rate_limit: float | Sequence[float] | None = None

    def resolved(self, n: int, m: int) -> tuple[list[float], list[float], float, str, list[float] | None]:
        """Bounds, age, fallback and rate limit as plain lists, checked against n and m."""
        lo = _bound_list("FaultSettings.lower", self.lower, n, -math.inf)
        hi = _bound_list("FaultSettings.upper", self.upper, n, math.inf)
        if any(a >= b for a, b in zip(lo, hi)):
            raise ValidationError(f"FaultSettings: every lower bound must be below its upper bound, got {lo} and {hi}")
        age = float(self.max_age)
        if not age > 0 or math.isnan(age):
            raise ValidationError(f"FaultSettings.max_age: must be > 0 seconds, got {self.max_age}")
        if self.fallback not in ("hold", "nominal"):
            raise ValidationError(f"FaultSettings.fallback: use 'hold' or 'nominal', got {self.fallback!r}")
        rate = None
        if self.rate_limit is not None:
            rate = _bound_list("FaultSettings.rate_limit", self.rate_limit, m, math.inf)
            if any(not v > 0 for v in rate):
                raise ValidationError(f"FaultSettings.rate_limit: must be > 0 per input, got {rate}")
        return lo, hi, age, self.fallback, rate


def _bound_list(name: str, value: Any, size: int, default: float) -> list[float]:
    if value is None:
        return [default] * size
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(size, arr[0])
    if arr.size != size or np.any(np.isnan(arr)):
        raise ValidationError(f"{name}: expected {size} numbers (one per entry), got {np.asarray(value).tolist()}")
    return [float(v) for v in arr]


_SIMPLE_FEATURE = re.compile(r"^(sin|cos)\(x(\d+)\)$|^x(\d+)$|^1$")


def _python_basis(basis: Basis) -> Callable[[list[float], float], list[float]]:
    """The basis on a list of floats: ``math`` calls for the named sets, numpy otherwise."""
    plan: list[tuple[Callable[[float], float] | None, int]] = []
    for name in basis.names:
        mt = _SIMPLE_FEATURE.match(name)
        if mt is None:
            plan = []
            break
        if mt.group(1):
            plan.append((math.sin if mt.group(1) == "sin" else math.cos, int(mt.group(2))))
        elif mt.group(3):
            plan.append((None, int(mt.group(3))))
        else:
            plan.append((None, -1))
    if plan or basis.size == 0:
        def fast(x: list[float], t: float) -> list[float]:
            return [(1.0 if i < 0 else x[i]) if f is None else f(x[i]) for f, i in plan]
        return fast

    def general(x: list[float], t: float) -> list[float]:
        return [float(v) for v in np.asarray(basis(np.array(x), t), dtype=float).reshape(-1)]
    return general


@dataclass
class _State:
    """Everything that changes from call to call (what a checkpoint saves)."""

    t: float | None = None
    x_r: list[float] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)  # row-major m x q
    r: list[float] | None = None  # r at the last call
    e: list[float] | None = None  # tracking error at the last call, None after a fault
    xi: list[float] | None = None  # regressor at the last call
    u: list[float] | None = None  # last applied input
    x_good: list[float] | None = None  # last good measurement
    t_meas: float = -math.inf  # timestamp of the last accepted measurement
    mode: str = "ok"  # "ok", "fault" or "recover"
    offset: list[float] | None = None  # recover: applied input minus the adaptive command, decaying to 0
    faults: dict[str, int] = field(default_factory=lambda: {k: 0 for k in FAULT_KINDS})
    steps: int = 0


class OnlineController:
    """The adaptive (or LQR) controller of a :class:`~adaptive_ies.mrac.Controller`, one sample at a time.

    Parameters
    ----------
    controller : Controller
        From :func:`~adaptive_ies.mrac.mrac_controller` or :func:`~adaptive_ies.mrac.lqr_controller`.
    faults : FaultSettings
        Fault detection and ride-through.
    x_r0 : array_like, shape (n,), optional
        Initial reference-model state; the first good measurement if omitted (as the batch
        simulator starts the reference model at the plant's initial state).

    Examples
    --------
    >>> ctl = OnlineController(mrac_controller(plant, settings, tracker=tracker))  # doctest: +SKIP
    >>> u = ctl.step(t, x_measured, x_ref, u_ref)  # doctest: +SKIP
    """

    def __init__(self, controller: Controller, faults: FaultSettings = FaultSettings(), *, x_r0: Any = None):
        if not isinstance(controller, Controller):
            raise ValidationError(f"OnlineController: expected a Controller, got {type(controller).__name__}")
        if not isinstance(faults, FaultSettings):
            raise ValidationError(f"OnlineController: faults must be FaultSettings, got {type(faults).__name__}")
        ref = controller.reference
        self.controller = controller
        self.fault_settings = faults
        self.n = n = int(ref.A_m.shape[0])
        self.m = m = int(controller.theta0.shape[0])
        self.q = q = int(controller.theta0.shape[1])
        self._lo, self._hi, self._max_age, self._fallback, self._rate = faults.resolved(n, m)
        self._bounded = any(math.isfinite(v) for v in self._lo + self._hi)
        self._A_m = np.asarray(ref.A_m, dtype=float)
        self._B_m = np.asarray(ref.B_m, dtype=float)
        self._d_m = np.asarray(ref.d_m, dtype=float)
        self._K_r = np.asarray(ref.K_r, dtype=float).tolist()
        self._G = np.asarray(controller.G, dtype=float).tolist()
        self._sigma = float(controller.sigma)
        self._mask = [float(v) for v in controller.adapt_mask]
        self._adapt_cols = [j for j, v in enumerate(self._mask) if v]
        self._adaptive = controller.adaptive
        # nominal law u = r - K_r x over the blocks [r, phi, x, bias]
        nom = np.zeros((m, q))
        nom[:, :m] = np.eye(m)
        nom[:, m + controller.basis.size:m + controller.basis.size + n] = -np.asarray(ref.K_r)
        self._theta_nom = nom.reshape(-1).tolist()
        self._phi = _python_basis(controller.basis)
        self._dt_cache: OrderedDict[float, tuple] = OrderedDict()
        self._x_r0 = None if x_r0 is None else _finite_list("x_r0", x_r0, n)
        self._s = _State(theta=np.asarray(controller.theta0, dtype=float).reshape(-1).tolist())

    # ------------------------------------------------------------------ read-only views
    @property
    def t(self) -> float | None:
        """Time of the last call [s] (None before the first)."""
        return self._s.t

    @property
    def theta(self) -> np.ndarray:
        """Current estimates ``Theta`` (m, q) over the blocks ``[r, phi, x, bias]``."""
        return np.array(self._s.theta).reshape(self.m, self.q)

    @property
    def x_r(self) -> np.ndarray:
        """Current reference-model state (n,)."""
        return np.array(self._s.x_r)

    @property
    def faults(self) -> dict[str, int]:
        """Faults seen so far, by kind (:data:`FAULT_KINDS`)."""
        return dict(self._s.faults)

    @property
    def mode(self) -> str:
        """``"ok"``, ``"fault"`` or ``"recover"`` (rate-limited return to the adaptive command)."""
        return self._s.mode

    @property
    def steps(self) -> int:
        """Number of calls to :meth:`step`."""
        return self._s.steps

    # ------------------------------------------------------------------ the loop
    def _discrete(self, dt: float) -> tuple:
        """``Phi, G0, G1, g_d, a`` for one interval of length ``dt`` (cached)."""
        hit = self._dt_cache.get(dt)
        if hit is not None:
            return hit
        n = self.n
        M = np.zeros((3 * n, 3 * n))
        M[:n, :n] = self._A_m
        M[:n, n:2 * n] = np.eye(n)
        M[n:2 * n, 2 * n:] = np.eye(n) / dt
        E = expm(M * dt)
        Phi, Gam0, Gam1 = E[:n, :n], E[:n, n:2 * n], E[:n, 2 * n:]
        # x_r(dt) = Phi x_r + Gam0 (B_m r0 + d_m) + Gam1 B_m (r1 - r0)
        G1 = Gam1 @ self._B_m
        G0 = Gam0 @ self._B_m - G1
        out = (Phi.tolist(), G0.tolist(), G1.tolist(), (Gam0 @ self._d_m).tolist(), math.exp(-self._sigma * dt))
        self._dt_cache[dt] = out
        if len(self._dt_cache) > _DT_CACHE_SIZE:
            self._dt_cache.popitem(last=False)
        return out

    def _classify(self, t: float, x: Any, t_meas: float | None) -> tuple[str | None, list[float] | None]:
        """The fault kind of a measurement (None when good) and the measurement as floats."""
        if x is None:
            return "missing", None
        xs = _float_list("x", x, self.n)
        if not all(map(math.isfinite, xs)):
            return "nonfinite", None
        if t_meas is not None:
            tm = float(t_meas)
            if not (tm > self._s.t_meas and tm <= t and t - tm <= self._max_age):
                return "stale", None
        if self._bounded:
            for v, lo, hi in zip(xs, self._lo, self._hi):
                if v < lo or v > hi:
                    return "out_of_range", None
        return None, xs

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, t_meas: float | None = None) -> np.ndarray:
        """Advance to time ``t`` with measurement ``x`` and return the input to hold.

        Parameters
        ----------
        t : float
            Controller time [s]; must not go backwards (equal times are allowed: no advance).
        x : array_like (n,) or None
            Measured state [state units]; None when the sample is missing.
        x_ref : array_like (n,)
            State reference at ``t``.
        u_ref : array_like (m,)
            Feed-forward (or, for a directly given reference model, the command) at ``t``.
        t_meas : float, optional
            Timestamp of the measurement [s] (``t`` if omitted); see :class:`FaultSettings`.

        Returns
        -------
        ndarray, shape (m,)
            The input to apply until the next call [input units].

        Raises
        ------
        ValidationError
            Time going backwards, or references of the wrong size or non-finite (operator
            errors, unlike measurement faults, are not ridden through).
        """
        return np.array(self.step_list(t, x, x_ref, u_ref, t_meas=t_meas))

    def step_list(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, t_meas: float | None = None) -> list[float]:
        """:meth:`step` returning a list of floats (skips building an ndarray)."""
        s, n, m, q = self._s, self.n, self.m, self.q
        t = float(t)
        if not math.isfinite(t):
            raise ValidationError(f"step: time must be a finite number, got {t}")
        if s.t is not None and t < s.t:
            raise ValidationError(f"step: time went backwards ({t} s after {s.t} s); give non-decreasing times")
        xr_ref = _finite_list("x_ref", x_ref, n)
        ur = _finite_list("u_ref", u_ref, m)
        r = [sum(map(mul, row, xr_ref)) + b for row, b in zip(self._K_r, ur)]
        kind, xs = self._classify(t, x, t_meas)

        first = s.t is None
        dt = 0.0 if first else t - s.t
        if first:
            s.x_r = list(self._x_r0 or xs or xr_ref)
        elif dt > 0.0:
            Phi, G0, G1, gd, a = self._discrete(dt)
            xr0, r0 = s.x_r, s.r
            s.x_r = [sum(map(mul, P, xr0)) + sum(map(mul, g0, r0)) + sum(map(mul, g1, r)) + c
                     for P, g0, g1, c in zip(Phi, G0, G1, gd)]

        if kind is None:
            e = [a_ - b_ for a_, b_ in zip(xs, s.x_r)]
            xi = r + self._phi(xs, t) + xs + [1.0]
            if self._adaptive and dt > 0.0 and s.e is not None:
                self._adapt(dt, a, e, xi)
            s.e, s.xi, s.x_good, s.t_meas = e, xi, xs, (t if t_meas is None else float(t_meas))
            th = s.theta
            u = [sum(map(mul, th[i * q:(i + 1) * q], xi)) for i in range(m)]
        else:
            s.faults[kind] += 1
            s.e = None  # freeze: the next interval does not adapt either
            if self._fallback == "hold" and s.u is not None:
                u = list(s.u)
            else:
                xe = s.x_good or xr_ref
                xi = r + self._phi(xe, t) + xe + [1.0]
                tn = self._theta_nom
                u = [sum(map(mul, tn[i * q:(i + 1) * q], xi)) for i in range(m)]

        u = self._limit(u, dt, kind is not None)
        s.u, s.r, s.t = u, r, t
        s.steps += 1
        return u

    def _adapt(self, dt: float, a: float, e: list[float], xi: list[float]) -> None:
        """Trapezoidal update of ``Theta`` over one interval (exact leakage factor ``a``)."""
        s, q = self._s, self.q
        e0, xi0, th = s.e, s.xi, s.theta
        h = 0.5 * dt
        for i, Gi in enumerate(self._G):
            g0 = a * h * sum(map(mul, Gi, e0))
            g1 = h * sum(map(mul, Gi, e))
            base = i * q
            for j in self._adapt_cols:
                th[base + j] = a * th[base + j] - (g0 * xi0[j] + g1 * xi[j])

    def _limit(self, u: list[float], dt: float, faulted: bool) -> list[float]:
        """Rate-limit the input while faulted, blend back after a fault, and track the mode.

        While faulted the input moves towards the fallback by at most ``rate_limit * dt`` per call.
        When the fault clears, the gap between the last applied input and the adaptive command
        becomes an offset added to the command and shrunk by ``rate_limit * dt`` per call: the
        resumption jumps by no more than the rate limit, while the loop already follows the
        adaptive command's own motion (clipping the input itself would open a fast adaptive loop).
        """
        s, rate = self._s, self._rate
        if rate is None or s.u is None:
            s.mode, s.offset = ("fault" if faulted else "ok"), None
            return u
        if faulted:
            s.mode, s.offset = "fault", None
            return [min(max(ui, u0 - rl * dt), u0 + rl * dt) for ui, u0, rl in zip(u, s.u, rate)]
        if s.mode == "fault":  # first good call after a fault: start from the gap
            s.mode, s.offset = "recover", [u0 - ui for ui, u0 in zip(u, s.u)]
        if s.mode == "recover":
            s.offset = [math.copysign(max(abs(d) - rl * dt, 0.0), d) for d, rl in zip(s.offset, rate)]
            u = [ui + d for ui, d in zip(u, s.offset)]
            if not any(s.offset):
                s.mode, s.offset = "ok", None  # the adaptive command is reached again
        return u

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The controller's dynamic state and sizes, JSON-ready with exact floats (``float.hex``).

        See :func:`adaptive_ies.checkpoint.save_checkpoint` to write it to a file.
        """
        s = self._s
        hx = _hex_list
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "controller": self.controller.name,
            "sizes": {"n": self.n, "m": self.m, "q": self.q},
            "basis": list(self.controller.basis.names),
            "design": {"G": hx(np.asarray(self.controller.G).reshape(-1).tolist()),
                       "A_m": hx(self._A_m.reshape(-1).tolist()), "sigma": float.hex(self._sigma),
                       "mask": hx(self._mask)},
            "state": {
                "t": None if s.t is None else float.hex(s.t),
                "x_r": hx(s.x_r), "theta": hx(s.theta), "r": _hex_or_none(s.r), "e": _hex_or_none(s.e),
                "xi": _hex_or_none(s.xi), "u": _hex_or_none(s.u), "x_good": _hex_or_none(s.x_good),
                "t_meas": float.hex(s.t_meas), "mode": s.mode, "offset": _hex_or_none(s.offset),
                "faults": dict(s.faults), "steps": s.steps,
            },
        }

    def load_state_dict(self, doc: Any) -> None:
        """Restore a state from :meth:`state_dict` (refuses other versions, sizes and designs).

        Raises
        ------
        CheckpointError
            Not a controller state, another format version, another plant size or design.
        """
        from .checkpoint import restore_state  # local: checkpoint imports this module

        self._s = restore_state(self, doc)

    @classmethod
    def from_state_dict(cls, controller: Controller, doc: Any, faults: FaultSettings = FaultSettings()) -> "OnlineController":
        """A controller for ``controller`` resumed from the state ``doc``."""
        ctl = cls(controller, faults)
        ctl.load_state_dict(doc)
        return ctl


def _float_list(name: str, value: Any, size: int) -> list[float]:
    """``value`` as a list of ``size`` floats (ValidationError on the wrong size or type)."""
    if type(value) is np.ndarray and value.shape == (size,) and value.dtype == np.float64:
        return value.tolist()  # the common case: already Python floats, skip the conversions
    try:
        vals = value.tolist() if isinstance(value, np.ndarray) else value
        out = list(map(float, vals)) if isinstance(vals, (list, tuple)) else [float(vals)]
    except (TypeError, ValueError):
        raise ValidationError(f"{name}: expected {size} numbers, got {value!r}") from None
    if len(out) != size:
        raise ValidationError(f"{name}: expected {size} entries, got {len(out)}")
    return out


def _finite_list(name: str, value: Any, size: int) -> list[float]:
    """As :func:`_float_list`, and every entry finite."""
    out = _float_list(name, value, size)
    if not all(map(math.isfinite, out)):
        raise ValidationError(f"{name}: contains a non-finite value ({out}); give finite numbers")
    return out


def _hex_list(values: Sequence[float]) -> list[str]:
    return [float.hex(float(v)) for v in values]


def _hex_or_none(values: Sequence[float] | None) -> list[str] | None:
    return None if values is None else _hex_list(values)
