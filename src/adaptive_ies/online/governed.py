"""Any controller wearing a reference governor (:mod:`adaptive_ies.control.governor`).

:class:`Governed` governs the reference at each sample, then hands the governed pair to the
controller it wraps: a controller with ``step(t, x, x_ref, u_ref, *, w=None, u_applied=None)`` (the
MPC, the PID), or a :class:`~adaptive_ies.control.mrac.Controller` (MRAC, L1), which it runs through
an :class:`~adaptive_ies.online.controller.OnlineController`. It is itself such a step controller, so
:func:`~adaptive_ies.online.sampled.simulate_sampled` and a live loop run it unchanged.
"""

from __future__ import annotations

import inspect
import math
import time
from typing import Any

import numpy as np

from ..control.governor import ReferenceGovernor
from ..control.mrac import Controller
from ..exceptions import ValidationError
from ..laws.registry import LAWS
from .controller import FaultSettings, OnlineController

__all__ = ["Governed"]


class Governed:
    """Any controller wearing a reference governor: ``step`` governs the reference, then delegates.

    Parameters
    ----------
    controller : Controller or object with ``step``
        A :class:`~adaptive_ies.control.mrac.Controller` (MRAC, L1; run by an
        :class:`~adaptive_ies.online.controller.OnlineController` built here, with ``faults`` and
        ``supervisor``), or a controller with ``step(t, x, x_ref, u_ref, *, w=None, u_applied=None)``.
        A preview (``x_ref`` of shape (L, n)) is cut to its first row: the governed reference is held.
    governor : ReferenceGovernor
        The governor (one per run: it keeps state).
    faults, supervisor : optional
        Passed to the :class:`~adaptive_ies.online.controller.OnlineController` of a ``Controller``.
    name : str, optional
        The run's name (the controller's name with ``_governed`` if omitted).

    Attributes
    ----------
    step_times : ndarray
        Wall time of every call that advanced time [s]: the governor and the controller together.
    """

    def __init__(self, controller: Any, governor: ReferenceGovernor, *, faults: Any = None, supervisor: Any = None,
                 name: str | None = None):
        if not isinstance(governor, ReferenceGovernor):
            raise ValidationError(f"Governed: governor must be a ReferenceGovernor, got {type(governor).__name__}")
        self.governor = governor
        self.inner = controller
        self._period = None
        if isinstance(controller, Controller):
            self._online = OnlineController(controller, faults or FaultSettings(), supervisor=supervisor)
            # a law acting at the samples at a fixed period (L1's piecewise law) needs calls at that period
            self._period = next(((law.title, Ts) for law in LAWS if (Ts := law.sample_period(controller)) is not None),
                                None)
            step = self._online.step
            base = controller.name
        else:
            if supervisor is not None or faults is not None:
                raise ValidationError("Governed: faults and supervisor apply to a Controller run online; a step() "
                                      "controller has its own")
            step = getattr(controller, "step", None)
            if not callable(step):
                raise ValidationError(f"Governed: the controller must be a Controller or have step(t, x, x_ref, u_ref); "
                                      f"got {type(controller).__name__}")
            self._online = None
            base = str(getattr(controller, "name", type(controller).__name__))
        params = inspect.signature(step).parameters
        self._step, self._takes_w, self._takes_ua = step, "w" in params, "u_applied" in params
        self.k = int(getattr(self._online if self._online is not None else controller, "k", 0) or 0)
        self.name = name or f"{base}_governed"
        self._u: np.ndarray | None = None
        self._t: float | None = None
        self._step_s: list[float] = []

    @property
    def step_times(self) -> np.ndarray:
        return np.array(self._step_s)

    @property
    def counts(self) -> dict[str, int]:
        """The governor's counts (:attr:`ReferenceGovernor.counts`)."""
        return dict(self.governor.counts)

    @property
    def supervisor(self) -> Any:
        """The online controller's supervisor record (None for a step controller or without one)."""
        return None if self._online is None else getattr(self._online, "supervisor", None)

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, w: Any = None, u_applied: Any = None) -> np.ndarray:
        """Govern ``(x_ref, u_ref)`` at ``t``, then return the controller's input for the governed reference."""
        started = time.perf_counter()
        n, m = self.governor.n, self.governor.m
        xr, ur = np.asarray(x_ref, float), np.asarray(u_ref, float)
        xr = xr[0] if xr.ndim == 2 else xr
        ur = ur[0] if ur.ndim == 2 else ur
        if self._period is not None and self._t is not None and t > self._t and not math.isclose(
                t - self._t, self._period[1], rel_tol=1e-6):
            title, Ts = self._period
            raise ValidationError(f"{self.name}: the {title} updates at the samples; call it every {Ts:g} s (its "
                                  f"sample_period), got an interval of {t - self._t:g} s")
        ua = u_applied if u_applied is not None else self._u
        x_v, u_v = self.governor.govern(t, x, xr, ur, u_applied=ua)
        kw: dict[str, Any] = {}
        if w is not None and self._takes_w:
            kw["w"] = w
        if u_applied is not None and self._takes_ua:
            kw["u_applied"] = u_applied
        advanced = self._t is None or t > self._t
        u = np.asarray(self._step(t, x, x_v, u_v, **kw), dtype=float).reshape(m)
        self._u, self._t = u.copy(), float(t)
        if advanced:
            self._step_s.append(time.perf_counter() - started)
        return u
