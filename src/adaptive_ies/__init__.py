"""adaptive-ies: model-reference adaptive control for integrated energy systems.

The names below are the public API; submodules hold the rest (``adaptive_ies.control.design``,
``adaptive_ies.studies.study``, ``adaptive_ies.models.identification``, ...). Each name's module is
imported the first time the name is used (:mod:`adaptive_ies._lazy`), so that a command imports only
what it runs (a restarted ``adaptive-ies run`` none of scipy, osqp or the studies).
"""

from ._lazy import lazy_exports

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS = {
    **dict.fromkeys(("check_assumptions", "controllability"), ".control.design"),
    **dict.fromkeys(("LQRTracker", "lqr", "lyap"), ".control.lqr"),
    **dict.fromkeys(("Controller", "MRACSettings", "ReferenceModel", "lqr_controller", "mrac_controller"),
                    ".control.mrac"),
    **dict.fromkeys(("AdaptiveIESError", "BasisExpressionError", "DataError", "DesignError", "ScenarioError",
                     "SimulationDivergedError", "ValidationError"), ".exceptions"),
    **dict.fromkeys(("Basis", "expression_basis", "named_basis"), ".models.basis"),
    **dict.fromkeys(("Experiment", "ReferenceTrajectory", "load_teds_csv", "synthetic_experiment"), ".models.data"),
    **dict.fromkeys(("LinearModel", "ghx_model"), ".models.linear"),
    **dict.fromkeys(("EntryScaling", "Plant", "perturb"), ".models.plant"),
    "SolverOptions": ".simulation.integrate",
    "Metrics": ".simulation.metrics",
    **dict.fromkeys(("BatchResult", "SimulationResult"), ".simulation.results"),
    **dict.fromkeys(("simulate", "simulate_batch"), ".simulation.simulate"),
    **dict.fromkeys(("Scenario", "load_scenario"), ".studies.scenario"),
    # Deployment (issue 11): actuators, feasibility of a task within their limits, per-input metrics.
    **dict.fromkeys(("FeasibilityReport", "feasibility"), ".control.feasibility"),
    **dict.fromkeys(("Actuators", "ghx_actuators"), ".models.actuators"),
    **dict.fromkeys(("ActuatorMetrics", "actuator_metrics"), ".simulation.actuator_metrics"),
    "feasible_reference": ".studies.references",
    # Any policy as the nominal controller of the MRAC augmentation (issue 24).
    **dict.fromkeys(("PolicyController", "policy_controller"), ".online.policy"),
}

__all__ = sorted(_EXPORTS) + ["__version__"]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
