"""A steady-state Kalman filter on the nominal model as the state estimate (issue 22, item 4).

The measured states carry noise (:mod:`adaptive_ies.models.noise`); :class:`SteadyStateKalman`
estimates them from the measurement and the input the plant held, on the nominal model discretised
exactly for a zero-order hold (:func:`~adaptive_ies.control.discrete.zoh`). Every state is measured
(``C = I``): the filter's only job is to weigh the model's prediction against the measurement.
:class:`Estimated` puts it in front of any controller of the sampled loop
(:func:`~adaptive_ies.online.sampled.simulate_sampled`): the controller sees the estimate.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..models.linear import LinearModel
from .discrete import zoh

__all__ = ["Estimated", "SteadyStateKalman"]


class SteadyStateKalman:
    """The stationary Kalman filter of ``x_{k+1} = A_d x_k + B_d u_k + d_d + w_k``, ``y_k = x_k + v_k``.

    ``P`` solves the discrete algebraic Riccati equation of the prediction error
    (:func:`scipy.linalg.solve_discrete_are`), the gain is ``K = P (P + R)^-1`` and at each sample

        x_pred = A_d x_hat + B_d u + d_d     (u: the input held since the last sample)
        x_hat  = x_pred + K (y - x_pred).

    (python-control's ``dlqe`` gives the predictor's gain ``A_d K`` of the same filter.)

    Parameters
    ----------
    model : LinearModel
        The nominal model (no exogenous inputs).
    dt : float
        Sample period [s].
    process_std, measurement_std : array_like (n,)
        Standard deviations of ``w`` (per sample) and ``v`` [state units]; ``measurement_std > 0``.
    """

    def __init__(self, model: LinearModel, dt: float, process_std: Any, measurement_std: Any):
        from scipy.linalg import solve_discrete_are

        if not isinstance(model, LinearModel):
            raise ValidationError(f"SteadyStateKalman: expected a LinearModel, got {type(model).__name__}")
        if model.n_exogenous:
            raise ValidationError("SteadyStateKalman: the model has measured exogenous inputs; give one without")
        n = model.n_states
        q = np.broadcast_to(np.asarray(process_std, float), (n,))
        r = np.broadcast_to(np.asarray(measurement_std, float), (n,))
        if not (np.all(np.isfinite(q)) and np.all(q >= 0) and np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValidationError(f"SteadyStateKalman: process_std must be >= 0 and measurement_std > 0, finite, "
                                  f"{n} each; got {q.tolist()} and {r.tolist()}")
        d = zoh(model, dt)
        self.Ad, self.Bd, self.dd = d.Ad, d.Bd, d.Gamma @ model.D
        self.Q, self.R = np.diag(q ** 2), np.diag(r ** 2)
        self.P = solve_discrete_are(self.Ad.T, np.eye(n), self.Q, self.R)
        self.K = np.linalg.solve((self.P + self.R).T, self.P.T).T
        self.n, self.m = n, model.n_inputs
        self.x_hat: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the estimate: the next measurement is taken as it is."""
        self.x_hat = None

    def update(self, y: Any, u_held: Any = None) -> np.ndarray:
        """The estimate at this sample from the measurement ``y`` (n,) and the input held since the last.

        The first call (or one with ``u_held`` None) starts from the measurement itself.
        """
        y = np.asarray(y, float).reshape(self.n)
        if self.x_hat is None or u_held is None:
            self.x_hat = y.copy()
        else:
            pred = self.Ad @ self.x_hat + self.Bd @ np.asarray(u_held, float).reshape(self.m) + self.dd
            self.x_hat = pred + self.K @ (y - pred)
        return self.x_hat.copy()


class Estimated:
    """``controller`` fed the Kalman estimate instead of the measurement: a ``step()`` controller.

    ``controller`` is a :class:`~adaptive_ies.control.mrac.Controller` (run by its own
    :class:`~adaptive_ies.online.controller.OnlineController`) or any object with ``step(t, x,
    x_ref, u_ref, ...)`` (the MPC: its horizon ``N`` and period ``Ts`` are passed on so the loop
    gives it its preview). The filter is told the input the actuators applied (``u_applied``).
    """

    def __init__(self, controller: Any, kalman: SteadyStateKalman, *, name: str | None = None,
                 supervisor: Any = None):
        from .mrac import Controller
        from ..online.controller import OnlineController

        if not isinstance(kalman, SteadyStateKalman):
            raise ValidationError(f"Estimated: kalman must be a SteadyStateKalman, got {type(kalman).__name__}")
        self.kalman = kalman
        self._online = isinstance(controller, Controller)
        self.inner = OnlineController(controller, supervisor=supervisor) if self._online else controller
        if not self._online and not callable(getattr(controller, "step", None)):
            raise ValidationError(f"Estimated: the controller needs step(); got {type(controller).__name__}")
        params = set(inspect.signature(self.inner.step).parameters)
        self._kw = {k for k in ("w", "u_applied") if k in params}
        self.N, self.Ts = getattr(controller, "N", 0), getattr(controller, "Ts", 0.0)
        self.k = getattr(controller, "k", 0)
        self.name = name or f"{getattr(controller, 'name', type(controller).__name__)}+kalman"

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, w: Any = None, u_applied: Any = None) -> np.ndarray:
        """The controller's input at the estimate of ``x`` (the measurement)."""
        x_hat = self.kalman.update(x, u_applied)
        kw = {k: v for k, v in (("w", w), ("u_applied", u_applied)) if k in self._kw and v is not None}
        return np.asarray(self.inner.step(t, x_hat, x_ref, u_ref, **kw), float)
