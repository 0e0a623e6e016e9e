"""adaptive-ies: model-reference adaptive control for integrated energy systems.

The names below are the public API; submodules hold the rest (``adaptive_ies.design``,
``adaptive_ies.study``, ``adaptive_ies.identification``, ...).
"""

from .basis import Basis, expression_basis, named_basis
from .data import Experiment, ReferenceTrajectory, load_teds_csv, synthetic_experiment
from .design import check_assumptions, controllability
from .exceptions import (
    AdaptiveIESError,
    BasisExpressionError,
    DataError,
    DesignError,
    ScenarioError,
    SimulationDivergedError,
    ValidationError,
)
from .integrate import SolverOptions
from .lqr import LQRTracker, lqr, lyap
from .metrics import Metrics
from .models import LinearModel, ghx_model
from .mrac import Controller, MRACSettings, ReferenceModel, lqr_controller, mrac_controller
from .plant import EntryScaling, Plant, perturb
from .results import BatchResult, SimulationResult
from .scenario import Scenario, load_scenario
from .simulate import simulate, simulate_batch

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
