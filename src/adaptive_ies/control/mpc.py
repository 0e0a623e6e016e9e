"""Linear model predictive control (MPC) under hard input magnitude and rate limits.

The prediction model is a :class:`~adaptive_ies.models.linear.LinearModel` discretised exactly by
zero-order hold at the sample period ``Ts`` (:func:`~adaptive_ies.control.discrete.zoh`):

    x_{k+1} = Ad x_k + Bd u_k + Gamma (D + E w_k + d)

with ``d`` [state units / s] a constant additive disturbance that an observer estimates from the
measurements (offset-free tracking). At each sample the controller solves, with OSQP, the QP

    min  sum_{k=1}^{N-1} |x_k - x_ref,k|_Q^2 + |x_N - x_ref,N|_Qf^2
       + sum_{k=0}^{N-1} |u_k - u_s,k|_R^2 + |u_k - u_{k-1}|_S^2
    s.t. the model, lower <= u_k <= upper,
         |u_0 - u_prev| <= rate * (t - t_prev),  |u_k - u_{k-1}| <= rate * Ts,

over the states ``x_1..x_N`` and inputs ``u_0..u_{N-1}`` (sparse form), and applies ``u_0``.
``u_s`` is the input target: ``u_ref`` as given, or (offset-free) ``u_ref`` corrected through
``Bd^+`` so that the model with the disturbance estimate follows ``x_ref`` exactly,
``u_s,k = u_ref,k + Bd^+ (x_ref,k+1 - Ad x_ref,k - Bd u_ref,k - Gamma (D + E w_k + d))``. A constant
model error then leaves no steady offset (when ``Bd`` has full row rank, ``m >= n``).

The QP is built once; each sample only its vectors (cost ``q``, bounds ``l`` and ``u``) change, and
the solver is warm-started from the previous plan shifted by one sample. A failed or infeasible
solve never raises: it is counted, and the last feasible plan, shifted, supplies the input.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np
import osqp
import scipy.linalg as sla
import scipy.sparse as sp

from ..exceptions import DesignError, ValidationError
from ..models.linear import LinearModel
from ..validation import as_scalar, as_square_weight, as_step_time, as_vector
from .discrete import ZOHModel, zoh
from .lqr import LQRTracker

__all__ = ["SOLVE_OUTCOMES", "MPCController", "MPCSettings", "project_input"]

#: Keys of :attr:`MPCController.counts`.
SOLVE_OUTCOMES = ("solved", "inaccurate", "infeasible", "failed", "fallback", "missing")

_LQR_DEFAULTS = {f.name: f.default for f in fields(LQRTracker) if f.name in ("Q", "R")}

#: OSQP settings used unless :attr:`MPCSettings.solver` overrides them. On the scaled GHX QP, 1e-4
#: tracks as well as 1e-6 (MAE within 0.1 %) at a fraction of the iterations; polishing is off
#: because it costs more than the solve and rarely succeeds at active rate limits.
_OSQP_DEFAULTS = {"verbose": False, "warm_starting": True, "polishing": False, "eps_abs": 1e-4,
                  "eps_rel": 1e-4, "max_iter": 4000}

_S = osqp.SolverStatus
_OK = {int(_S.OSQP_SOLVED): "solved", int(_S.OSQP_SOLVED_INACCURATE): "inaccurate"}
_INFEASIBLE = {int(_S.OSQP_PRIMAL_INFEASIBLE), int(_S.OSQP_PRIMAL_INFEASIBLE_INACCURATE),
               int(_S.OSQP_DUAL_INFEASIBLE), int(_S.OSQP_DUAL_INFEASIBLE_INACCURATE)}


@dataclass(frozen=True)
class MPCSettings:
    """Design of the MPC: sample period, horizon, weights, limits and offset-free estimation.

    Parameters
    ----------
    sample_time : float
        Sample period ``Ts`` [s] of the prediction model and of the rate limits within the horizon
        (1 s for TEDS).
    horizon : int
        Number of predicted samples ``N``.
    Q, R : float, array_like or None
        Stage weights on ``x - x_ref`` and ``u - u_s`` (scalar: times identity; vector: diagonal).
        ``None`` takes the :class:`~adaptive_ies.control.lqr.LQRTracker` defaults (10 and 1000).
    rate_weight : float or array_like
        Weight ``S`` on the input change per sample ``u_k - u_{k-1}`` [(input unit)^-2]; 0 disables it.
    terminal : {"dare", "stage"} or array_like
        Terminal weight ``Qf``: the discrete Riccati solution for ``(Ad, Bd, Q, R)`` (then the
        unconstrained MPC with ``rate_weight = 0`` is the discrete LQR for any horizon), ``Q``
        itself, or a given matrix.
    lower, upper : array_like (m,) or None
        Hard input magnitude limits [input units]; ``None`` or infinite entries mean none.
    rate : array_like (m,) or None
        Hard input rate limits [input units / s], > 0; ``None`` or infinite entries mean none.
    offset_free : bool
        Estimate a constant additive state disturbance and correct the input target with it, so that
        a constant model error leaves no steady offset. ``False`` gives the plain tracker
        (``u_s = u_ref``, no estimate), the MPC form of ``u = -K (x - x_ref) + u_ref``.
    disturbance_gain : float
        Observer gain ``L`` in (0, 1]: each sample the estimate closes the fraction ``L`` of the gap
        to the disturbance that explains the last prediction error (1 = deadbeat, noisier).
    state_scale : {"auto"} or array_like (n,) or None
        Scale of the predicted states inside the QP (the QP's variables are ``s * x``); it changes
        nothing but the solver's conditioning. ``"auto"``: ``s = sqrt(diag(Qf))``, which for the
        GHX (``Qf`` entries 1e6 and 1.4e2) cuts the iterations at active limits several-fold;
        ``None``: no scaling.
    solver : dict, optional
        OSQP settings overriding the defaults (``eps_abs``, ``eps_rel``, ``max_iter``, ``polishing``,
        ``time_limit``, ...).
    """

    sample_time: float = 1.0
    horizon: int = 60
    Q: Any = None
    R: Any = None
    rate_weight: Any = 0.0
    terminal: Literal["dare", "stage"] | Any = "dare"
    lower: Any = None
    upper: Any = None
    rate: Any = None
    offset_free: bool = True
    disturbance_gain: float = 0.2
    state_scale: Literal["auto"] | Any = "auto"
    solver: dict[str, Any] | None = None


def _limits(name: str, value: Any, m: int, default: float) -> np.ndarray:
    """Per-input limit vector (NaN refused, a scalar broadcast, None meaning ``default``)."""
    if value is None:
        return np.full(m, default)
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValidationError(f"MPCSettings.{name}: expected {m} numbers (one per input), got {value!r}") from None
    if arr.size == 1:
        arr = np.full(m, arr[0])
    if arr.size != m or np.any(np.isnan(arr)):
        raise ValidationError(f"MPCSettings.{name}: expected {m} numbers (one per input), got {np.ravel(value).tolist()}")
    return arr


def project_input(v: np.ndarray, lower: np.ndarray, upper: np.ndarray, u_prev: np.ndarray | None,
                  max_step: np.ndarray) -> np.ndarray:
    """Clip ``v`` into the magnitude limits, then into ``u_prev +- max_step`` (the rate limit).

    When ``u_prev`` lies outside the magnitude limits by more than one step, the result moves
    towards them at the full rate: the rate limit is never broken.
    """
    u = np.minimum(np.maximum(v, lower), upper)
    if u_prev is not None:
        u = np.minimum(np.maximum(u, u_prev - max_step), u_prev + max_step)
    return u


class MPCController:
    """Linear MPC with a per-sample OSQP solve, for a live loop or a sampled-data simulation.

    Parameters
    ----------
    model : LinearModel
        Prediction model (the nominal model, or the true plant for an oracle MPC).
    settings : MPCSettings
        The design.
    u0 : array_like (m,), optional
        Input applied before the first call; it sets the first rate limit. Without it the first
        move is limited in magnitude only.
    d0 : array_like (n,), optional
        Initial disturbance estimate [state units / s]; zeros if omitted.

    Examples
    --------
    >>> mpc = MPCController(ghx_model(), MPCSettings(lower=[0, 0.15], upper=[1, 0.85], rate=[0.02, 0.01]))
    >>> u = mpc.step(0.0, x_measured, x_ref_preview, u_ref_preview)  # doctest: +SKIP
    """

    def __init__(self, model: LinearModel, settings: MPCSettings = MPCSettings(), *, u0: Any = None,
                 d0: Any = None):
        if not isinstance(model, LinearModel):
            raise ValidationError(f"MPCController: model must be a LinearModel, got {type(model).__name__}")
        if not isinstance(settings, MPCSettings):
            raise ValidationError(f"MPCController: settings must be MPCSettings, got {type(settings).__name__}")
        self.model, self.settings = model, settings
        n, m, k = model.n_states, model.n_inputs, model.n_exogenous
        self.n, self.m, self.k = n, m, k
        Ts = as_scalar("MPCSettings.sample_time", settings.sample_time, minimum=0.0, strict=True)
        N = settings.horizon
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
            raise ValidationError(f"MPCSettings.horizon: must be a whole number of samples >= 1, got {N!r}")
        self.Ts, self.N = Ts, N = float(Ts), int(N)
        Q = as_square_weight("MPCSettings.Q", _LQR_DEFAULTS["Q"] if settings.Q is None else settings.Q, n,
                             positive_definite=False)
        R = as_square_weight("MPCSettings.R", _LQR_DEFAULTS["R"] if settings.R is None else settings.R, m,
                             positive_definite=True)
        S = as_square_weight("MPCSettings.rate_weight", settings.rate_weight, m, positive_definite=False)
        self.lower = _limits("lower", settings.lower, m, -math.inf)
        self.upper = _limits("upper", settings.upper, m, math.inf)
        if np.any(self.lower >= self.upper):
            raise ValidationError(f"MPCSettings: every lower limit must be below its upper limit, got lower "
                                  f"{self.lower.tolist()} and upper {self.upper.tolist()}")
        self.rate = _limits("rate", settings.rate, m, math.inf)
        if np.any(~(self.rate > 0)):
            raise ValidationError(f"MPCSettings.rate: every rate limit must be > 0 input units per second "
                                  f"(use None or inf for none), got {self.rate.tolist()}")
        L = as_scalar("MPCSettings.disturbance_gain", settings.disturbance_gain, minimum=0.0, strict=True)
        if L > 1:
            raise ValidationError(f"MPCSettings.disturbance_gain: must lie in (0, 1], got {L}")
        self.disturbance_gain = L
        self.offset_free = bool(settings.offset_free)
        self.zoh: ZOHModel = zoh(model, Ts)
        self.Q, self.R, self.S = Q, R, S
        self.Qf = self._terminal(settings.terminal, Q, R)
        self._scale = self._state_scale(settings.state_scale)
        self._Bd_pinv = np.linalg.pinv(self.zoh.Bd)
        self._zoh_cache: dict[float, tuple[ZOHModel, np.ndarray]] = {Ts: (self.zoh, np.linalg.pinv(self.zoh.Gamma))}
        self._build_qp()
        # u0 is kept as given: outside the limits, the first QP may be infeasible, and is reported so
        self._u0 = None if u0 is None else as_vector("u0", u0, m).copy()
        self._d = np.zeros(n) if d0 is None else as_vector("d0", d0, n).copy()
        self.reset_counts()
        self._steps = 0
        self._t: float | None = None
        self._x: np.ndarray | None = None
        self._w: np.ndarray = np.zeros(k)
        self._u: np.ndarray | None = None if self._u0 is None else self._u0.copy()
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self._z: np.ndarray | None = None
        self._y: np.ndarray | None = None
        self.last_status = "none"
        self.last_iterations = 0
        self.last_solve_s = 0.0
        self._step_s: list[float] = []
        self._solve_s: list[float] = []

    # ------------------------------------------------------------------ design
    def _terminal(self, terminal: Any, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
        if isinstance(terminal, str):
            if terminal == "stage":
                return Q
            if terminal == "dare":
                try:
                    P = sla.solve_discrete_are(self.zoh.Ad, self.zoh.Bd, Q, R)
                except (np.linalg.LinAlgError, ValueError) as exc:
                    raise DesignError(f"MPC terminal weight: the discrete Riccati equation has no stabilising "
                                      f"solution ({exc}); is (A, B) stabilisable? Or use terminal='stage'") from None
                return 0.5 * (P + P.T)
            raise ValidationError(f"MPCSettings.terminal: use 'dare', 'stage' or a matrix, got {terminal!r}")
        return as_square_weight("MPCSettings.terminal", terminal, self.n, positive_definite=False)

    def _state_scale(self, value: Any) -> np.ndarray:
        if isinstance(value, str):
            if value != "auto":
                raise ValidationError(f"MPCSettings.state_scale: use 'auto', None or {self.n} positive numbers, "
                                      f"got {value!r}")
            d = np.sqrt(np.clip(np.diag(self.Qf), 0.0, None))
            return np.where(d > 0, d, 1.0)
        if value is None:
            return np.ones(self.n)
        s = as_vector("MPCSettings.state_scale", value, self.n)
        if np.any(s <= 0):
            raise ValidationError(f"MPCSettings.state_scale: every scale must be > 0, got {s.tolist()}")
        return s

    def _build_qp(self) -> None:
        """Assemble the sparse QP once: ``z = [s x_1..s x_N, u_0..u_{N-1}]`` (``s``: the state scale)."""
        n, m, N = self.n, self.m, self.N
        sc, isc = self._scale, 1.0 / self._scale
        # the QP in scaled states xs = s x: dynamics rows multiplied by s, state weights by 1/s twice
        Ad, Bd = sc[:, None] * self.zoh.Ad * isc[None, :], sc[:, None] * self.zoh.Bd
        Qs, Qfs = isc[:, None] * self.Q * isc[None, :], isc[:, None] * self.Qf * isc[None, :]
        self._Qs, self._Qfs = Qs, Qfs
        nx = N * n
        self._nx, self._nz = nx, nx + N * m
        # cost: states, then inputs with the rate weight's tridiagonal band
        Px = sp.block_diag([sp.kron(sp.eye(N - 1), Qs), Qfs]) if N > 1 else sp.csc_matrix(Qfs)
        band = sp.diags([np.r_[np.full(N - 1, 2.0), 1.0], -np.ones(N - 1), -np.ones(N - 1)], [0, 1, -1])
        Pu = sp.kron(sp.eye(N), self.R) + sp.kron(band, self.S)
        P = sp.block_diag([Px, Pu], format="csc")
        self._has_box = bool(np.any(np.isfinite(self.lower)) or np.any(np.isfinite(self.upper)))
        self._has_rate = bool(np.any(np.isfinite(self.rate)))
        Acon = self._constraint_matrix(Ad, Bd)
        self._l = np.empty(Acon.shape[0])
        self._u_bnd = np.empty(Acon.shape[0])
        self._l[:nx] = self._u_bnd[:nx] = 0.0
        at = nx
        if self._has_box:
            self._l[at:at + N * m] = np.tile(self.lower, N)
            self._u_bnd[at:at + N * m] = np.tile(self.upper, N)
            at += N * m
        self._rate_at = at
        if self._has_rate:
            step = self.rate * self.Ts
            self._l[at:at + N * m] = np.tile(-step, N)
            self._u_bnd[at:at + N * m] = np.tile(step, N)
        self._q = np.zeros(self._nz)
        settings = dict(_OSQP_DEFAULTS)
        if self.settings.solver:
            if not isinstance(self.settings.solver, dict):
                raise ValidationError(f"MPCSettings.solver: expected a dict of OSQP settings, got "
                                      f"{type(self.settings.solver).__name__}")
            settings.update(self.settings.solver)
        self._solver = osqp.OSQP()
        try:
            self._solver.setup(sp.triu(P, format="csc"), self._q, Acon, np.maximum(self._l, -1e30),
                               np.minimum(self._u_bnd, 1e30), **settings)
        except (ValueError, TypeError) as exc:
            raise ValidationError(f"MPCSettings.solver: OSQP refused the settings ({exc})") from None
        self.n_variables, self.n_constraints = self._nz, Acon.shape[0]

    def _constraint_matrix(self, Ad: np.ndarray, Bd: np.ndarray) -> sp.csc_matrix:
        """The QP's constraint rows for the scaled model ``Ad``, ``Bd``: the dynamics
        ``x_{k+1} - Ad x_k - Bd u_k = c_k`` (+ ``Ad x_0`` for k = 0), then the box and rate rows."""
        n, m, N, nx = self.n, self.m, self.N, self.N * self.n
        rows = [sp.hstack([sp.eye(nx) - sp.kron(sp.eye(N, k=-1), Ad), -sp.kron(sp.eye(N), Bd)])]
        if self._has_box:
            rows.append(sp.hstack([sp.csc_matrix((N * m, nx)), sp.eye(N * m)]))
        if self._has_rate:
            diff = sp.eye(N) - sp.eye(N, k=-1)
            rows.append(sp.hstack([sp.csc_matrix((N * m, nx)), sp.kron(diff, sp.eye(m))]))
        return sp.vstack(rows, format="csc")

    def _interval(self, dt: float) -> tuple[ZOHModel, np.ndarray]:
        """ZOH model and ``pinv(Gamma)`` for an elapsed interval (cached; ``Ts`` is always there)."""
        hit = self._zoh_cache.get(dt)
        if hit is None:
            z = zoh(self.model, dt)
            hit = (z, np.linalg.pinv(z.Gamma))
            if len(self._zoh_cache) > 64:
                self._zoh_cache.pop(next(k for k in self._zoh_cache if k != self.Ts))
            self._zoh_cache[dt] = hit
        return hit

    # ------------------------------------------------------------------ read-only views
    @property
    def counts(self) -> dict[str, int]:
        """Solves by outcome (:data:`SOLVE_OUTCOMES`): ``fallback`` counts the samples whose input came
        from the last feasible plan (after an ``infeasible`` or ``failed`` solve, or a missing
        measurement before the first solve), ``missing`` the samples without a usable measurement."""
        return dict(self._counts)

    def reset_counts(self) -> None:
        """Set every count of :attr:`counts` to zero."""
        self._counts = {k: 0 for k in SOLVE_OUTCOMES}

    @property
    def solver(self) -> osqp.OSQP:
        """The OSQP solver object (e.g. ``mpc.solver.update_settings(time_limit=...)`` while running)."""
        return self._solver

    @property
    def disturbance(self) -> np.ndarray:
        """Current disturbance estimate ``d`` [state units / s] (zeros unless offset-free)."""
        return self._d.copy()

    @property
    def plan(self) -> np.ndarray | None:
        """Last feasible input plan ``u_0..u_{N-1}`` (N, m), or None before the first solve."""
        return None if self._plan is None else self._plan.copy()

    @property
    def step_times(self) -> np.ndarray:
        """Wall time of each call of :meth:`step` that advanced time [s]: observer, QP update and solve."""
        return np.array(self._step_s)

    @property
    def solve_times(self) -> np.ndarray:
        """OSQP's own time of each solve [s] (``info.run_time``: the update of the problem's vectors and
        the solve, in the solver's compiled code; no Python): the MPC's compute without its call."""
        return np.array(self._solve_s)

    @property
    def t(self) -> float | None:
        """Time of the last call [s] (None before the first)."""
        return self._t

    @property
    def steps(self) -> int:
        """Number of calls to :meth:`step` that advanced time."""
        return self._steps

    # ------------------------------------------------------------------ the loop
    def _window(self, name: str, value: Any, rows: int, cols: int) -> np.ndarray:
        """``value`` (cols,) held over the horizon, or a preview (L, cols) cut or padded to ``rows``."""
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValidationError(f"step: {name} must be numbers, got {value!r}") from None
        if arr.ndim == 1 and arr.shape[0] == cols:
            arr = arr[None, :]
        elif cols == 1 and arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != cols or arr.shape[0] < 1:
            raise ValidationError(f"step: {name} must have shape ({cols},) or (samples, {cols}) (a preview at "
                                  f"t, t + Ts, ...), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValidationError(f"step: {name} contains a non-finite value; give finite numbers")
        if arr.shape[0] >= rows:
            return arr[:rows]
        return np.vstack([arr, np.repeat(arr[-1:], rows - arr.shape[0], axis=0)])

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, w: Any = None, u_applied: Any = None) -> np.ndarray:
        """Advance to time ``t`` with measurement ``x``, solve the QP and return the input to hold.

        Parameters
        ----------
        t : float
            Controller time [s]; must not go backwards (an equal time returns the last input).
        x : array_like (n,) or None
            Measured state [state units]; None or non-finite when the sample is missing (the model
            prediction stands in for it and the disturbance estimate is frozen).
        x_ref : array_like (n,) or (L, n)
            State reference at ``t``, held over the horizon, or its preview at ``t, t + Ts, ...``
            (cut or padded with its last row to ``N + 1`` samples).
        u_ref : array_like (m,) or (L, m)
            Input reference (feed-forward) at ``t`` or its preview (``N`` samples).
        w : array_like (k,) or (L, k), optional
            Measured exogenous inputs (required when the model has them).
        u_applied : array_like (m,), optional
            The input actually applied since the last call (e.g. after an actuator); the last
            command if omitted. It drives the observer and the first rate limit.

        Returns
        -------
        ndarray, shape (m,)
            The input to hold until the next call, within the magnitude and rate limits.

        Raises
        ------
        ValidationError
            Time going backwards or not a number, or references of the wrong shape or non-finite.
        """
        t = as_step_time(t, self._t)
        if self._t is not None and t == self._t and self._u is not None:
            return self._u.copy()
        started = time.perf_counter()
        n, m, N = self.n, self.m, self.N
        xr = self._window("x_ref", x_ref, N + 1, n)
        ur = self._window("u_ref", u_ref, N, m)
        if self.k:
            if w is None:
                raise ValidationError(f"step: the model has exogenous inputs ({', '.join(self.model.exogenous)}); give w")
            wk = self._window("w", w, N, self.k)
        else:
            wk = None
        u_prev = self._u if u_applied is None else as_vector("u_applied", u_applied, m)
        xm = None
        if x is not None:
            xm = np.asarray(x, dtype=float).reshape(-1)
            if xm.shape != (n,):
                raise ValidationError(f"step: x must have {n} entries, got shape {np.shape(x)}")
            if not np.isfinite(xm).all():
                xm = None
        dt = t - self._t if self._t is not None else self.Ts
        # observer: predict over the elapsed interval with the input that was held, then correct d
        x_est = xm
        if self._t is not None and self._x is not None and u_prev is not None:
            zi, Gi_pinv = self._interval(dt)
            drift = self.model.D + self._d + (self.model.E @ self._w if self.k else 0.0)
            x_pred = zi.Ad @ self._x + zi.Bd @ u_prev + zi.Gamma @ drift
            if xm is None:
                x_est = x_pred
            elif self.offset_free:
                self._d = self._d + self.disturbance_gain * (Gi_pinv @ (xm - x_pred))
        if xm is None:
            self._counts["missing"] += 1
        max_step = self.rate * dt
        if x_est is None:  # nothing to predict from yet: hold a safe input
            u = self._fallback(ur[0], u_prev, max_step)
        else:
            u = self._solve(x_est, xr, ur, wk, u_prev, max_step)
            self._x = x_est
        self._t, self._u = t, u
        self._w = wk[0] if wk is not None else self._w
        self._steps += 1
        self._step_s.append(time.perf_counter() - started)
        return u.copy()

    def _solve(self, x0: np.ndarray, xr: np.ndarray, ur: np.ndarray, wk: np.ndarray | None,
               u_prev: np.ndarray | None, max_step: np.ndarray) -> np.ndarray:
        n, m, N, nx = self.n, self.m, self.N, self._nx
        z = self.zoh
        rate_c = self.model.D + self._d
        c = np.broadcast_to(z.Gamma @ rate_c, (N, n)) if wk is None else (rate_c + wk @ self.model.E.T) @ z.Gamma.T
        if self.offset_free:
            resid = xr[1:] - xr[:-1] @ z.Ad.T - ur @ z.Bd.T - c
            us = ur + resid @ self._Bd_pinv.T
        else:
            us = ur
        q, sc = self._q, self._scale
        xs = xr * sc
        q[:nx - n] = -(xs[1:N] @ self._Qs).ravel()  # Q symmetric: (Q x)^T = x^T Q
        q[nx - n:nx] = -(self._Qfs @ xs[N])
        q[nx:] = -(us @ self.R).ravel()
        u_cost_prev = us[0] if u_prev is None else u_prev
        q[nx:nx + m] -= self.S @ u_cost_prev
        l, u = self._l, self._u_bnd
        l[:nx] = (c * sc).ravel()
        l[:n] += sc * (z.Ad @ x0)
        u[:nx] = l[:nx]
        if self._has_rate:
            at = self._rate_at
            if u_prev is None:
                l[at:at + m], u[at:at + m] = -math.inf, math.inf
            else:
                l[at:at + m], u[at:at + m] = u_prev - max_step, u_prev + max_step
        self._solver.update(q=q, l=l, u=u)
        if self._z is not None:  # warm start from the last solution shifted by one sample
            zs, ys = self._z, self._y
            x_shift = np.concatenate([zs[n:nx], zs[nx - n:nx]])
            uu = np.concatenate([zs[nx + m:], zs[-m:]])
            self._solver.warm_start(x=np.concatenate([x_shift, uu]), y=ys)
        res = self._solver.solve(raise_error=False)
        info = res.info
        status = int(info.status_val)
        self.last_iterations, self.last_solve_s = int(info.iter), float(info.run_time)
        self._solve_s.append(self.last_solve_s)
        sol = res.x
        ok = status in _OK and sol is not None and np.isfinite(sol).all()
        if ok:
            self._counts[_OK[status]] += 1
            self.last_status = _OK[status]
            self._z, self._y = np.array(sol), np.array(res.y)
            self._plan = self._z[nx:].reshape(N, m)
            self._plan_age = 0
            return project_input(self._plan[0], self.lower, self.upper, u_prev, max_step)
        kind = "infeasible" if status in _INFEASIBLE else "failed"
        self._counts[kind] += 1
        self.last_status = f"{kind}: {info.status}"
        self._z = self._y = None  # a failed iterate is no warm start
        return self._fallback(us[0], u_prev, max_step)

    def _fallback(self, u_target: np.ndarray, u_prev: np.ndarray | None, max_step: np.ndarray) -> np.ndarray:
        """The last feasible plan shifted by the samples since it was computed, within the limits."""
        self._counts["fallback"] += 1
        if self._plan is not None:
            self._plan_age += 1
            v = self._plan[min(self._plan_age, self.N - 1)]
        else:
            v = u_target if u_prev is None else u_prev
        return project_input(v, self.lower, self.upper, u_prev, max_step)
