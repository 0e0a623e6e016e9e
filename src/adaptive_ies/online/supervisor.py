"""The online controller's supervisor: a stated safe set, and the nominal controller outside it.

When the tracking error ``e = x - x_r`` or an adaptive estimate leaves the safe set, the supervisor
puts ``Theta`` back to the nominal gains (the nominal controller then acts, ``u = Theta_nominal xi``),
freezes adaptation and records the event; it stays so until :meth:`OnlineController.rearm
<adaptive_ies.online.controller.OnlineController.rearm>`. The checks run on good measurements
only (a faulted call is handled by the fault ride-through).

The check and the switch to the nominal controller are :func:`supervise`, compiled by numba over
the controller's packed buffers (:func:`adaptive_ies.online.kernel.pack_buffers`): the online
controller calls it after each good call (:func:`check`) and the compiled sampled-data loop
(:mod:`adaptive_ies.online.sampled_kernel`) calls the same function inside its loop, so both paths
leave the safe set at the same sample with the same record (:func:`event`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._lazy import njit
from ..exceptions import ValidationError
from ..laws.registry import LAWS
from ..simulation.equations import LAW_FLAG
from .kernel import C_ADAPTIVE

__all__ = ["SupervisorSettings", "SupervisorRecord", "supervise", "supervisor_slots", "event", "check",
           "INSIDE", "ERROR", "THETA", "SLOT_NAMES"]

#: :func:`supervise`'s return codes: inside the safe set, a tracking error beyond its bound,
#: ``Theta`` too far from the nominal gains.
INSIDE, ERROR, THETA = 0, 1, 2
#: The action recorded with every event.
ACTION = "nominal controller, adaptation frozen"

#: The entries of :func:`supervisor_slots` by name: where the float buffer holds ``x_good``,
#: ``x_r``, ``Theta``, ``xi``, ``u``, the output and the adaptation switch, then ``n``, ``m``,
#: ``q``, then the int buffer's flag of each registered law that gives an input (those the
#: nominal controller switches off, :attr:`Law.gives_input <adaptive_ies.laws.base.Law.gives_input>`).
SLOT_NAMES = ("x_good", "x_r", "theta", "xi", "u", "out", "adaptive", "n", "m", "q")
AT_XG, AT_XR, AT_TH, AT_XI, AT_U, AT_OUT, AT_AD, AT_N, AT_M, AT_Q = range(len(SLOT_NAMES))
#: the first of the input laws' flags in :func:`supervisor_slots`
AT_INPUTS = len(SLOT_NAMES)
#: the registered laws that give an input, whose flags a trip clears
INPUT_LAWS = tuple(law.name for law in LAWS if law.gives_input)


@dataclass(frozen=True)
class SupervisorSettings:
    """The safe set of :class:`~adaptive_ies.online.controller.OnlineController`.

    Parameters
    ----------
    max_error : float or sequence of float
        Bound on ``|e_i| = |x_i - x_r,i|`` per state [state units] (one for all, or one per state);
        ``inf``: unchecked.
    max_theta : float
        Bound on ``||Theta - Theta_nominal||`` (Frobenius, adapted columns) [gain units]; ``inf``:
        unchecked.
    """

    max_error: Any = math.inf
    max_theta: float = math.inf

    def resolved(self, n: int) -> tuple[np.ndarray, float]:
        """``(max_error (n,), max_theta)``, checked."""
        err = np.broadcast_to(np.asarray(self.max_error, dtype=float), (n,)) if np.ndim(self.max_error) == 0 else \
            np.asarray(self.max_error, dtype=float)
        if err.shape != (n,) or np.any(np.isnan(err)) or np.any(err <= 0):
            raise ValidationError(f"supervisor.max_error: give one bound > 0 per state ({n}) or one for all, "
                                  f"got {self.max_error!r}")
        mt = float(self.max_theta)
        if math.isnan(mt) or mt <= 0:
            raise ValidationError(f"supervisor.max_theta: give a bound > 0 (inf: unchecked), got {self.max_theta!r}")
        return err.copy(), mt


@dataclass
class SupervisorRecord:
    """What the supervisor did: its events (time [s], reason) and whether it holds the nominal controller."""

    tripped: bool = False
    events: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{"tripped": bool, "events": [{"t": s, "reason": str}, ...]}``."""
        return {"tripped": self.tripped, "events": [dict(e) for e in self.events]}


def supervisor_slots(ctl: Any) -> np.ndarray:
    """Where :func:`supervise` finds an online controller's blocks in its packed buffers, by
    :data:`SLOT_NAMES` (int64, shape ``(AT_INPUTS + len(INPUT_LAWS),)``, the same for every
    controller: a law the controller has not keeps its flag at 0)."""
    def at(view: np.ndarray, base: np.ndarray) -> int:
        return (view.__array_interface__["data"][0] - base.__array_interface__["data"][0]) // view.itemsize

    B, J, S, off = ctl._B, ctl._J, ctl._S, ctl._off
    s0, f0 = at(S, B), at(ctl._F, J)
    return np.array([s0 + off["x_good"], s0 + off["x_r"], s0 + off["theta"], s0 + off["xi"], s0 + off["u"],
                     at(ctl._out, B), at(ctl._C, B) + C_ADAPTIVE, ctl.n, ctl.m, ctl.q]
                    + [f0 + LAW_FLAG[name] for name in INPUT_LAWS], dtype=np.int64)


