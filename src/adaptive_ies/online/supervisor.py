"""The online controller's supervisor: a stated safe set, and the nominal controller outside it.

When the tracking error ``e = x - x_r`` or an adaptive estimate leaves the safe set, the supervisor
puts ``Theta`` back to the nominal gains (the nominal controller then acts, ``u = Theta_nominal xi``),
freezes adaptation and records the event; it stays so until :meth:`OnlineController.rearm
<adaptive_ies.online.controller.OnlineController.rearm>`. The checks run on good measurements
only (a faulted call is handled by the fault ride-through).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..exceptions import ValidationError

__all__ = ["SupervisorSettings", "SupervisorRecord"]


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
