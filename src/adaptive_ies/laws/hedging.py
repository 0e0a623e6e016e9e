"""Pseudo-control hedging (Johnson & Calise), declared as a law of the loop.

The reference model is moved by the actuators' shortfall, so that it asks only for what the
saturated (or lagged) actuators deliver and the adaptive law does not learn from a tracking error
that no gain could remove (Johnson & Calise, "Limited authority adaptive flight control for
reusable launch vehicles", J. Guidance, Control and Dynamics 26(6), 2003):

``dx_r/dt = A_m x_r + B_m r + d_m + E_m w [- L (x - x_r)] + B_h (u - u_cmd)``

with ``u_cmd = Theta xi`` the command and ``u`` the applied input (clipped to the actuators'
limits, or a lagged actuator's state), the sign of the augmented error's ``du = u - u_cmd``
(:mod:`adaptive_ies.control.modifications`), and ``B_h = B_r`` (the nominal input matrix): the
hedge is the nominal model's response to the input it did not get. With the command within the
limits, ``du = 0`` and the law is the plain direct MRAC.

* Continuous loop: the hook ``"reference"`` adds ``B_h (u - u_cmd)`` to ``dx_r/dt`` at every stage.
* Online controller and sampled loops: the hook ``"forcing"`` adds ``B_h du`` to the reference
  model's forcing over the interval, ``du = u_applied - u_cmd`` of the interval just ended, held
  (``u_applied`` is the ``u_applied`` given to :meth:`OnlineController.step
  <adaptive_ies.online.controller.OnlineController.step>`; without it ``du = 0``).
* No state of its own: its checkpoint and results are the loop's (``x_r`` is the hedged model).

Scenario key: ``hedging = true`` in ``[controller]`` (a direct MRAC; it needs an ``[actuators]``
table with a finite limit). In code: :func:`with_hedging`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .._lazy import njit
from ..exceptions import DesignError
from .base import Block, Law, law_slots
from .core import CLIP, LAG, M_, N_, O_DU, O_F0, O_U, O_UC

__all__ = ["HEDGING", "Hedging", "with_hedging"]

jit = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)

#: its run constants: the hedge's input matrix B_h (n m, row-major)
CONSTANTS = (Block("B_h", lambda d: d["n"] * d["m"], lambda d: (d["n"], d["m"])),)
#: its slots of ``I`` relative to its first (``lb``, what the hook points pass)
B_H = law_slots((), (), CONSTANTS).const["B_h"]


@dataclass(frozen=True, eq=False)
class Hedging:
    """The hedge of one controller: ``B_h`` (n, m), the input matrix of the hedge term."""

    B_h: np.ndarray

    def packed(self) -> np.ndarray:
        """Its run constants (the declared ``CONSTANTS``): ``B_h`` row-major."""
        return np.ascontiguousarray(self.B_h, dtype=float).reshape(-1)


def _check(design: Hedging, controller: Any, actuators: Any) -> None:
    """Hedging needs a direct MRAC and actuators with a finite limit (else it never acts)."""
    if controller.l1 is not None or not controller.adaptive:
        raise DesignError("hedging: pseudo-control hedging is for the direct MRAC (controller.kind = 'mrac' with "
                          "adaptation); remove hedging = true")
    n, m = controller.reference.A_m.shape[0], controller.theta0.shape[0]
    if np.shape(design.B_h) != (n, m) or not np.all(np.isfinite(design.B_h)):
        raise DesignError(f"hedging: B_h must be a finite ({n}, {m}) matrix, got shape {np.shape(design.B_h)}")
    limited = actuators is not None and (np.any(np.isfinite(actuators.lower)) or np.any(np.isfinite(actuators.upper))
                                         or np.any(np.asarray(getattr(actuators, "tau", 0.0)) > 0))
    if not limited:
        raise DesignError("hedging: pseudo-control hedging moves the reference model by the actuators' shortfall "
                          "u - u_cmd, which is zero without actuator limits; add an [actuators] table with finite "
                          "lower and upper limits (or preset = \"ghx\"), or remove hedging = true")


def _from_scenario(keys: dict[str, Any], controller: Any, nominal: Any, actuators: Any) -> Hedging | None:
    """``hedging = true``: the hedge with ``B_h = B_r``, checked."""
    if not keys.get("hedging", False):
        return None
    design = Hedging(np.array(nominal.B, dtype=float))
    _check(design, controller, actuators)
    return design


def with_hedging(controller: Any, B_h: Any, actuators: Any = None) -> Any:
    """``controller`` with pseudo-control hedging of input matrix ``B_h`` (n, m; usually the nominal
    ``B_r``). With ``actuators`` given, its design checks run (see the module docstring)."""
    design = Hedging(np.array(B_h, dtype=float))
    if actuators is not None:
        _check(design, controller, actuators)
    return replace(controller, laws={**controller.laws, "hedging": design})


@jit
def hedge_reference(z, W, I, F, out, row, lb):
    """``dx_r/dt += B_h (u - u_cmd)`` in ``out[row, n:2n]`` (the continuous loop; ``u``, ``u_cmd`` in ``W``)."""
    if F[CLIP] == 0 and F[LAG] == 0:
        return  # ideal actuators: u = u_cmd (and u_cmd is not kept)
    n, m = I[N_], I[M_]
    o_bh, o_u, o_uc = I[lb + B_H], I[O_U], I[O_UC]
    for i in range(n):
        s = 0.0
        for a in range(m):
            s += W[o_bh + i * m + a] * (W[o_u + a] - W[o_uc + a])
        out[row, n + i] += s


@jit
def hedge_forcing(W, I, F, lb):
    """The forcing ``f += B_h du`` at ``W[O_F0:]``, ``du = u_applied - u_cmd`` held over the interval (online)."""
    n, m = I[N_], I[M_]
    o_bh, o_du, o_f0 = I[lb + B_H], I[O_DU], I[O_F0]
    for i in range(n):
        s = 0.0
        for a in range(m):
            s += W[o_bh + i * m + a] * W[o_du + a]
        W[o_f0 + i] += s


HEDGING = Law(
    name="hedging",
    title="pseudo-control hedging",
    constants=CONSTANTS,
    hooks={"reference": hedge_reference, "forcing": hedge_forcing},
    scenario_keys={"hedging": "bool"},
    from_scenario=_from_scenario,
    check=_check,
)
