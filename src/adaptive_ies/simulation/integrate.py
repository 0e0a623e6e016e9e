"""Solver settings and the divergence rules shared by every integrator.

``dopri5`` (default) is the embedded Runge–Kutta 5(4) pair of
:mod:`adaptive_ies.simulation.kernel`, whose steps end exactly on every sample time (the
references are piecewise linear, so their kinks never fall inside a step). The adaptive loop is
oscillatory with a frequency that grows with ``Gamma * Q_lyap`` (spec section 5); error control
shrinks the step as it must, so the answer stays that of a tight stiff solver. For truly stiff
settings ``LSODA``, ``Radau`` and ``BDF`` from scipy integrate each run on its own, over the same
compiled right-hand side (:mod:`adaptive_ies.simulation.engine`).

Runs that diverge are frozen and reported, never returned as NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import ValidationError
from .loop import Loop

__all__ = ["SolverOptions", "METHODS", "divergence_cause", "state_scale"]

METHODS = ("dopri5", "LSODA", "Radau", "BDF")


@dataclass(frozen=True)
class SolverOptions:
    """Integration settings.

    Parameters
    ----------
    method : {"dopri5", "LSODA", "Radau", "BDF"}
        ``dopri5``: batched explicit RK 5(4) on the sample grid; others: scipy, run by run.
    rtol, atol : float
        Relative and absolute error tolerances per step.
    max_steps_per_second : float
        Guard against stiffness [steps per simulated second]; beyond it a run is stopped and
        reported (use a stiff method then).
    divergence_bound : float
        A run whose state or parameters exceed this many times the reference scale
        (``1 + max |x_ref|``) is declared divergent.
    """

    method: str = "dopri5"
    rtol: float = 1e-8
    atol: float = 1e-10
    max_steps_per_second: float = 20000.0
    divergence_bound: float = 1e6

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValidationError(f"solver method must be one of {', '.join(METHODS)}, got {self.method!r}")
        for name in ("rtol", "atol", "max_steps_per_second", "divergence_bound"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValidationError(f"solver {name} must be a positive number, got {v!r}")
        if self.rtol >= 0.1:  # a relative tolerance of 10 % or more controls no error at all
            raise ValidationError(f"solver rtol must be below 0.1, got {self.rtol!r}; the default is 1e-8")


def state_scale(loop: Loop) -> float:
    """``1 + max |x_ref| + max |z0|``: the scale the divergence bound multiplies."""
    xr = loop.x_ref.values if loop.x_ref.values is not None else loop.x_ref.sample(np.zeros(1))
    return 1.0 + float(np.max(np.abs(xr))) + float(np.max(np.abs(loop.z0)))


def divergence_cause(loop: Loop, what: str, saturated: bool = False) -> str:
    """``what`` went wrong, and the likely reason for this loop (``saturated``: an input reached its limit)."""
    if saturated:
        return (f"{what}; an input reached its actuator limit: the plant left the region that inputs within the "
                "limits can hold (start it closer to the reference, or widen the limits), or the adaptive law wound "
                "up on the saturated input (try augmented_error or projection)")
    if loop.any_adaptive:
        return (f"{what}; the adaptive loop is likely too fast or unstable for these gains "
                "(reduce Gamma*Q_lyap, add sigma-modification, or check the matching assumptions)")
    return f"{what}; the plant is likely unstable under the nominal controller"
