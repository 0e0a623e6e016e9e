"""Closed-loop simulation: the loop arithmetic, its compiled kernel, the integrators, metrics and results.

The names below are imported on first use (:mod:`adaptive_ies._lazy`).
"""

from .._lazy import lazy_exports

_EXPORTS = {"SolverOptions": ".integrate", "Metrics": ".metrics", "BatchResult": ".results",
            "SimulationResult": ".results", "simulate": ".simulate", "simulate_batch": ".simulate"}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