@njit(cache=True)
def supervise(B, J, at, max_error, max_theta, theta_nominal, adapted, info):
    """Check the safe set after a good call and, outside it, put the nominal controller in.

    Parameters
    ----------
    B, J : ndarray
        The controller's float and int buffers (:func:`adaptive_ies.online.kernel.pack_buffers`),
        changed in place on a trip.
    at : ndarray of int64
        :func:`supervisor_slots`.
    max_error : ndarray, shape (n,)
        Bound on ``|e_i| = |x_good,i - x_r,i|`` [state units] (inf: unchecked).
    max_theta : float
        Bound on the Frobenius norm of ``Theta - Theta_nominal`` over the adapted entries [gain units].
    theta_nominal : ndarray, shape (m q,)
        The nominal gains, row-major.
    adapted : ndarray of bool, shape (m q,)
        The adapted entries of ``Theta``.
    info : ndarray, shape (3,)
        Receives, on a trip, the state's index (``ERROR``), the value beyond the bound (``e_i`` or
        the distance) and the bound.

    Returns
    -------
    int
        ``INSIDE``, or why it tripped (``ERROR`` before ``THETA``). On a trip ``Theta`` is the
        nominal gains, adaptation and the added laws' inputs are off, and the output and the held
        input are the nominal law ``Theta_nominal xi``.
    """
    o_xg, o_xr, o_th, o_xi, o_u, o_out, o_ad = at[AT_XG], at[AT_XR], at[AT_TH], at[AT_XI], at[AT_U], at[AT_OUT], at[AT_AD]
    n, m, q = at[AT_N], at[AT_M], at[AT_Q]
    outside = False
    for j in range(n):
        if not abs(B[o_xg + j] - B[o_xr + j]) <= max_error[j]:
            outside = True
    code = INSIDE
    if outside:
        # the state furthest beyond its bound, relative to it (the first NaN, as numpy's argmax)
        worst, big = -1, 0.0
        for j in range(n):
            v = abs(B[o_xg + j] - B[o_xr + j]) / max_error[j]
            if math.isnan(v):
                worst = j
                break
            if worst < 0 or v > big:
                worst, big = j, v
        info[0], info[1], info[2] = worst, B[o_xg + worst] - B[o_xr + worst], max_error[worst]
        code = ERROR
    else:
        s = 0.0
        for c in range(m * q):
            if adapted[c]:
                d = B[o_th + c] - theta_nominal[c]
                s += d * d
        dist = math.sqrt(s)
        if not dist <= max_theta:
            info[0], info[1], info[2] = -1.0, dist, max_theta
            code = THETA
    if code == INSIDE:
        return code
    # the nominal controller from now on: nominal gains, adaptation frozen, no added law's input
    for c in range(m * q):
        B[o_th + c] = theta_nominal[c]
    B[o_ad] = 0.0
    for f in range(AT_INPUTS, at.shape[0]):
        J[at[f]] = 0
    for a in range(m):
        v = 0.0
        for c in range(q):
            v += theta_nominal[a * q + c] * B[o_xi + c]
        B[o_out + a] = v
        B[o_u + a] = v
    return code


def event(t: float, code: int, info: np.ndarray) -> dict[str, Any]:
    """The record of a trip at ``t`` [s] from :func:`supervise`'s code and ``info``."""
    if code == ERROR:
        i = int(info[0])
        reason = f"tracking error of state {i} is {info[1]:.4g}, beyond the safe bound {info[2]:.4g}"
    else:
        reason = f"||Theta - Theta_nominal|| = {info[1]:.4g}, beyond the safe bound {info[2]:.4g}"
    return {"t": float(t), "reason": reason, "action": ACTION}


def check(ctl: Any, t: float) -> None:
    """The supervisor of the online controller ``ctl`` after its good call at ``t`` [s]:
    :func:`supervise`, and the event in ``ctl.supervisor`` on a trip."""
    slots = ctl.__dict__.get("_supervisor_slots")
    if slots is None:
        slots = ctl._supervisor_slots = supervisor_slots(ctl)
        ctl._supervisor_info = np.zeros(3)
    max_error, max_theta = ctl._sup
    fn = supervise
    if getattr(ctl, "engine", None) == "interpreted":  # a restarted runtime's first ticks load no compiled code
        fn = _interpreted_supervise()
    code = fn(ctl._B, ctl._J, slots, max_error, max_theta, ctl._theta_nominal, ctl._adapted, ctl._supervisor_info)
    if code != INSIDE:
        ctl.supervisor.tripped = True
        ctl.supervisor.events.append(event(t, code, ctl._supervisor_info))


@functools.cache
def _interpreted_supervise() -> Any:
    """:func:`supervise`'s own source run by the interpreter (:mod:`adaptive_ies.online.interpreted`),
    made once a process: the controller's engine ``"interpreted"`` calls it until its switch."""
    from .interpreted import interpreted

    return interpreted(supervise)
