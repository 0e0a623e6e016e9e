"""Any policy as the nominal controller that the direct MRAC augmentation adapts around.

A policy ``pi(obs) -> u`` (an RL policy, a hand-written law) sees the observation of
:mod:`adaptive_ies.envs`, ``obs = [x, x_ref, u_ref, w]``. Around a stabilising state gain ``K`` of
the nominal model (the LQR's, for example) the MRAC of spec section 4 is written over the command

    r = pi(obs) + K x,    u = Theta_r r + Theta_phi phi(x) + Theta_x x [+ theta_1] [+ Theta_w w]

with the reference system ``dx_r/dt = A_h x_r + B_r r + D_r + E_m w``, ``A_h = A_r - B_r K``: the
nominal plant under the policy (``A_r x_r + B_r (pi(obs) + K (x_r - x))``, which is the nominal
plant driven by ``pi`` once ``x_r`` meets ``x``; with the nominal gains ``Theta_r = I``,
``Theta_x = -K`` the input is the policy's own ``u = pi(obs)``). The law, its initial estimates
and its gains are those of :func:`~adaptive_ies.control.mrac.mrac_controller` with that reference
system, so a linear policy ``pi = -K (x - x_ref) + u_ref`` gives ``r = K x_ref + u_ref`` and exactly
the MRAC around the LQR tracker. The ideal estimates match any policy: ``Theta_r* = Lambda^-1``,
``Theta_x* = B^-1 (A_h - A)``, ``theta_1* = -B^-1 (D - D_r)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from ..control.lqr import LQRTracker, is_hurwitz
from ..control.mrac import Controller, MRACSettings, ReferenceModel, mrac_controller
from ..exceptions import DesignError, ValidationError
from ..models.plant import Plant
from ..validation import as_matrix
from .controller import FaultSettings, OnlineController

__all__ = ["PolicyController", "policy_controller"]

Policy = Callable[[np.ndarray], Any]


class PolicyController:
    """The MRAC augmentation of a policy, one sample at a time (build it with :func:`policy_controller`).

    ``step(t, x, x_ref, u_ref, *, w=None, u_applied=None) -> u`` as
    :meth:`~adaptive_ies.online.controller.OnlineController.step`, so it runs in a live loop and in
    :func:`~adaptive_ies.online.sampled.simulate_sampled`.

    Attributes
    ----------
    controller : Controller
        The resolved law (its reference model takes the command ``r`` directly: ``K_r = 0``).
    online : OnlineController
        The sampled law that runs it.
    K : ndarray (m, n)
        The state gain the command is written around.
    """

    def __init__(self, controller: Controller, policy: Policy, K: np.ndarray, *, lower: Any = None,
                 upper: Any = None, faults: FaultSettings = FaultSettings(), name: str = "policy_mrac"):
        self.controller = controller
        self.policy = policy
        self.K = K
        self.name = name
        self.m, self.n = K.shape
        self.k = int(controller.reference.E_m.shape[1])
        self._scale = None if lower is None else (np.asarray(lower, float), np.asarray(upper, float))
        self.online = OnlineController(controller, faults)
        self._last_x: np.ndarray | None = None

    @property
    def theta(self) -> np.ndarray:
        """Current estimates ``Theta`` (m, q)."""
        return self.online.theta

    @property
    def x_r(self) -> np.ndarray:
        """Current reference-model state (n,)."""
        return self.online.x_r

    @property
    def faults(self) -> dict[str, int]:
        """Measurement faults seen so far, by kind."""
        return self.online.faults

    def policy_input(self, x: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray, w: Any = None) -> np.ndarray:
        """The policy's input ``pi(obs)`` [input units] (mapped from ``[-1, 1]`` when built with ``lower``/``upper``)."""
        obs = np.concatenate([x, x_ref, u_ref] + ([np.asarray(w, float).reshape(-1)] if self.k else []))
        a = np.asarray(self.policy(obs), dtype=float).reshape(-1)
        if a.shape != (self.m,) or not np.all(np.isfinite(a)):
            raise ValidationError(f"policy: expected {self.m} finite numbers from the policy, got {a.tolist()}")
        if self._scale is not None:
            lo, hi = self._scale
            a = lo + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (hi - lo)
        return a

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, t_meas: float | None = None, w: Any = None,
             u_applied: Any = None) -> np.ndarray:
        """The input to hold from time ``t`` [s] (see the class docstring)."""
        xr = np.asarray(x_ref, dtype=float).reshape(-1)
        ur = np.asarray(u_ref, dtype=float).reshape(-1)
        if xr.shape != (self.n,) or ur.shape != (self.m,):
            raise ValidationError(f"x_ref, u_ref: expected {self.n} and {self.m} numbers")
        xv = None if x is None else np.asarray(x, dtype=float).reshape(-1)
        good = xv is not None and xv.shape == (self.n,) and bool(np.all(np.isfinite(xv)))
        if good:
            self._last_x = xv
        # a faulted sample: the command from the last good measurement (x_ref before any); the
        # online controller rides the fault through as for any law
        xc = xv if good else (self._last_x if self._last_x is not None else xr)
        r = self.policy_input(xc, xr, ur, w) + self.K @ xc
        return self.online.step(t, x, xr, r, t_meas=t_meas, w=w, u_applied=u_applied)


