"""Control laws and their design: LQR, the assumption checks of the paper, MRAC, and the MPC and
PID baselines (:mod:`~adaptive_ies.control.mpc`, :mod:`~adaptive_ies.control.pid`).

A controller here is a set of arrays (:class:`~adaptive_ies.control.mrac.Controller`); the
simulation and online layers run it. The names below are imported on first use
(:mod:`adaptive_ies._lazy`): the runtime's restart imports neither the MPC's osqp nor scipy.
"""

from .._lazy import lazy_exports

_EXPORTS = {
    **dict.fromkeys(("check_assumptions", "controllability"), ".design"),
    **dict.fromkeys(("LQRTracker", "lqr", "lyap"), ".lqr"),
    **dict.fromkeys(("Controller", "MRACSettings", "ReferenceModel", "lqr_controller", "mrac_controller"), ".mrac"),
    **dict.fromkeys(("FeasibilityReport", "feasibility"), ".feasibility"),
    **dict.fromkeys(("MPCController", "MPCSettings"), ".mpc"),
    **dict.fromkeys(("PIDController", "PIDReferenceSystem", "PIDSettings", "ghx_pid_settings",
                     "pid_reference_system"), ".pid"),
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
