"""An MPC whose prediction model is learned online: recursive least squares on the matched uncertainty.

:class:`AdaptiveMPC` is the linear MPC of :mod:`.mpc` (the same QP, built once, solved by OSQP each
sample) with its prediction model updated at every sample. The plant is taken as the nominal model
with a matched uncertainty in input units,

    x_{k+1} = Ad x_k + Bd (u_k + sigma_k) + Gamma D,      sigma_k = Theta xi(x_k, u_k),

``xi = [x / x_scale, u / u_scale, phi(x), 1]`` (the blocks chosen by :attr:`RLSSettings.regressors`;
``phi`` the controller's basis, e.g. ``sin`` of every state for the matched nonlinearity
``B_r theta_lr sin(x)``). Each sample the one-step prediction error of the nominal model in input
units, ``e_k = Bd^+ (x_{k+1} - Ad x_k - Bd u_k - Gamma D)`` (``u_k`` the applied input), updates
``Theta`` by recursive least squares (:class:`RecursiveLeastSquares`), and the learned model

    Ad' = Ad + Bd Theta_x,   Bd' = Bd (I + Theta_u),   c = Gamma D + Bd (Theta_phi phi(x_k) + theta_0)

is pushed into the OSQP problem: ``Ad'`` and ``Bd'`` into the constraint matrix's values with
``update(Ax=...)`` (the QP is set up with every entry of their blocks stored, zeros included, so
the sparsity pattern never changes), ``c`` into the bounds as the MPC's disturbance term (it
replaces the constant-disturbance observer's estimate once the estimate has :attr:`~RLSSettings.min_samples`),
and the offset-free input target follows the learned model. ``phi`` is evaluated at the measured
state and held over the horizon (a known but state-dependent term: the QP stays convex).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..exceptions import ValidationError
from ..models.basis import Basis
from ..models.linear import LinearModel
from ..validation import as_count, as_scalar, as_vector, settings_table
from .discrete import ZOHModel
from .mpc import MPCController, MPCSettings

__all__ = ["REGRESSOR_BLOCKS", "AdaptiveMPC", "RLSSettings", "RecursiveLeastSquares", "rls_settings"]

#: The blocks a regressor may hold, in their order in ``xi``.
REGRESSOR_BLOCKS = ("x", "u", "basis", "bias")


@dataclass(frozen=True)
class RLSSettings:
    """The estimator of :class:`AdaptiveMPC`.

    Parameters
    ----------
    regressors : tuple of str
        Blocks of ``xi`` (:data:`REGRESSOR_BLOCKS`): ``x`` and ``u`` learn the model's state and input
        matrices in the matched directions, ``basis`` the matched nonlinearity, ``bias`` a constant.
    forgetting : float
        ``lambda`` in (0, 1]: the weight of a sample ``j`` samples old is ``lambda^j`` (1: none forgotten;
        the uncertainty of the study is constant).
    initial_covariance : float
        ``P_0 = p_0 I`` (> 0) on the scaled regressor: the prior's weight is ``1 / p_0`` per entry of
        ``Theta``, towards the nominal model (``Theta = 0``).
    min_samples : int
        Samples before the learned model replaces the nominal one in the QP (before: the nominal
        model with the MPC's constant-disturbance observer).
    min_input_gain : float
        In (0, 1]: the learned input gain ``I + Theta_u`` is pushed into the QP only while its
        smallest singular value is at least this (a gain learned near zero or of the wrong sign
        would make the model say the inputs do nothing or the opposite).
    push_rtol : float
        ``>= 0``: a learned ``Ad'``, ``Bd'`` is pushed into the QP when it has moved by more than this
        share of its largest entry since the last push (0: every sample). The QP's update and the
        target's pseudo-inverse are what an adaptive step costs beyond the MPC's; the affine part
        is pushed every sample.
    """

    regressors: tuple[str, ...] = REGRESSOR_BLOCKS
    forgetting: float = 1.0
    initial_covariance: float = 100.0
    min_samples: int = 10
    min_input_gain: float = 0.2
    push_rtol: float = 1e-2


#: The keys of an ``[mpc_adaptive]`` table and the type each takes (:func:`rls_settings`).
RLS_KEYS = {"regressors": "list[str]", "forgetting": "number", "initial_covariance": "number", "min_samples": "int",
            "min_input_gain": "number", "push_rtol": "number"}


def _check_rls(s: RLSSettings, path: str = "RLSSettings") -> None:
    regs = tuple(s.regressors) if isinstance(s.regressors, (list, tuple)) else None
    if not regs or any(r not in REGRESSOR_BLOCKS for r in regs) or len(set(regs)) != len(regs):
        raise ValidationError(f"{path}.regressors: give one or more distinct blocks of {', '.join(REGRESSOR_BLOCKS)}, "
                              f"got {s.regressors!r}")
    lam = as_scalar(f"{path}.forgetting", s.forgetting, minimum=0.0, strict=True)
    if lam > 1:
        raise ValidationError(f"{path}.forgetting: must lie in (0, 1], got {lam:g}")
    as_scalar(f"{path}.initial_covariance", s.initial_covariance, minimum=0.0, strict=True)
    as_count(f"{path}.min_samples", s.min_samples, minimum=1)
    g = as_scalar(f"{path}.min_input_gain", s.min_input_gain, minimum=0.0, strict=True)
    if g > 1:
        raise ValidationError(f"{path}.min_input_gain: must lie in (0, 1], got {g:g}")
    as_scalar(f"{path}.push_rtol", s.push_rtol, minimum=0.0)


def rls_settings(table: dict[str, Any] | None = None, path: str = "mpc_adaptive") -> RLSSettings:
    """:class:`RLSSettings` from a mapping (a scenario's ``[mpc_adaptive]`` table), every key checked.

    Raises
    ------
    ValidationError
        An unknown key (the message lists the allowed ones), a value of the wrong type, or out of range.
    """
    table = settings_table(path, table, RLS_KEYS, {"list[str]": f"a list of {', '.join(REGRESSOR_BLOCKS)}"})
    s = RLSSettings(**table)
    _check_rls(s, path)
    return s


class RecursiveLeastSquares:
    """``Theta`` (p, q) of ``y ~ Theta xi`` by recursive least squares with exponential forgetting.

    After samples ``(xi_i, y_i)``, ``i = 1..k``, ``Theta`` minimises
    ``sum_i lambda^(k-i) ||y_i - Theta xi_i||^2 + lambda^k tr((Theta - Theta_0) P_0^-1 (Theta - Theta_0)^T)``.

    Parameters
    ----------
    q, p : int
        Regressor and output sizes.
    forgetting : float
        ``lambda`` in (0, 1].
    initial_covariance : float
        ``P_0 = p_0 I``.
    theta0 : array_like (p, q), optional
        The prior (zeros).
    """

    def __init__(self, q: int, p: int, forgetting: float = 1.0, initial_covariance: float = 100.0,
                 theta0: Any = None):
        self.q, self.p = int(q), int(p)
        self.forgetting = float(forgetting)
        self.P = float(initial_covariance) * np.eye(self.q)
        self.theta = np.zeros((self.p, self.q)) if theta0 is None else np.array(theta0, float).reshape(self.p, self.q)
        self.count = 0

    def update(self, xi: Any, y: Any) -> None:
        """One sample: ``xi`` (q,), ``y`` (p,)."""
        xi = np.asarray(xi, float).reshape(self.q)
        y = np.asarray(y, float).reshape(self.p)
        Pxi = self.P @ xi
        gain = Pxi / (self.forgetting + xi @ Pxi)
        self.theta += np.outer(y - self.theta @ xi, gain)
        self.P = (self.P - np.outer(gain, Pxi)) / self.forgetting
        self.P = 0.5 * (self.P + self.P.T)  # keep it symmetric against round-off
        self.count += 1


class AdaptiveMPC(MPCController):
    """:class:`~adaptive_ies.control.mpc.MPCController` with the prediction model learned online.

    Parameters
    ----------
    model : LinearModel
        The nominal model (no measured exogenous inputs).
    settings : MPCSettings
        The MPC's design (``offset_free`` must be on: the learned model sets the input target).
    rls : RLSSettings
        The estimator.
    basis : Basis, optional
        ``phi`` for the ``basis`` block (required when ``rls.regressors`` has it).
    x_scale, u_scale : array_like, optional
        Scales of the ``x`` and ``u`` blocks of the regressor [state, input units] (ones), so that the
        prior ``P_0`` weighs them alike (e.g. the reference's span and the actuators' range).
    u0, d0 :
        As :class:`~adaptive_ies.control.mpc.MPCController`.
    """

    def __init__(self, model: LinearModel, settings: MPCSettings = MPCSettings(), rls: RLSSettings = RLSSettings(), *,
                 basis: Basis | None = None, x_scale: Any = None, u_scale: Any = None, u0: Any = None, d0: Any = None):
        if not isinstance(rls, RLSSettings):
            raise ValidationError(f"AdaptiveMPC: rls must be RLSSettings, got {type(rls).__name__}")
        _check_rls(rls)
        if not isinstance(settings, MPCSettings) or not settings.offset_free:
            raise ValidationError("AdaptiveMPC: settings must be MPCSettings with offset_free=True (the learned model "
                                  "sets the input target)")
        if isinstance(model, LinearModel) and model.n_exogenous:
            raise ValidationError("AdaptiveMPC: the model has measured exogenous inputs; the learned model has none")
        if "basis" in rls.regressors and basis is None:
            raise ValidationError("AdaptiveMPC: the regressor has the 'basis' block; give basis= (e.g. named_basis('sin', n))")
        super().__init__(model, settings, u0=u0, d0=d0)
        n, m = self.n, self.m
        self.rls_settings, self.basis = rls, basis
        self._xs = np.ones(n) if x_scale is None else as_vector("x_scale", x_scale, n)
        self._us = np.ones(m) if u_scale is None else as_vector("u_scale", u_scale, m)
        if np.any(self._xs <= 0) or np.any(self._us <= 0):
            raise ValidationError("AdaptiveMPC: x_scale and u_scale must be positive")
        sizes = {"x": n, "u": m, "basis": 0 if basis is None else len(basis.names), "bias": 1}
        at, self._blocks = 0, {}
        for b in rls.regressors:
            self._blocks[b] = slice(at, at + sizes[b])
            at += sizes[b]
        self.rls = RecursiveLeastSquares(at, m, rls.forgetting, rls.initial_covariance)
        self._nominal = self.zoh
        self._nominal_pinv = np.linalg.pinv(self.zoh.Bd)
        self._gamma_inv = np.linalg.inv(self.zoh.Gamma)
        self.model_updates = 0
        self._elapsed = self.Ts
        self._pushed: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ the QP's pattern
    def _constraint_matrix(self, Ad: np.ndarray, Bd: np.ndarray) -> sp.csc_matrix:
        """The base's rows with every entry of the ``Ad`` and ``Bd`` blocks stored (zeros too), and
        where each lands in the matrix's values (``update(Ax=...)`` keeps the sparsity pattern)."""
        n, m = Ad.shape[0], Bd.shape[1]
        # unique codes <= -10 mark the blocks' entries (the other entries are 0 or +-1)
        code_A = 10.0 + np.arange(n * n).reshape(n, n)
        code_B = 10.0 + n * n + np.arange(n * m).reshape(n, m)
        pattern = super()._constraint_matrix(code_A, code_B)
        pos = np.flatnonzero(pattern.data <= -9.5)
        self._ax_pos, self._ax_code = pos, (-pattern.data[pos] - 10.0).round().astype(int)
        data = pattern.data.copy()
        data[pos] = -np.concatenate([Ad.ravel(), Bd.ravel()])[self._ax_code]
        self._ax_data = data.copy()  # the values as set up; the updates rewrite the blocks' entries only
        return sp.csc_matrix((data, pattern.indices.copy(), pattern.indptr.copy()), shape=pattern.shape)

    def _push_model(self, Ad: np.ndarray, Bd: np.ndarray) -> None:
        """The prediction model's ``Ad``, ``Bd`` (unscaled) into the QP and the input target (they
        stand until the next push; see :attr:`RLSSettings.push_rtol`)."""
        sc, isc = self._scale, 1.0 / self._scale
        vals = np.concatenate([(sc[:, None] * Ad * isc[None, :]).ravel(), (sc[:, None] * Bd).ravel()])
        data = self._ax_data
        data[self._ax_pos] = -vals[self._ax_code]
        self._solver.update(Ax=data)
        self.zoh = ZOHModel(self.Ts, Ad, Bd, self._nominal.Gamma)
        self._Bd_pinv = np.linalg.pinv(Bd)
        self.model_updates += 1

    # ------------------------------------------------------------------ learning
    def regressor(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``xi(x, u)`` (q,): the blocks of :attr:`RLSSettings.regressors`, scaled."""
        parts = []
        for b in self.rls_settings.regressors:
            parts.append(x / self._xs if b == "x" else u / self._us if b == "u" else
                         np.asarray(self.basis(x[None, :]), float)[0] if b == "basis" else np.ones(1))
        return np.concatenate(parts)

    def learned(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad', Bd', sigma_0)``: the learned model at the state ``x``; ``sigma_0 = Theta_phi phi(x) + theta_0``
        [input units] is the uncertainty's part that is neither linear in ``x`` nor in ``u``."""
        z, th, bl = self._nominal, self.rls.theta, self._blocks
        Ad, Bd = z.Ad.copy(), z.Bd.copy()
        if "x" in bl:
            Ad = Ad + z.Bd @ (th[:, bl["x"]] / self._xs[None, :])
        if "u" in bl:
            Bd = z.Bd @ (np.eye(self.m) + th[:, bl["u"]] / self._us[None, :])
        s0 = np.zeros(self.m)
        if "basis" in bl:
            s0 = s0 + th[:, bl["basis"]] @ np.asarray(self.basis(x[None, :]), float)[0]
        if "bias" in bl:
            s0 = s0 + th[:, bl["bias"]][:, 0]
        return Ad, Bd, s0

    def _solve(self, x0: np.ndarray, xr: np.ndarray, ur: np.ndarray, wk: np.ndarray | None,
               u_prev: np.ndarray | None, max_step: np.ndarray) -> np.ndarray:
        z = self._nominal
        # learn from the interval just ended (the nominal model's one-step error, in input units)
        if self._x is not None and u_prev is not None and np.isclose(self._elapsed, self.Ts, rtol=1e-9):
            e = self._nominal_pinv @ (x0 - z.Ad @ self._x - z.Bd @ u_prev - z.Gamma @ self.model.D)
            self.rls.update(self.regressor(self._x, u_prev), e)
        if self.rls.count >= self.rls_settings.min_samples:
            Ad, Bd, s0 = self.learned(x0)
            gain = np.eye(self.m) + (self.rls.theta[:, self._blocks["u"]] / self._us[None, :]
                                     if "u" in self._blocks else 0.0)
            # push a model that moved (the QP's update and the target's pseudo-inverse are the cost)
            tol = self.rls_settings.push_rtol
            moved = (self._pushed is None or tol == 0
                     or np.max(np.abs(Ad - self._pushed[0])) > tol * np.max(np.abs(self._pushed[0]))
                     or np.max(np.abs(Bd - self._pushed[1])) > tol * np.max(np.abs(self._pushed[1])))
            if moved and np.min(np.linalg.svd(gain, compute_uv=False)) >= self.rls_settings.min_input_gain:
                self._push_model(Ad, Bd)
                self._pushed = (Ad, Bd)
            # the learned constant and nonlinear part, as the MPC's disturbance rate [state units / s]
            self._d = self._gamma_inv @ (z.Bd @ s0)
        return super()._solve(x0, xr, ur, wk, u_prev, max_step)

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, w: Any = None, u_applied: Any = None) -> np.ndarray:
        """:meth:`MPCController.step`, learning from the interval just ended before the solve."""
        try:
            elapsed = float(t) - self._t if self._t is not None else self.Ts
        except (TypeError, ValueError):
            elapsed = float("nan")  # the base refuses the time with a clear error
        self._elapsed = elapsed
        return super().step(t, x, x_ref, u_ref, w=w, u_applied=u_applied)

    @property
    def theta(self) -> np.ndarray:
        """The estimate ``Theta`` (m, q) on the scaled regressor."""
        return self.rls.theta.copy()
