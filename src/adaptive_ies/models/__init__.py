"""Models of the plant: linear models, the plant with matched uncertainty, bases, data and identification.

This layer knows nothing of controllers or simulation. The names below are imported on first use
(:mod:`adaptive_ies._lazy`).
"""

from .._lazy import lazy_exports

_EXPORTS = {
    **dict.fromkeys(("Basis", "expression_basis", "named_basis"), ".basis"),
    **dict.fromkeys(("Experiment", "ReferenceTrajectory", "load_teds_csv", "synthetic_experiment"), ".data"),
    **dict.fromkeys(("LinearModel", "ghx_model"), ".linear"),
    **dict.fromkeys(("EntryScaling", "Plant", "perturb"), ".plant"),
    **dict.fromkeys(("Actuators", "ghx_actuators"), ".actuators"),
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
