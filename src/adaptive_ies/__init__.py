"""adaptive-ies: model-reference adaptive control for integrated energy systems.

The names below are the public API; submodules hold the rest (``adaptive_ies.control.design``,
``adaptive_ies.studies.study``, ``adaptive_ies.models.identification``, ...).
"""

from . import _jit_cache  # noqa: F401  (first: it clears a stale numba cache before anything loads from it)
from .control.design import check_assumptions, controllability
from .control.lqr import LQRTracker, lqr, lyap
from .control.mrac import (
    Controller,
    MRACSettings,
    ReferenceModel,
    lqr_controller,
    mrac_controller,
)
from .exceptions import (
    AdaptiveIESError,
    BasisExpressionError,
    DataError,
    DesignError,
    ScenarioError,
    SimulationDivergedError,
    ValidationError,
)
from .models.basis import Basis, expression_basis, named_basis
from .models.data import (
    Experiment,
    ReferenceTrajectory,
    load_teds_csv,
    synthetic_experiment,
)
from .models.linear import LinearModel, ghx_model
from .models.plant import EntryScaling, Plant, perturb
from .simulation.integrate import SolverOptions
from .simulation.metrics import Metrics
from .simulation.results import BatchResult, SimulationResult
from .simulation.simulate import simulate, simulate_batch
from .studies.scenario import Scenario, load_scenario

__version__ = "0.1.0"

__all__ = [
    "AdaptiveIESError", "BasisExpressionError", "BatchResult", "Basis", "Controller", "DataError", "DesignError",
    "EntryScaling", "Experiment", "LQRTracker", "LinearModel", "MRACSettings", "Metrics", "Plant",
    "ReferenceModel", "ReferenceTrajectory", "Scenario", "ScenarioError", "SimulationDivergedError",
    "SimulationResult", "SolverOptions", "ValidationError", "check_assumptions", "controllability",
    "expression_basis", "ghx_model", "load_scenario", "load_teds_csv", "lqr", "lqr_controller", "lyap",
    "mrac_controller", "named_basis", "perturb", "simulate", "simulate_batch", "synthetic_experiment",
    "__version__",
]

# Deployment (issue 11): actuators, feasibility of a task within their limits, per-input metrics.
from .control.feasibility import FeasibilityReport, feasibility  # noqa: E402
from .models.actuators import Actuators, ghx_actuators  # noqa: E402
from .simulation.actuator_metrics import ActuatorMetrics, actuator_metrics  # noqa: E402
from .studies.references import feasible_reference  # noqa: E402

__all__ += ["ActuatorMetrics", "Actuators", "FeasibilityReport", "actuator_metrics", "feasibility",
            "feasible_reference", "ghx_actuators"]

# Any policy as the nominal controller of the MRAC augmentation (issue 24).
from .online.policy import PolicyController, policy_controller  # noqa: E402

__all__ += ["PolicyController", "policy_controller"]
