"""A controller fed a state estimate instead of the measurement (issue 22, item 4).

:class:`Estimated` wraps any controller of the sampled loop with a
:class:`~adaptive_ies.control.kalman.SteadyStateKalman`: at each sample the filter takes the
measurement and the input the actuators applied, and the controller sees its estimate.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from ..control.kalman import SteadyStateKalman
from ..control.mrac import Controller
from ..exceptions import ValidationError
from .controller import OnlineController

__all__ = ["Estimated"]


class Estimated:
    """``controller`` fed the Kalman estimate instead of the measurement: a ``step()`` controller.

    ``controller`` is a :class:`~adaptive_ies.control.mrac.Controller` (run by its own
    :class:`~adaptive_ies.online.controller.OnlineController`) or any object with ``step(t, x,
    x_ref, u_ref, ...)`` (the MPC: its horizon ``N`` and period ``Ts`` are passed on so the loop
    gives it its preview). The filter is told the input the actuators applied (``u_applied``).
    """

    def __init__(self, controller: Any, kalman: SteadyStateKalman, *, name: str | None = None,
                 supervisor: Any = None):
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
        #: The sampled loop records :attr:`theta` at every sample where the wrapped controller declares it
        #: (the one-step law's least-squares estimate), so a long run's drift is measured through the filter too.
        self.record_theta = bool(getattr(self.inner, "record_theta", False))

    @property
    def theta(self) -> np.ndarray:
        """The wrapped controller's estimate (its own copy), where it has one."""
        if not hasattr(self.inner, "theta"):
            raise AttributeError(f"{type(self.inner).__name__} has no theta")
        return np.asarray(self.inner.theta, float)

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, w: Any = None, u_applied: Any = None) -> np.ndarray:
        """The controller's input at the estimate of ``x`` (the measurement)."""
        x_hat = self.kalman.update(x, u_applied)
        kw = {k: v for k, v in (("w", w), ("u_applied", u_applied)) if k in self._kw and v is not None}
        return np.asarray(self.inner.step(t, x_hat, x_ref, u_ref, **kw), float)