def policy_controller(plant: Plant, policy: Policy, settings: MRACSettings = MRACSettings(), *,
                      tracker: LQRTracker | None = None, K: Any = None, lower: Any = None, upper: Any = None,
                      faults: FaultSettings = FaultSettings(), name: str = "policy_mrac") -> PolicyController:
    """Wrap ``policy`` (``obs -> u``) as the nominal controller of a direct MRAC (module docstring).

    Parameters
    ----------
    plant : Plant
        The true plant (for the ideal values and the paper's initial-estimate rule, as
        :func:`~adaptive_ies.control.mrac.mrac_controller`).
    policy : callable
        ``pi(obs)`` with ``obs = [x, x_ref, u_ref, w]`` (float64, physical units), returning the
        input (m,) [input units], or an action in ``[-1, 1]^m`` when ``lower`` and ``upper`` are given.
    settings : MRACSettings
        The adaptive law's hyper-parameters (``initial="nominal"`` starts at ``u = pi(obs)``).
    tracker : LQRTracker, optional
        Gives ``K`` (its LQR gain) when ``K`` is omitted.
    K : array_like (m, n), optional
        A state gain with ``A_r - B_r K`` Hurwitz, the linear part the command is written around.
    lower, upper : array_like (m,), optional
        The actuators' ranges for a policy that returns normalised actions (as the environments' policies).
    faults : FaultSettings
        Fault ride-through of the sampled law.
    name : str
        Label.

    Raises
    ------
    DesignError
        ``A_r - B_r K`` is not Hurwitz.
    ValidationError
        ``policy`` is not callable, neither ``K`` nor ``tracker`` given, or wrong sizes.
    """
    if not callable(policy):
        raise ValidationError(f"policy: expected a callable obs -> u, got {type(policy).__name__}")
    if not isinstance(plant, Plant):
        raise ValidationError(f"plant: expected a Plant, got {type(plant).__name__}")
    nom = plant.nominal
    n, m = nom.n_states, nom.n_inputs
    if K is None:
        if tracker is None:
            raise ValidationError("policy_controller: give K= (a stabilising state gain) or tracker=")
        K = tracker.K
    K = as_matrix("K", K, (m, n))
    A_h = nom.A - nom.B @ K
    if not is_hurwitz(A_h):
        raise DesignError(f"A_r - B_r K is not Hurwitz (eigenvalues {np.linalg.eigvals(A_h)}); give a stabilising K")
    if (lower is None) != (upper is None):
        raise ValidationError("policy_controller: give both lower and upper, or neither")
    E_m = nom.E - nom.B @ (np.linalg.pinv(nom.B) @ nom.E)
    ref = ReferenceModel(A_h, nom.B.copy(), nom.D.copy(), np.zeros((m, n)), E_m)
    ctl = mrac_controller(plant, settings, reference=ref, name=name)
    ctl = dataclasses.replace(ctl, name=name)
    return PolicyController(ctl, policy, K, lower=lower, upper=upper, faults=faults, name=name)
