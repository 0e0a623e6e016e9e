"""A steady-state Kalman filter on the nominal model as the state estimate (issue 22, item 4).

The measured states carry noise (:mod:`adaptive_ies.models.noise`); :class:`SteadyStateKalman`
estimates them from the measurement and the input the plant held, on the nominal model discretised
exactly for a zero-order hold (:func:`~adaptive_ies.control.discrete.zoh`). Every state is measured
(``C = I``): the filter's only job is to weigh the model's prediction against the measurement.
:class:`~adaptive_ies.online.estimated.Estimated` puts it in front of any controller of the
sampled loop (:func:`~adaptive_ies.online.sampled.simulate_sampled`): the controller sees the estimate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..models.linear import LinearModel
from .discrete import zoh

__all__ = ["SteadyStateKalman"]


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
