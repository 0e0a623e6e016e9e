"""The deployment study: what is deployable on TEDS within the actuators' limits (issue 11, 13).

The paper's study (:mod:`.reproduce`) lets the inputs take any value. This one puts every controller
behind the GHX actuators (:func:`~adaptive_ies.models.actuators.ghx_actuators`) and asks, for

* two cases: ``no_disturbance`` and ``matched_disturbance`` with ``theta_lr = 0.1 I`` (the paper's
  ``I`` needs +-1 of each input to cancel, more than the valve's whole range);
* two references: ``paper`` (the filtered experiment) and ``feasible``
  (:func:`~adaptive_ies.studies.references.feasible_reference`);
* two rates: ``continuous`` (:func:`~adaptive_ies.simulation.simulate.simulate_batch` with the
  magnitude limits) and ``1s`` (:func:`~adaptive_ies.online.sampled.simulate_sampled` at the
  experiment's 1 s samples with the whole actuator model: rate and magnitude limits);
* eight controllers (:data:`CONTROLLERS`); the two MPCs and ``mrac_cl`` run at ``1s`` only
  (:data:`SAMPLED_ONLY`);

how well each tracks (``wmae`` against ``optimal``, the clairvoyant bound of :mod:`.optimal`), what
it asks of the actuators, whether exact tracking is possible at all
(:func:`~adaptive_ies.control.feasibility.feasibility`) and, for the three adaptive laws
(:data:`ADAPTIVE_LAWS`), how close their estimates come to the ideal ones
(:func:`parameter_traces`). ``mu = 1.5`` is the main point and the sweep runs ``mu`` over
:data:`SWEEP_MULTIPLIERS`.

Every run's metrics are computed as soon as its batch ends and only the trajectories the figures
show are kept (mu = 1.5, and the last feasible sweep point of the ``feasible`` reference).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from ..control.concurrent import ConcurrentSettings
from ..control.feasibility import feasibility
from ..control.governor import GovernorSettings, ReferenceGovernor
from ..control.l1 import L1Settings, check_l1_condition, l1_design
from ..control.mpc import MPCController, MPCSettings
from ..control.mpc_adaptive import AdaptiveMPC, RLSSettings
from ..control.mrac import Controller, MRACSettings, l1_controller, mrac_controller
from ..control.one_step import OneStepController, OneStepSettings, reference_move_scale
from ..exceptions import ValidationError
from ..laws.hedging import with_hedging
from ..models.actuators import Actuators, ghx_actuators
from ..models.basis import named_basis
from ..models.data import Experiment, ReferenceTrajectory
from ..models.plant import Plant
from ..online.controller import OnlineController
from ..online.governed import Governed
from ..online.sampled import simulate_sampled
from ..online.supervisor import SupervisorSettings
from ..simulation.actuator_metrics import actuator_metrics
from ..simulation.results import BatchResult, SimulationResult
from ..simulation.simulate import simulate_batch
from ..control.optimal import weighted_mae
from .optimal import optimal_bound
from .references import feasible_reference
from .reproduce import _finite, study_reference
from .study import StudyPreset, ghx_case, load_preset

__all__ = [
    "ADAPTIVE_LAWS",
    "ADDED_LAWS",
    "CASES",
    "GOVERNED_MUS",
    "GOVERNED_ROWS",
    "ITEM3_ROWS",
    "ONE_STEP_BANDED",
    "ONE_STEP_CENTRED",
    "ONE_STEP_DESIGNS",
    "ONE_STEP_REJECTING",
    "ONE_STEP_ROWS",
    "ROWS",
    "MPC_ADAPTIVE",
    "MPC_ADAPTIVE_POINTS",
    "CONTROLLERS",
    "MAIN_MULTIPLIER",
    "MPC_CONTROLLERS",
    "MPC_HORIZON",
    "PROTECTED_SUPERVISOR",
    "RATES",
    "REFERENCES",
    "SAMPLED_ONLY",
    "SUPERVISED",
    "SWEEP_MULTIPLIERS",
    "THETA_LR",
    "TUNING_GRID",
    "ZERO_DIVISOR",
    "DeployResult",
    "concurrent_settings",
    "deploy_governor",
    "deploy_rls",
    "ADAPTIVE_CANDIDATES",
    "ANTIWINDUP_ROWS",
    "HEDGED_MUS",
    "adaptive_target",
    "compute_per_step_s",
    "compiled_per_step_s",
    "mpc_solve_per_step_s",
    "COMPUTE_FIGURE",
    "TIMED_COMPILED",
    "deploy_one_step",
    "one_step_design",
    "one_step_move_scale",
    "deploy_targets",
    "l1_aw_settings",
    "l1_condition",
    "l1_lipschitz",
    "l1_settings",
    "matching_input",
    "mpc_settings",
    "optimal_points",
    "mrac_cl_settings",
    "parameter_summary",
    "parameter_traces",
    "plant_uncertainty",
    "protected_settings",
    "run_deploy",
]

CASES = ("no_disturbance", "matched_disturbance")
REFERENCES = ("paper", "feasible")
RATES = ("continuous", "1s")
CONTROLLERS = ("lqr_nominal", "lqr_perturbed", "mrac", "mrac_protected", "mrac_cl", "l1", "mpc_nominal",
               "mpc_oracle")
#: The MPCs are sampled-data controllers: they run at the ``1s`` rate only.
MPC_CONTROLLERS = ("mpc_nominal", "mpc_oracle")
#: Controllers that run at the ``1s`` rate only: the MPCs, and ``mrac_cl``, whose concurrent term
#: ``-Gamma_c (Theta G - H)`` is stiff in continuous time (``G = sum xi_j xi_j^T`` has eigenvalues
#: up to about 1e6 with ``Q_ghx`` in kW in the regressor, so the explicit DOPRI5 of the continuous
#: loop needs steps of microseconds: a batch of four runs had not finished after 11 minutes),
#: while the sampled law integrates it by its exact flow over each sample
#: (:func:`adaptive_ies.laws.concurrent.cl_flow_at`).
SAMPLED_ONLY = (*MPC_CONTROLLERS, "mrac_cl")
#: The laws that run under :data:`PROTECTED_SUPERVISOR` at ``1s``.
SUPERVISED = ("mrac_protected", "mrac_cl")
#: The adaptive laws compared on parameter convergence (:func:`parameter_traces`).
ADAPTIVE_LAWS = ("mrac_protected", "mrac_cl", "l1")
#: The laws issue 14 adds. On the ``paper`` reference their ``1s`` runs are at mu = 1.5 only, as the
#: MPCs': that reference is infeasible at every mu for every controller, and the 40 sampled-loop
#: runs of its sweep would take a share of the runtime target that it cannot spare. Their ``feasible`` sweep and ``l1``'s continuous runs are complete.
ADDED_LAWS = ("mrac_cl", "l1")
#: The main multiplier (the paper's "50 % uncertainty").
MAIN_MULTIPLIER = 1.5
#: mu from 1.0 to 2.0 in steps of 0.1 (0.1 resolves the feasible band mu <= 1.1 of the feasible reference).
SWEEP_MULTIPLIERS = tuple(round(1.0 + 0.1 * k, 2) for k in range(11))
#: The matched nonlinearity's size in ``matched_disturbance`` (times identity).
THETA_LR = 0.1
#: MPC horizon [samples of 1 s]. With the Riccati terminal weight the horizon only matters while a
#: limit is active; on the real data 10 samples track as well as 30 (within 1 % of the clairvoyant
#: bound's wmae at mu = 1.2 and 1.5) at about half the solve time.
MPC_HORIZON = 10
#: The MPCs' state weights, times ``1 / span_i^2`` (``span`` the reference's range per state): the
#: cost is in the units of ``wmae``. The bypass flow's is 100x the heat's because the clairvoyant
#: bound keeps ``m_dot_bypass`` on its reference wherever a limit binds and puts the shortfall into
#: ``Q_ghx`` (at mu = 1.5: MAE 1.6e-6 kg/s and 13.2 kW); with equal weights the quadratic cost splits
#: the shortfall between the states and ends at 1.14-1.27x the bound there.
MPC_STATE_WEIGHTS = (100.0, 1.0)
#: The MPCs' input weight on ``u - u_s``, times ``1 / (upper - lower)^2``: small against the state
#: weights, so an input target outside the limits (where exact tracking is infeasible) does not pull
#: the inputs onto a limit (the LQR's ``R = 1000 I`` against ``Q = 10 I`` did: both MPCs ended at
#: the lower limits above mu = 1.1).
MPC_INPUT_WEIGHT = 1e-3
#: The mu at which the matched case's ``optimal`` (a sequential convex programme of up to four
#: linear programmes, cached on disk like every bound) is computed on the ``feasible`` reference:
#: the whole sweep, so that every point's tracking target has its limit.
MATCHED_OPTIMAL_MUS = SWEEP_MULTIPLIERS
#: ``optimal``'s name in the rows of ``metrics.json`` (the clairvoyant bound, :mod:`.optimal`).
OPTIMAL = "optimal"
#: An ``optimal`` ``wmae`` at or below this counts as zero (the task is exactly feasible): ratios are
#: not formed against it and the absolute ``wmae`` is reported instead (spec section 8).
OPTIMAL_ZERO = 1e-6
#: Issue 22's MPC target: ``wmae`` at most this multiple of ``optimal``'s where that exceeds
#: :data:`MPC_TARGET_FLOOR`, and at most ``2 x`` the floor where it does not.
MPC_TARGET_RATIO = 1.2
MPC_TARGET_FLOOR = 1e-3
#: A divisor of ``nmae`` below this share of the reference's range (per state) counts as zero: the
#: sampling error of an exact tracker (``lqr_perturbed`` at mu = 1 on the ``feasible`` reference).
ZERO_DIVISOR = 1e-4
#: The tuning grid of the Pareto figure (``mrac_protected`` around :func:`protected_settings`):
#: adaptation gains Gamma (with Q_lyap = 1e-6) and sigma-modifications [1/s].
TUNING_GRID = {"gamma": (0.01, 0.03, 0.1, 0.3, 1.0), "sigma": (0.0, 1e-5)}
#: Issue 22 item 3: the laws that wear a reference governor (:mod:`adaptive_ies.control.governor`),
#: each with whether it cancels the matched uncertainty (the governor's prediction of its command):
#: ``l1`` does within its filter's bandwidth; ``mrac_protected`` adapts over hundreds of seconds and
#: commands like the nominal LQR meanwhile.
GOVERNED_ROWS = {"l1_governed": ("l1", True), "mrac_protected_governed": ("mrac_protected", False)}
#: The mu of the governed rows (``feasible`` reference, 1 s, both cases): each governed run costs a
#: law's run and a governor's step, and the study's runtime target has room for few.
GOVERNED_MUS = (MAIN_MULTIPLIER,)
#: The MPC whose prediction model is learned online (:mod:`adaptive_ies.control.mpc_adaptive`).
MPC_ADAPTIVE = "mpc_adaptive"
#: Where ``mpc_adaptive`` runs (``feasible`` reference, 1 s): the matched disturbance it is aimed at,
#: where that task is exactly feasible (mu = 1) and at the main point, and the main point without it.
#: An MPC run costs several law runs: these three of the points the other MPCs run at.
MPC_ADAPTIVE_POINTS = (("matched_disturbance", 1.0), ("matched_disturbance", MAIN_MULTIPLIER),
                       ("no_disturbance", MAIN_MULTIPLIER))
#: Issue 22 item 3's anti-windup rows: ``l1_aw``, ``l1`` with its state predictor on the input the
#: actuators applied (:func:`l1_aw_settings`), and ``mrac_hedged``, ``mrac_protected`` with
#: pseudo-control hedging of its reference model by the actuators' shortfall
#: (:mod:`adaptive_ies.laws.hedging`, ``B_h = B_r``), under the same supervisor
#: (:data:`PROTECTED_SUPERVISOR`). Each runs as a step controller (an
#: :class:`~adaptive_ies.online.controller.OnlineController`), so its steps are timed (``step_s``).
L1_AW, MRAC_HEDGED = "l1_aw", "mrac_hedged"
ANTIWINDUP_ROWS = (L1_AW, MRAC_HEDGED)
#: Where ``mrac_hedged`` runs (both cases): a step-timed run costs about 10x a compiled-loop one, and the
#: sweep of 22 would take a share of the runtime target the study cannot spare; ``l1_aw`` runs at every mu.
HEDGED_MUS = (MAIN_MULTIPLIER, 2.0)
#: The rows of issue 22 item 3 (``feasible`` reference, ``1s`` only).
ITEM3_ROWS = (*GOVERNED_ROWS, MPC_ADAPTIVE, *ANTIWINDUP_ROWS)
#: Issue 22's adaptive-law target (:func:`deploy_targets`): the candidates (the MRAC family, the L1
#: family, concurrent learning; not the MPCs), the ``wmae`` ratio to ``optimal``'s (and the absolute
#: ``wmae`` where that is at most :data:`MPC_TARGET_FLOOR`), the command's margin beyond the range
#: (a share of the span per side), the travel ratio to ``lqr_nominal``'s and the share of
#: ``mpc_nominal``'s compute per step; and the goal beyond the issue.
ADAPTIVE_CANDIDATES = ("mrac", "mrac_protected", "mrac_cl", MRAC_HEDGED, "mrac_protected_governed", "l1", L1_AW,
                       "l1_governed")
ADAPTIVE_TARGET_RATIO = 3.0
ADAPTIVE_TARGET_FLOOR = 2e-3
COMMAND_MARGIN = 0.25
ADAPTIVE_TRAVEL_RATIO = 3.0
ADAPTIVE_COMPUTE_SHARE = 0.01
ADAPTIVE_GOAL_RATIO = 1.5
#: The one-step row with frequency-selective rejection of the learned ``sin`` term (:data:`ONE_STEP_DESIGNS`).
ONE_STEP_REJECTING = "osa_rejecting"
#: Its rejection window [samples] and deviation leak (``benchmarks/bench_deploy_rejection.py`` measured
#: the trade over a grid of both).
REJECTION_WINDOW, DEVIATION_LEAK = 30, 0.95
#: The one-step row whose rejection window is centred on the present (a zero-phase moving mean of the
#: ``sin`` term along the reference, half of it past).
ONE_STEP_CENTRED = "osa_centred"
#: Its window [samples], the window's samples in the past, and the deviation leak: a minute's mean
#: centred on the present, the planned deviation decaying with a time constant of about 33 s
#: (``benchmarks/bench_deploy_budget.py`` measured the trade over windows and leaks).
CENTRED_WINDOW, CENTRED_LAG, CENTRED_LEAK = 60, 30, 0.97
#: Its error pole: the unplanned error decays by 0.8 per sample instead of in one (with the matched
#: disturbance it keeps the pump's travel within 3x at mu = 1.8-2.0; ``benchmarks/bench_deploy_banded.py``).
CENTRED_POLE = 0.8
#: The one-step row that also leaves small errors alone: the centred rejection over a longer window
#: and a slower leak, with a dead band on the predicted error.
ONE_STEP_BANDED = "osa_banded"
#: Its window [samples] (centred: half of it past), deviation leak (a time constant of about 67 s) and
#: dead band [share of each state's span] (``benchmarks/bench_deploy_banded.py`` measured the trade).
BANDED_WINDOW, BANDED_LEAK, BANDED_DEAD_BAND = 90, 0.985, 7e-4
_OSA_ADAPTIVE = OneStepSettings(adapt=True, regressors=("x", "u", "sin", "bias"))
#: The constrained one-step-ahead controllers (:mod:`adaptive_ies.control.one_step`) of the ``osa_*``
#: rows, at every mu of the sweep, both cases, ``feasible`` reference, ``1s`` only: the one place that
#: says what they are. Each picks, at each 1 s sample, the input within the actuators' magnitude and
#: rate limits that minimises the one-step prediction's ``wmae`` (the reference's spans), deadbeat
#: (``error_pole`` 0) but ``osa_centred``, the tie-break ``1e-6`` per input's travel along the
#: reference (the study passes it as ``move_scale``). ``osa_nominal`` predicts with the nominal model; ``osa_adaptive`` learns the
#: matched uncertainty by recursive least squares on ``[x / span, u / range, sin(x), 1]`` (``sin`` of
#: every state: the matched nonlinearity ``B_r theta_lr sin(x)`` of the second case is in the
#: regressor), no forgetting (the study's uncertainty is constant), a prior of weight 1/100 per entry,
#: the learned model after 5 samples, its input gain kept row diagonally dominant with margin 0.1.
#: ``osa_rejecting``: the same, with the learned ``sin`` term cancelled only in its mean over the next
#: :data:`REJECTION_WINDOW` samples of the reference, the rest left as a planned deviation decaying by
#: :data:`DEVIATION_LEAK` per sample (:attr:`~adaptive_ies.control.one_step.OneStepSettings.rejection_window`):
#: less travel with the matched disturbance, for some tracking. ``osa_centred``: the rejection's mean
#: taken over :data:`CENTRED_WINDOW` samples centred on the present (:data:`CENTRED_LAG` of them past:
#: :attr:`~adaptive_ies.control.one_step.OneStepSettings.rejection_lag`), the deviation decaying by
#: :data:`CENTRED_LEAK`: a zero-phase estimate of the slow part, which tracks better for the same
#: travel than the window ahead; its unplanned error decays by :data:`CENTRED_POLE` per sample
#: (:attr:`~adaptive_ies.control.one_step.OneStepSettings.error_pole`), not deadbeat. ``osa_banded``:
#: the centred rejection over :data:`BANDED_WINDOW` samples with the leak :data:`BANDED_LEAK`, and a
#: predicted error within :data:`BANDED_DEAD_BAND` of
#: each state's span left alone (:attr:`~adaptive_ies.control.one_step.OneStepSettings.dead_band`):
#: the input stops chasing the errors the deviation plan does not foresee, and the tie-break moves
#: the input with the most travel to spare. It trades tracking where the limit is near zero for travel
#: where the uncertainty is large.
ONE_STEP_DESIGNS: dict[str, OneStepSettings] = {
    "osa_nominal": OneStepSettings(adapt=False),
    "osa_adaptive": _OSA_ADAPTIVE,
    ONE_STEP_REJECTING: replace(_OSA_ADAPTIVE, rejection_window=REJECTION_WINDOW, deviation_leak=DEVIATION_LEAK),
    ONE_STEP_CENTRED: replace(_OSA_ADAPTIVE, rejection_window=CENTRED_WINDOW, rejection_lag=CENTRED_LAG,
                              deviation_leak=CENTRED_LEAK, error_pole=CENTRED_POLE),
    ONE_STEP_BANDED: replace(_OSA_ADAPTIVE, rejection_window=BANDED_WINDOW, rejection_lag=BANDED_WINDOW // 2,
                             deviation_leak=BANDED_LEAK, dead_band=BANDED_DEAD_BAND),
}
#: Each ``osa_*`` row with whether it adapts.
ONE_STEP_ROWS = {n: d.adapt for n, d in ONE_STEP_DESIGNS.items()}
#: Every simulated row of the study, in its order (one batch each, so each row's ``cpu_s`` is its own).
ROWS = (*CONTROLLERS, *ITEM3_ROWS, *ONE_STEP_ROWS)


def deploy_one_step(adapt: bool) -> OneStepSettings:
    """The design of ``osa_adaptive`` (``adapt``) or ``osa_nominal``, the base of the benchmarks' variants
    (:data:`ONE_STEP_DESIGNS`)."""
    return ONE_STEP_DESIGNS["osa_adaptive" if adapt else "osa_nominal"]


def one_step_design(name: str) -> OneStepSettings:
    """The settings of the one-step row ``name`` of :data:`ONE_STEP_DESIGNS`."""
    return ONE_STEP_DESIGNS[name]


def one_step_move_scale(reference: ReferenceTrajectory, actuators: Actuators) -> np.ndarray:
    """The ``osa_*`` rows' ``move_scale`` [input units]: each input's travel along the reference's
    input (:func:`~adaptive_ies.control.one_step.reference_move_scale`)."""
    return reference_move_scale(reference.u_ref, actuators)


def deploy_governor(compensation: bool) -> GovernorSettings:
    """The reference governor of the ``*_governed`` rows: the one place that says what it is.

    The scalar governor (:class:`~adaptive_ies.control.governor.ReferenceGovernor`) on the nominal
    model under the study's nominal LQR, at the 1 s samples, with the actuators' magnitude and rate
    limits; the automatic horizon (the loop's slow mode, 105 s, decayed to 1 %: 480 samples), a
    steady-state margin of 1 % of each range, and the matched-uncertainty estimate filtered with gain
    0.5 (the last error and the one before weigh alike). ``compensation`` per law
    (:data:`GOVERNED_ROWS`).
    """
    return GovernorSettings(compensation=compensation)


def deploy_rls() -> RLSSettings:
    """The estimator of ``mpc_adaptive``: the one place that says what it learns.

    Every regressor block (``x``, ``u``, ``sin`` of each state, a constant: q = 7 per input), so the
    learned model takes in both the mu error of the Q_ghx row and the matched nonlinearity
    ``B_r theta_lr sin(x)``; no forgetting (the uncertainty is constant), a prior of weight 1/100 per
    entry towards the nominal model on the regressor scaled by the reference's span and the
    actuators' range, and the learned model in the QP after 10 samples. On the real data (matched
    disturbance, mu = 1.5) its estimate of the ``sin(Q_ghx)`` coefficient on the pump input ends
    within a few per cent of theta_lr = 0.1.
    """
    return RLSSettings()


def protected_settings(basis: Any = None, **changes: Any) -> MRACSettings:
    """The adaptive law of ``mrac_protected``: the one place that says what "protected" means.

    * a small adaptation gain (``Gamma Q_lyap = 1e-7``, 3,000x below the tuned preset's, so the law
      adapts over hundreds of seconds, slower than the plant's slowest time constant and stable at
      1 s), the bias block (the D error estimated explicitly) and initial estimates at the nominal
      controller's values (no knowledge of the true plant);
    * the augmented error (Karason & Annaswamy): the laws adapt on ``e - e_D``, so a saturated input
      does not wind the estimates up;
    * projection of every block on a ball of radius 0.5 around the nominal gains (Lavretsky), and a
      weak leakage (sigma = 1e-4) towards the nominal gains, not towards zero (the paper's
      sigma-modification towards zero fights the nominal LQR: at 1e-3 it made the tuned search
      infeasible).

    Measured on the real data (feasible reference, 1 s): against the same gains without the
    protections, nMAE and travel equal to 3 digits where the task is feasible (the small gain
    rarely winds up there), while with ``Gamma`` 3x larger the unprotected law's travel passes 2x
    the nominal LQR's (see the closing note of issue 11 and docs/deploy-results.md).

    Parameters
    ----------
    basis : Basis, optional
        The controller's basis (``sin`` of every state).
    **changes
        Fields of :class:`~adaptive_ies.control.mrac.MRACSettings` to override (the tuning grid).
    """
    values: dict[str, Any] = {"gamma": 0.1, "q_lyap": 1e-6, "sigma": 1e-4, "explicit_d": True, "use_basis": True,
                              "initial": "nominal", "basis": basis or named_basis("sin", 2), "leak_to": "nominal",
                              "augmented_error": True, "gamma_d": 1.0,
                              "projection": {"r": 0.5, "phi": 0.5, "x": 0.5, "bias": 0.5, "w": 0.5}}
    values.update(changes)
    return MRACSettings(**values)


#: The online supervisor of ``mrac_protected`` at 1 s: beyond these tracking errors (m_dot_bypass
#: [kg/s], Q_ghx [kW], about half the feasible reference's range) it hands the loop to the nominal
#: LQR and freezes adaptation (:mod:`adaptive_ies.online.supervisor`).
PROTECTED_SUPERVISOR = SupervisorSettings(max_error=(0.5, 100.0))


def concurrent_settings(**changes: Any) -> ConcurrentSettings:
    """The concurrent term of ``mrac_cl`` (Chowdhary & Johnson): the one place that says what it is.

    * ``stack_size = 30``: about four times the regressor's length (q = 7: ``r`` 2, ``sin x`` 2,
      ``x`` 2, bias), room for the singular-value-maximising replacement to choose among points
      (Chowdhary's wing rock uses 30 for q = 6); a full stack costs about 20 us per recorded point.
    * ``record_threshold = 0.05``: a point is new enough when ``||xi - xi_last||^2 / ||xi|| >= 0.05``;
      ``||xi||`` is 150-350 on TEDS (``Q_ghx`` in kW dominates), so a point is offered once the
      regressor has moved by about 3-4 units (a few kW of ``Q_ghx``, about 1 % of its range); on the
      real data the stack reaches rank 5 within 30 samples and is full (30 points) at the end.
    * ``gain = 1`` (Gamma_c): the sampled law integrates the concurrent term by its exact flow, so any
      gain is stable at 1 s; the rate along a recorded direction is ``Gamma_c lambda_k``, and with
      the stack's minimum singular value about 0.008 on TEDS the weakest recorded direction converges
      in about 1/(1 x 0.008) = 125 s, a fraction of the 5,251 s run. Measured (real data, feasible
      reference, 1 s, mu = 1.0-1.1): gains 0.3-10 give nMAE within 0.02 of each other.
    * ``window = 5``, ``polyorder = 2``: the Savitzky-Golay derivative of the model error over 5
      samples (exact for quadratics, 2 samples = 2 s late); the simulated measurements carry no noise,
      and a longer window blurs the model error where the valve strokes in 2 s (window 7: nMAE 0.07
      against 0.03 with the matched disturbance at mu = 1.0).
    """
    values: dict[str, Any] = {"stack_size": 30, "record_threshold": 0.05, "gain": 1.0, "window": 5, "polyorder": 2}
    values.update(changes)
    return ConcurrentSettings(**values)


def mrac_cl_settings(basis: Any = None, **changes: Any) -> MRACSettings:
    """The adaptive law of ``mrac_cl``: :func:`protected_settings` plus :func:`concurrent_settings`.

    Everything ``mrac_protected`` has (gain, initial estimates, augmented error, projection, leakage
    to the nominal gains) is kept, so the comparison isolates the concurrent term; at 1 s it runs
    under the same supervisor (:data:`PROTECTED_SUPERVISOR`).
    """
    return protected_settings(basis, concurrent=concurrent_settings(), **changes)


def l1_settings(**changes: Any) -> L1Settings:
    """The L1 augmentation of ``l1`` (Hovakimyan & Cao): the one place that says what the study's L1 is.

    * ``law = "piecewise"``, ``sample_period = 1.0``: the piecewise-constant law is the sampled-data
      L1 law: at every sample it sets the estimate from the predictor's error over the interval just
      ended (``sigmahat = -Phi(T_s)^-1 e^{A_m T_s} xtilde``), so its period is the plant's 1 s sample
      period (the loops check that they agree), and at the continuous rate it acts at the same 1 s
      samples. The projection law integrates its predictor and estimates between the samples instead:
      measured at 1 s on the real data (feasible reference, mu = 1.1, no disturbance) its valve
      travels 47x, 9x and 2.5x ``lqr_nominal``'s at Gamma = 1e-3, 0.1 and 10, and a run at Gamma = 10
      took 27 s against 0.9 s for the piecewise law.
    * ``bandwidth = 0.3`` rad/s, first order: a tenth of the Nyquist rate (pi rad/s at 1 s); the
      filter's time constant (3.3 s) spans three samples, so the hold's phase lag at the bandwidth is
      ``omega T / 2 = 0.15`` rad. The L1 condition ``||G||_L1 L < 1`` (:func:`l1_condition`) holds with
      it in the deployable band: ``||G||_L1 = 4.62`` and, at mu = 1.1, ``L = 0.107`` / ``0.207``
      without / with the matched disturbance (products 0.49 / 0.95); it fails from mu = 1.2 with the
      disturbance and mu = 1.3 without. At mu = 1.5 (``L = 0.39 / 0.49``) it needs 0.65 / 0.85 rad/s,
      a quarter of the Nyquist rate, where the estimate's one-sample lag and the hold leave little
      margin against the input-gain error (``Lambda != I``) and the saturated inputs. Measured
      (real data, feasible reference, mu = 1.0-1.5, 1 s, 0.05-1 rad/s): tracking improves with the
      bandwidth at every point, travel grows with it where the inputs stay in range, and no setting
      diverges.
    * No projection bound: the package's piecewise law has none (``theta_max``, ``sigma_max`` and
      ``gain`` are the projection law's and stay at their defaults, unused). Its estimate is the
      lumped uncertainty of the last interval, which includes the actuators' deficit
      ``u_applied - u_cmd`` where an input is clipped: there the filtered input integrates the deficit
      and the command winds up (on the feasible reference at mu = 1.5 the valve's command reaches
      about -220 while the applied input stays in [0, 1]); the report states it.
    """
    values: dict[str, Any] = {"law": "piecewise", "sample_period": 1.0, "bandwidth": 0.3, "filter_order": 1}
    values.update(changes)
    return L1Settings(**values)


def l1_aw_settings(**changes: Any) -> L1Settings:
    """The L1 augmentation of ``l1_aw``: :func:`l1_settings` with the state predictor on the applied input.

    The predictor integrates the adaptive share the actuators applied, ``u_ad + (u - u_cmd)``
    (``predictor_input = "applied"``, Hovakimyan & Cao's practice under saturation), so the
    piecewise law's estimate is the plant's uncertainty alone, not the actuators' deficit too, and
    the filter does not integrate the deficit into the command. Everything else is ``l1``'s.
    """
    return l1_settings(**{"predictor_input": "applied", **changes})


def _nonlinearity(plant: Plant, x: np.ndarray) -> np.ndarray:
    """``theta_nl phi(x)`` at the states ``x`` (N, n) [input units]; zeros without a nonlinearity."""
    if not plant.has_nonlinearity:
        return np.zeros((x.shape[0], plant.n_inputs))
    return plant.basis(x) @ np.asarray(plant.theta_nl, float).T


def _check_exogenous(plant: Plant) -> None:
    if plant.n_exogenous:
        raise ValidationError("the deployment study's parameter measures are written for plants without measured "
                              f"exogenous inputs; this plant has {plant.n_exogenous}")


def matching_input(plant: Plant, K: np.ndarray, reference: ReferenceTrajectory, x: np.ndarray) -> np.ndarray:
    """The ideal input ``u* = Theta* xi`` at the samples, from the plant's matrices [input units].

    The input that makes the perturbed plant ``dx/dt = A x + B u + D + B_r theta_nl phi(x)`` follow
    the reference model ``dx/dt = A_m x + B_r r + D_r`` (``A_m = A_r - B_r K``, ``r = K x_ref +
    u_ref``): ``B u* = (A_m - A) x + B_r r + D_r - D - B_r theta_nl phi(x)`` (least squares for a
    non-square ``B``). An MRAC law with the ideal gains applies exactly this input.

    Parameters
    ----------
    plant : Plant
        The perturbed plant (``model``) and the designer's model (``nominal``).
    K : ndarray (m, n)
        The nominal LQR's gain.
    reference : ReferenceTrajectory
        ``x_ref``, ``u_ref`` at the samples.
    x : ndarray (N, n)
        The plant's states at the samples.

    Returns
    -------
    ndarray (N, m)
    """
    _check_exogenous(plant)
    nom, mod = plant.nominal, plant.model
    K = np.asarray(K, float)
    r = reference.x_ref @ K.T + reference.u_ref
    A_m = nom.A - nom.B @ K
    rhs = x @ (A_m - mod.A).T + r @ nom.B.T + (nom.D - mod.D) - _nonlinearity(plant, x) @ nom.B.T
    return rhs @ np.linalg.pinv(mod.B).T


def plant_uncertainty(plant: Plant, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The plant's matched uncertainty in input units, what the L1 estimate ``sigmahat`` stands for.

    ``eta* = B_r^+ ((A - A_r) x + (B - B_r) u + D - D_r) + theta_nl phi(x)``: the plant is
    ``dx/dt = A_r x + B_r (u + eta*) + D_r``. Under the nominal LQR ``u = -K x + r + u_ad`` it splits
    into the L1 form ``Theta* x + sigma*(t)`` with ``Theta* = B_r^+ ((A - A_r) - (B - B_r) K)`` and
    ``sigma*(t) = B_r^+ ((B - B_r)(r + u_ad) + D - D_r) + theta_nl phi(x)``; the piecewise law
    estimates the sum. ``u`` is the applied input: where the actuators clip, the law's estimate
    also holds their deficit ``u - u_cmd``, which is not the plant's.

    Returns
    -------
    ndarray (N, m)
    """
    _check_exogenous(plant)
    nom, mod = plant.nominal, plant.model
    f = x @ (mod.A - nom.A).T + u @ (mod.B - nom.B).T + (mod.D - nom.D)
    return f @ np.linalg.pinv(nom.B).T + _nonlinearity(plant, x)


def _regressor(controller: Controller, K: np.ndarray, reference: ReferenceTrajectory, x: np.ndarray) -> np.ndarray:
    """``xi = [r, phi(x), x, 1]`` at the samples (the column order of ``Theta``), ``r = K x_ref + u_ref``."""
    r = reference.x_ref @ np.asarray(K, float).T + reference.u_ref
    return np.hstack([r, controller.basis(x), x, np.ones((x.shape[0], 1))])


def parameter_traces(run: SimulationResult, plant: Plant, controller: Controller, K: np.ndarray,
                     reference: ReferenceTrajectory) -> dict[str, np.ndarray]:
    """How far an adaptive law's estimates are from the ideal ones, at every sample.

    * ``input_mismatch`` (every law) [input units]: ``||u_law - u*||``, the law's input before the
      actuators (``Theta xi``, plus the filtered ``u_ad`` for L1) against :func:`matching_input`:
      one scale for MRAC and L1;
    * ``theta_distance`` (MRAC laws) [gain units]: ``||Theta - Theta*||_F`` over the columns with an
      ideal value (:attr:`~adaptive_ies.control.mrac.Controller.theta_ideal`);
    * ``estimate_distance`` and ``uncertainty`` (L1) [input units]: ``||sigmahat - eta*||`` and
      ``||eta*||``, :func:`plant_uncertainty` at the applied input;
    * ``u_law`` (N, m): the law's input; ``xi`` (N, q, MRAC laws): the regressor.

    Parameters
    ----------
    run : SimulationResult
        The run (its ``theta`` and, for L1, ``extra["l1_sigma"]`` and ``extra["l1_filter"]``).
    plant, controller : Plant, Controller
        What ran.
    K : ndarray (m, n)
        The nominal LQR's gain (``r = K x_ref + u_ref``).
    reference : ReferenceTrajectory
        The reference the run followed.
    """
    xi = _regressor(controller, K, reference, run.x)
    u_law = np.einsum("kaq,kq->ka", run.theta, xi)
    out: dict[str, np.ndarray] = {"t": run.t}
    if controller.l1 is not None:
        order = int(controller.l1.settings.filter_order)
        u_law = u_law + run.extra["l1_filter"][:, ::order]  # the filter's output is the first state of each input's
        eta = plant_uncertainty(plant, run.x, run.u)
        out["estimate_distance"] = np.linalg.norm(run.extra["l1_sigma"] - eta, axis=1)
        out["uncertainty"] = np.linalg.norm(eta, axis=1)
    else:
        ideal = controller.theta_ideal
        ok = np.isfinite(ideal)
        out["theta_distance"] = np.sqrt(np.sum(np.where(ok, run.theta - np.where(ok, ideal, 0.0), 0.0) ** 2, axis=(1, 2)))
        out["xi"] = xi
    out["input_mismatch"] = np.linalg.norm(u_law - matching_input(plant, K, reference, run.x), axis=1)
    out["u_law"] = u_law
    return out


#: The share of the run at its end over which ``final`` values are averaged.
FINAL_SHARE = 0.1


def parameter_summary(traces: dict[str, np.ndarray], controller: Controller, run: SimulationResult) -> dict[str, Any]:
    """The ``parameters`` block of a run in ``metrics.json`` from :func:`parameter_traces`.

    Each measure as ``initial`` (first sample), ``final`` (mean over the last :data:`FINAL_SHARE` of
    the samples), ``min`` and ``mean``; the law's input range (``u_law_min``, ``u_law_max``: beyond
    the actuators' range the command winds up); for MRAC the blocks whose ideal lies outside the
    projection ball (the estimates cannot reach it); for concurrent learning the stack at the end
    (``rank`` of ``q`` adapted columns, ``min_sv``, ``count``) and its largest rank over the run;
    for MRAC the run's excitation: the eigenvalues of the regressor's mean Gram matrix
    ``mean(xi xi^T)`` (ascending), the final error ``Theta - Theta*`` (mean over the same tail)
    along each of their eigenvectors, and the two least excited directions with their two largest
    loadings (which regressors they mix): the error an MRAC law keeps lies where the data do not excite.
    """
    n_tail = max(1, round(FINAL_SHARE * run.t.size))

    def stats(v: np.ndarray) -> dict[str, float]:
        return {"initial": float(v[0]), "final": float(np.mean(v[-n_tail:])), "min": float(np.min(v)),
                "mean": float(np.mean(v))}

    doc: dict[str, Any] = {k: stats(traces[k]) for k in ("input_mismatch", "theta_distance", "estimate_distance",
                                                        "uncertainty") if k in traces}
    doc["u_law_min"] = traces["u_law"].min(axis=0).tolist()
    doc["u_law_max"] = traces["u_law"].max(axis=0).tolist()
    mods = controller.mods
    if controller.l1 is None and mods is not None and np.any(mods.proj_radius > 0):
        outside = []
        for (b, sl), radius in zip(controller.block_slices.items(), mods.proj_radius):
            if radius > 0 and sl.stop > sl.start:
                gap = np.linalg.norm(controller.theta_ideal[:, sl] - mods.proj_centre[:, sl])
                if np.isfinite(gap) and gap > radius:
                    outside.append({"block": b, "distance": float(gap), "radius": float(radius)})
        doc["ideal_outside_projection"] = outside
    if "xi" in traces:
        xi = traces["xi"]
        lam, V = np.linalg.eigh(xi.T @ xi / xi.shape[0])
        ok = np.isfinite(controller.theta_ideal)
        err = np.where(ok, run.theta[-n_tail:].mean(axis=0) - np.where(ok, controller.theta_ideal, 0.0), 0.0)
        q = xi.shape[1]
        names = [lab[len("Theta[u0;"):-1] for lab in controller.labels[:q]]  # "Theta[u0;<regressor entry>]"
        weakest = []
        for k in range(min(2, q)):
            top = np.argsort(-np.abs(V[:, k]))[:2]
            weakest.append({"eigenvalue": float(lam[k]), "loadings": {names[j]: float(V[j, k]) for j in top}})
        doc["excitation"] = {"gram_eigenvalues": lam.tolist(), "final_error_along": np.linalg.norm(err @ V, axis=0).tolist(),
                             "weakest": weakest}
    if "stack_rank" in run.extra:
        ex = run.extra
        doc["stack"] = {"rank": int(ex["stack_rank"][-1]), "max_rank": int(np.max(ex["stack_rank"])),
                        "q": int(np.count_nonzero(controller.adapt_mask)), "min_sv": float(ex["stack_min_sv"][-1]),
                        "count": int(ex["stack_count"][-1])}
    return doc


def l1_lipschitz(plant: Plant, K: np.ndarray) -> float:
    """``L`` of the L1 condition for ``plant`` under the nominal LQR: ``max_i sum_j |Theta*_ij| + |theta_nl,ij|``.

    ``Theta* = B_r^+ ((A - A_r) - (B - B_r) K)`` is the state-linear part of
    :func:`plant_uncertainty`; each feature of the ``sin`` basis is 1-Lipschitz in its own state,
    so ``theta_nl``'s row 1-norms bound the nonlinearity's share.
    """
    nom, mod = plant.nominal, plant.model
    theta_x = np.linalg.pinv(nom.B) @ ((mod.A - nom.A) - (mod.B - nom.B) @ np.asarray(K, float))
    nl = np.abs(np.asarray(plant.theta_nl, float)).sum(axis=1) if plant.has_nonlinearity else 0.0
    return float(np.max(np.abs(theta_x).sum(axis=1) + nl))


def l1_condition(design: Any, lipschitz: dict[tuple[str, float], float]) -> dict[str, Any]:
    """The L1 design condition ``||G||_L1 L < 1`` of ``design`` for each ``(case, mu) -> L``.

    ``||G||_L1`` depends on the nominal loop and the filter only: one
    :func:`~adaptive_ies.control.l1.check_l1_condition` gives it, each point scales it by its ``L``.
    """
    first = check_l1_condition(design, lipschitz=1.0)
    points = [{"case": c, "multiplier": mu, "lipschitz": L, "value": first.norm * L, "passed": bool(first.norm * L < 1.0)}
              for (c, mu), L in sorted(lipschitz.items())]
    return {"norm": first.norm, "bandwidth_rad_s": np.asarray(design.omega, float).tolist(),
            "rule": "||G||_L1 L < 1, G = (sI - A_m)^-1 B_m (I - C(s)); L = max_i sum_j |Theta*_ij| + |theta_lr,ij|",
            "points": points}


def mpc_settings(actuators: Actuators, span: Any, horizon: int = MPC_HORIZON) -> MPCSettings:
    """The deploy MPC: 1 s period, weights in the units of ``wmae``, the actuators' limits.

    ``Q = diag(MPC_STATE_WEIGHTS) / span^2`` and ``R = MPC_INPUT_WEIGHT / (upper - lower)^2``
    (:data:`MPC_STATE_WEIGHTS`, :data:`MPC_INPUT_WEIGHT`), the discrete Riccati terminal weight,
    offset-free (the disturbance observer is fed the input the actuators applied), hard magnitude
    and rate limits.

    Parameters
    ----------
    actuators : Actuators
        Finite magnitude limits and the rate limits [input units, per s].
    span : array_like (n,)
        The reference's range per state [state units], > 0.
    horizon : int
        Samples of 1 s.
    """
    span = np.asarray(span, float)
    width = np.asarray(actuators.upper, float) - np.asarray(actuators.lower, float)
    if span.shape != (len(MPC_STATE_WEIGHTS),) or not np.all(np.isfinite(span) & (span > 0)):
        raise ValidationError(f"mpc_settings: span must be {len(MPC_STATE_WEIGHTS)} positive numbers, got {span.tolist()}")
    if not np.all(np.isfinite(width)):
        raise ValidationError("mpc_settings: the actuators need finite magnitude limits (the input weight is per range)")
    return MPCSettings(sample_time=1.0, horizon=horizon, Q=np.asarray(MPC_STATE_WEIGHTS) / span ** 2,
                       R=MPC_INPUT_WEIGHT / width ** 2, lower=actuators.lower, upper=actuators.upper,
                       rate=actuators.rate)


@dataclass(frozen=True, eq=False)
class DeployResult:
    """Everything the deployment study computed.

    Attributes
    ----------
    experiment : Experiment
        The data.
    references : dict
        ``"paper"`` and ``"feasible"`` -> ReferenceTrajectory.
    actuators : Actuators
        The actuator model (``1s``); ``continuous`` uses its magnitude limits.
    metrics : dict
        The ``metrics.json`` document.
    runs : dict
        ``(case, reference, rate, multiplier, controller) -> SimulationResult`` of the runs the
        figures show.
    pareto : list of dict
        The tuning grid's points (``gamma``, ``sigma``, per case ``nmae`` and ``travel_ratio``).
    parameters : dict
        The same keys as ``runs``, for the adaptive laws (:data:`ADAPTIVE_LAWS`): their
        :func:`parameter_traces` (what the parameter figure draws).
    """

    experiment: Experiment
    references: dict[str, ReferenceTrajectory]
    actuators: Actuators
    metrics: dict[str, Any]
    runs: dict[tuple[str, str, str, float, str], SimulationResult]
    pareto: list[dict[str, Any]] = field(default_factory=list)
    parameters: dict[tuple[str, str, str, float, str], dict[str, np.ndarray]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class _Run:
    """One run to simulate: where it belongs, its plant and how to make its controller."""

    case: str
    reference: str
    rate: str
    mu: float
    name: str
    plant: Plant
    controller: Any  # a Controller, or a callable returning a fresh step() controller (MPC)


def _case_controllers(case: str, mu: float, preset: StudyPreset, names: Sequence[str],
                      actuators: Actuators, u0: np.ndarray, span: Any = None) -> dict[str, tuple[Plant, Any]]:
    """``name -> (plant, controller)`` of one case at ``mu``; MPCs as factories (they keep state).

    ``span`` (the reference's range per state) sets the MPCs' weights (:func:`mpc_settings`).
    """
    base = [n for n in ("lqr_nominal", "lqr_perturbed", "mrac") if n in names]
    c = ghx_case(case, mu, preset, theta_lr=THETA_LR * np.eye(2), controllers=tuple({*base, "lqr_perturbed"}))
    plant = c.plants["lqr_perturbed"]
    out: dict[str, tuple[Plant, Any]] = {n: (c.plants[n], c.controllers[n]) for n in base}
    if "mrac_protected" in names:
        out["mrac_protected"] = (plant, mrac_controller(plant, protected_settings(), tracker=c.tracker,
                                                        name="mrac_protected"))
    if "mrac_cl" in names:
        out["mrac_cl"] = (plant, mrac_controller(plant, mrac_cl_settings(), tracker=c.tracker, name="mrac_cl"))
    if "l1" in names:
        out["l1"] = (plant, l1_controller(plant, l1_settings(), tracker=c.tracker, name="l1"))
    for name, model in (("mpc_nominal", c.nominal), ("mpc_oracle", c.perturbed)):
        if name in names:
            if span is None:
                raise ValidationError("_case_controllers: the MPCs need the reference's span (span=)")
            out[name] = (plant, _mpc_factory(model, mpc_settings(actuators, span), u0, name))
    return out


def _mpc_factory(model: Any, settings: MPCSettings, u0: np.ndarray, name: str) -> Any:
    def make() -> MPCController:
        mpc = MPCController(model, settings, u0=u0)
        mpc.name = name
        return mpc
    return make


class _TimedOnline:
    """An :class:`~adaptive_ies.online.controller.OnlineController` as a step controller of the sampled
    loop that records each call's wall time (``step_times``, as the MPCs and ``Governed`` do)."""

    def __init__(self, ctl: Controller, name: str, supervisor: Any = None):
        self.online = OnlineController(ctl, supervisor=supervisor)
        self.name, self.k = name, self.online.k
        self._step_s: list[float] = []

    @property
    def step_times(self) -> np.ndarray:
        return np.array(self._step_s)

    @property
    def supervisor(self) -> Any:
        """The online controller's supervisor record (None without one)."""
        return self.online.supervisor

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, w: Any = None, u_applied: Any = None) -> np.ndarray:
        """The online controller's input at ``t`` (:meth:`OnlineController.step`), timed."""
        started = time.perf_counter()
        u = self.online.step(t, x, x_ref, u_ref, w=w, u_applied=u_applied)
        self._step_s.append(time.perf_counter() - started)
        return u


def _online_factory(ctl: Controller, name: str, supervisor: Any = None) -> Any:
    """A factory of ``ctl``'s online controller, run by the sampled loop as a step controller (timed per step)."""
    def make() -> _TimedOnline:
        return _TimedOnline(ctl, name, supervisor)
    return make


def _item3_controllers(case: str, mu: float, preset: StudyPreset, actuators: Actuators, u0: np.ndarray,
                       span: Any, wanted: Sequence[str] = ITEM3_ROWS) -> dict[str, tuple[Plant, Any]]:
    """``name -> (plant, factory)`` of the rows of :data:`ITEM3_ROWS` in ``wanted`` that run at
    ``(case, mu)`` (only those are built: a worker that runs ``mpc_adaptive`` builds no law)."""
    names = [n for n in GOVERNED_ROWS if n in wanted and any(np.isclose(mu, g) for g in GOVERNED_MUS)]
    adaptive = MPC_ADAPTIVE in wanted and any(c == case and np.isclose(mu, m) for c, m in MPC_ADAPTIVE_POINTS)
    c = ghx_case(case, mu, preset, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
    plant = c.plants["lqr_perturbed"]
    # the anti-windup rows: l1_aw at every mu of the sweep, mrac_hedged at HEDGED_MUS
    antiwindup: dict[str, tuple[Plant, Any]] = {}
    if L1_AW in wanted:
        antiwindup[L1_AW] = (plant, _online_factory(l1_controller(plant, l1_aw_settings(), tracker=c.tracker,
                                                                  name=L1_AW), L1_AW))
    if MRAC_HEDGED in wanted and any(np.isclose(mu, h) for h in HEDGED_MUS):
        hedged = with_hedging(mrac_controller(plant, protected_settings(), tracker=c.tracker, name=MRAC_HEDGED),
                              c.nominal.B, actuators)
        antiwindup[MRAC_HEDGED] = (plant, _online_factory(hedged, MRAC_HEDGED, PROTECTED_SUPERVISOR))
    if not names and not adaptive:
        return antiwindup
    laws = _case_controllers(case, mu, preset, [GOVERNED_ROWS[n][0] for n in names], actuators, u0, span)
    out: dict[str, tuple[Plant, Any]] = {}
    for name in names:
        law, compensation = GOVERNED_ROWS[name]
        plant, ctl = laws[law]
        supervisor = PROTECTED_SUPERVISOR if law in SUPERVISED else None

        def make(ctl: Any = ctl, compensation: bool = compensation, supervisor: Any = supervisor,
                 name: str = name) -> Governed:
            gov = ReferenceGovernor(c.nominal, c.tracker.K, actuators, deploy_governor(compensation))
            return Governed(ctl, gov, supervisor=supervisor, name=name)
        out[name] = (plant, make)
    if adaptive:
        width = np.asarray(actuators.upper, float) - np.asarray(actuators.lower, float)

        def make_mpc() -> AdaptiveMPC:
            mpc = AdaptiveMPC(c.nominal, mpc_settings(actuators, span), deploy_rls(), basis=named_basis("sin", 2),
                              x_scale=span, u_scale=width, u0=u0)
            mpc.name = MPC_ADAPTIVE
            return mpc
        out[MPC_ADAPTIVE] = (c.plants["lqr_perturbed"], make_mpc)
    return {**out, **antiwindup}


#: The rows whose controllers run in Python at every sample (an OSQP solve each): with ``jobs`` above
#: 1, :func:`run_deploy` simulates them in worker processes while it runs the compiled rows itself.
REMOTE_ROWS = (*MPC_CONTROLLERS, MPC_ADAPTIVE)


@dataclass(frozen=True)
class _Plan:
    """What :func:`run_deploy` simulates: everything a worker process needs to build its runs."""

    refs: dict[str, ReferenceTrajectory]
    spans: dict[str, np.ndarray]
    mus: list[float]
    mpc_mus: dict[tuple[str, str], set[float]]
    preset: StudyPreset
    act: Actuators

    def runs(self, ref_name: str, rate: str, *, only: Sequence[str] | None = None,
             exclude: Sequence[str] = (), cases: Sequence[str] = CASES) -> list[_Run]:
        """The runs of ``(ref_name, rate)``, in the study's order, of the rows in ``only`` (all if
        None) less those in ``exclude``, in ``cases``."""
        def wanted(n: str) -> bool:
            return (only is None or n in only) and n not in exclude

        act, preset, span = self.act, self.preset, self.spans[ref_name]
        u0 = act.clip(self.refs[ref_name].u_ref[0])
        move_scale = one_step_move_scale(self.refs[ref_name], act)
        todo: list[_Run] = []
        for case in cases:
            for mu in self.mus:
                names = [n for n in CONTROLLERS if n != "lqr_nominal" and wanted(n)
                         and not (n in SAMPLED_ONLY and rate != "1s")
                         and not (n in MPC_CONTROLLERS and mu not in self.mpc_mus[(ref_name, case)])
                         and not (n in ADDED_LAWS and rate == "1s" and ref_name == "paper" and mu != MAIN_MULTIPLIER)]
                if names:
                    for name, (plant, ctl) in _case_controllers(case, mu, preset, names, act, u0, span).items():
                        todo.append(_Run(case, ref_name, rate, mu, name, plant, ctl))
                if rate == "1s" and ref_name == "feasible" and any(wanted(n) for n in ITEM3_ROWS):  # issue 22 item 3
                    for name, (plant, ctl) in _item3_controllers(case, mu, preset, act, u0, span,
                                                                 [n for n in ITEM3_ROWS if wanted(n)]).items():
                        if wanted(name):
                            todo.append(_Run(case, ref_name, rate, mu, name, plant, ctl))
                if rate == "1s" and ref_name == "feasible" and any(wanted(n) for n in ONE_STEP_ROWS):
                    for name, (plant, ctl) in _one_step_controllers(case, mu, preset, act, u0, span,
                                                                    move_scale).items():
                        if wanted(name):
                            todo.append(_Run(case, ref_name, rate, mu, name, plant, ctl))
        if wanted("lqr_nominal"):  # the LQR on the nominal model depends on neither the case nor mu
            nom = _case_controllers("no_disturbance", 1.0, preset, ["lqr_nominal"], act, u0)["lqr_nominal"]
            todo.append(_Run("*", ref_name, rate, 1.0, "lqr_nominal", *nom))
        return todo


def _workers(jobs: int | None) -> int:
    """Worker processes for ``jobs`` (None: one per core beyond this process's, at most one)."""
    if jobs is None:
        return min(1, max((os.cpu_count() or 1) - 1, 0))
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ValidationError(f"run_deploy: jobs must be a whole number of processes >= 1, got {jobs!r}")
    return int(jobs) - 1


def _remote_group(plan: _Plan, key: tuple[str, str, str, str]) -> tuple[list[_Run], BatchResult]:
    """A worker process's share: one row's batch at ``key = (reference, rate, row, case)``.

    Its runs come back without their plants and controllers (only the keys are used, and an MPC's
    factory does not pickle); :data:`REMOTE_ROWS` holds no adaptive law, whose traces need them.
    """
    ref_name, rate, name, case = key
    group = plan.runs(ref_name, rate, only=[name], cases=[case])
    res = _simulate(group, plan.refs[ref_name], plan.act, rate) if group else None
    return [_Run(r.case, r.reference, r.rate, r.mu, r.name, None, None) for r in group], res


def _submit(plan: _Plan, keys: list[tuple[str, str, str, str]], workers: int) -> dict[tuple[str, str, str, str], Any]:
    """Start ``keys``' groups on ``workers`` fresh processes (spawned: no forked solver or thread
    state); their futures."""
    if not keys or workers < 1:
        return {}
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    futures = {k: pool.submit(_remote_group, plan, k) for k in keys}
    pool.shutdown(wait=False)  # the workers end once their queue is empty
    return futures


def _one_step_controllers(case: str, mu: float, preset: StudyPreset, actuators: Actuators, u0: np.ndarray,
                          span: Any, move_scale: np.ndarray) -> dict[str, tuple[Plant, Any]]:
    """``name -> (plant, factory)`` of the rows of :data:`ONE_STEP_ROWS` at ``(case, mu)`` (they keep state)."""
    c = ghx_case(case, mu, preset, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
    out: dict[str, tuple[Plant, Any]] = {}
    for name in ONE_STEP_ROWS:
        def make(name: str = name) -> OneStepController:
            osa = OneStepController(c.nominal, actuators, one_step_design(name), span=span, u0=u0,
                                    move_scale=move_scale)
            osa.name = name
            return osa
        out[name] = (c.plants["lqr_perturbed"], make)
    return out


#: The rows whose step is also timed inside a compiled loop (:func:`_compiled_step_s`): issue 22's
#: adaptive-law candidates and the one-step rows (not the governed rows, whose governor steps in Python).
TIMED_COMPILED = tuple(n for n in (*ADAPTIVE_CANDIDATES, *ONE_STEP_ROWS) if n not in GOVERNED_ROWS)


#: The samples each compiled-step timing replays (the run's first ones; :data:`COMPILED_REPEATS` timed
#: replays, the least kept, where one takes at most :data:`COMPILED_REPEAT_BELOW_S`): enough for a
#: per-sample figure, a tenth of the study's cost of replaying whole runs.
COMPILED_SAMPLES = 500
COMPILED_REPEAT_BELOW_S = 0.01
#: Timed replays of a short compiled step: on a loaded machine the least of three was often stretched
#: by more than the compute verdict's margin (``benchmarks/bench_one_step_step.py`` compares it with
#: the least of sixty), and ten cost the study little.
COMPILED_REPEATS = 10


def _compiled_step_s(r: _Run, run: SimulationResult, reference: ReferenceTrajectory) -> float | None:
    """The row's step inside a compiled loop [s per sample]: its run's first :data:`COMPILED_SAMPLES`
    measurements replayed through the same compiled step, without the plant or the Python call
    (:func:`~adaptive_ies.online.step_timing.compiled_step_seconds`,
    :meth:`~adaptive_ies.control.one_step.OneStepController.compiled_step_seconds`); None where the
    row has no whole compiled step."""
    from ..online.step_timing import compiled_step_seconds

    ctl = r.controller if isinstance(r.controller, Controller) else r.controller()
    if isinstance(ctl, OneStepController):
        def replay(repeats: int) -> float:
            return ctl.compiled_step_seconds(run.t, run.x, reference.x_ref, run.u, repeats=repeats,
                                             samples=COMPILED_SAMPLES)
    else:
        online = ctl.online if isinstance(ctl, _TimedOnline) else OnlineController(ctl)
        if online._basis is not None or online.k:
            return None

        def replay(repeats: int) -> float:
            return compiled_step_seconds(online, run.t, run.x, reference.x_ref, reference.u_ref, run.u,
                                         repeats=repeats, samples=COMPILED_SAMPLES)
    first = replay(1)
    # a short replay is easily stretched by other work: more of them, the least kept; a long one
    # (mrac_cl's, tens of microseconds a step) is timed once, as it would cost the study seconds
    return (first if first * COMPILED_SAMPLES > COMPILED_REPEAT_BELOW_S
            else min(first, replay(COMPILED_REPEATS - 1)))


def _simulate(runs: list[_Run], reference: ReferenceTrajectory, actuators: Actuators, rate: str) -> BatchResult:
    plants = [r.plant for r in runs]
    ctrls = [r.controller if isinstance(r.controller, Controller) else r.controller() for r in runs]
    if rate == "1s":
        supervisor = PROTECTED_SUPERVISOR if all(r.name in SUPERVISED for r in runs) else None
        res = simulate_sampled(plants, ctrls, reference, actuators=actuators, supervisor=supervisor)
        # a step controller's own supervisor (mrac_hedged's, the governed rows' online law's): the
        # sampled loop records only the supervisors it runs itself
        for run, ctl in zip(res.runs or [], ctrls):
            sup = getattr(ctl, "supervisor", None)
            if sup is not None and "supervisor" not in run.extra:
                run.extra["supervisor"] = sup.to_dict()
        return res
    return simulate_batch(plants, ctrls, reference, actuators=Actuators(actuators.lower, actuators.upper,
                                                                        names=actuators.names))


def _run_doc(res: SimulationResult, metrics: Any, diverged: bool, actuators: Actuators, feas: float) -> dict[str, Any]:
    am = actuator_metrics(res.t, res.u, actuators)
    bad = diverged or not np.all(np.isfinite(res.theta)) or not np.all(np.isfinite(res.u))
    return {
        "inputs": {name: {k: v[k] for k in ("travel", "time_at_limit", "peak_rate", "hf_share")}
                   for name, v in am.to_dict().items()},
        "mae": np.asarray(metrics.mae, float).tolist(),
        "ce_l1": float(metrics.ce_l1),
        "u_min": am.u_min.tolist(),
        "u_max": am.u_max.tolist(),
        "diverged": bool(bad),
        "cpu_s": float(metrics.cpu_s),
        "feasible_fraction": float(feas),
        **({"u_cmd_min": np.min(res.extra["u_cmd"], axis=0).tolist(),
            "u_cmd_max": np.max(res.extra["u_cmd"], axis=0).tolist()} if "u_cmd" in res.extra else {}),
        **({"solver": res.extra["counts"]} if "counts" in res.extra else {}),
        **({"step_s": _step_stats(res.extra["step_s"])} if "step_s" in res.extra else {}),
        **({"solve_s": _step_stats(res.extra["solve_s"])} if "solve_s" in res.extra else {}),
        **({"supervised": bool(res.extra["supervisor"]["events"]),
            "supervisor_events": res.extra["supervisor"]["events"]} if "supervisor" in res.extra else {}),
    }


def _step_stats(step_s: np.ndarray) -> dict[str, float]:
    """Median, 99th percentile and largest wall time of a controller's steps [s]."""
    step_s = np.asarray(step_s, float)
    if step_s.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "count": 0}
    return {"median": float(np.median(step_s)), "p99": float(np.percentile(step_s, 99)), "max": float(step_s.max()),
            "count": int(step_s.size)}


def _nmae(mae: list[float], base: list[float] | None, span: np.ndarray) -> list[float | None]:
    if base is None:
        return [None] * len(mae)
    return [None if (b is None or b <= ZERO_DIVISOR * s) else a / b for a, b, s in zip(mae, base, span)]


def run_deploy(
    experiment: Experiment,
    *,
    preset: StudyPreset | None = None,
    actuators: Actuators | None = None,
    n_samples: int | None = None,
    multipliers: Sequence[float] = SWEEP_MULTIPLIERS,
    tuning: bool = True,
    clock_start: float | None = None,
    optimal_cache: Any = True,
    jobs: int | None = 1,
) -> DeployResult:
    """Simulate the deployment study on ``experiment``.

    Parameters
    ----------
    experiment : Experiment
        The TEDS experiment or the embedded synthetic one.
    preset : StudyPreset, optional
        Hyper-parameters of the LQR and of the unprotected ``mrac`` (the ``tuned`` preset).
    actuators : Actuators, optional
        The actuator model (:func:`~adaptive_ies.models.actuators.ghx_actuators`).
    n_samples : int, optional
        Shorten the horizon (tests, quick looks).
    multipliers : sequence of float
        The sweep's mu values (empty: mu = 1.5 only).
    tuning : bool
        Simulate the tuning grid of the Pareto figure.
    clock_start : float, optional
        ``time.perf_counter()`` when the command started, for the runtime target (now if omitted).
    optimal_cache : bool or path
        Where the clairvoyant bounds are cached (:func:`~adaptive_ies.studies.optimal.optimal_bound`):
        ``True`` the user cache, a folder, or ``False`` for none.
    jobs : int or None
        Processes to use: with 2 or more, the MPC rows (:data:`REMOTE_ROWS`) run in ``jobs - 1``
        spawned worker processes beside this one (a script that does this must guard its entry with
        ``if __name__ == "__main__":``, as :mod:`multiprocessing` requires); 1 (the default) runs
        everything here; None: 2 where the machine has two cores or more (the command line's
        default). The results are the same either way.

    Returns
    -------
    DeployResult
    """
    start = time.perf_counter() if clock_start is None else clock_start
    workers = _workers(jobs)
    preset = preset or load_preset("tuned")
    act = actuators or ghx_actuators()
    paper = study_reference(experiment, n_samples)
    refs = {"paper": paper, "feasible": feasible_reference(paper, ghx_case().nominal, act)}
    mus = sorted({round(float(m), 6) for m in multipliers} | {MAIN_MULTIPLIER})
    feas = _feasibility(refs, mus, act)

    # The MPCs (about 10x the cost of an MRAC run) run at mu = 1.5 and, on the feasible reference, at
    # the sweep points where exact tracking stays within the limits and, without the disturbance, at
    # every sweep point (issue 22's comparison with the clairvoyant bound).
    mpc_mus = {(ref, c): {MAIN_MULTIPLIER} | ({mu for mu in mus if feas[(c, ref, mu)] == 1.0 or c == "no_disturbance"}
                                             if ref == "feasible" else set())
               for ref in REFERENCES for c in CASES}
    spans = {name: np.ptp(r.x_ref, axis=0) for name, r in refs.items()}
    optimal = _optimal_points(refs, mus, act, optimal_cache)
    feasible_mus = {mu for c in CASES for mu in mus if feas[(c, "feasible", mu)] == 1.0} - {MAIN_MULTIPLIER}
    keep_mu = {"paper": MAIN_MULTIPLIER, "feasible": max(feasible_mus, default=MAIN_MULTIPLIER)}
    doc_runs: dict[tuple[str, str, str, float, str], dict[str, Any]] = {}
    kept: dict[tuple[str, str, str, float, str], SimulationResult] = {}
    params: dict[tuple[str, str, str, float, str], dict[str, np.ndarray]] = {}
    tracker = ghx_case("no_disturbance", 1.0, preset, controllers=("lqr_perturbed",)).tracker
    K = tracker.K  # the nominal LQR's gain: the same in every case and at every mu
    plan = _Plan(refs, spans, mus, mpc_mus, preset, act)
    groups = [(ref_name, rate, name) for ref_name in refs for rate in RATES for name in ROWS]
    # the step controllers' groups (Python at every sample, most of the study's time) go to worker
    # processes while this one runs the compiled rest, and every group's result is the same either
    # way; per case, the feasible reference's (the most runs) first: this process takes over the tail
    remote = sorted(((*g, c) for g in groups if g[2] in REMOTE_ROWS for c in CASES),
                    key=lambda k: (k[0] != "feasible", k[2] == MPC_ADAPTIVE)) if workers else []
    pending = _submit(plan, remote, workers)

    def record(done: dict[tuple[str, ...], tuple[list[_Run], BatchResult]]) -> None:
        """Each run's document, and the trajectories and parameter traces the figures keep."""
        for key, (group, res) in done.items():
            ref_name, rate = key[:2]
            for r, i in zip(group, range(len(group))):
                run = res.runs[i]
                ff = feas[("nominal", ref_name, 1.0)] if r.name == "lqr_nominal" else feas[(r.case, ref_name, r.mu)]
                at = (r.case, ref_name, rate, r.mu, r.name)
                doc_runs[at] = _run_doc(run, res.metrics[i], res.diverged[i], act, ff)
                if rate == "1s" and ref_name == "feasible" and r.name in TIMED_COMPILED:
                    doc_runs[at]["compiled_step_s"] = _compiled_step_s(r, run, refs[ref_name])
                if r.name in GOVERNED_ROWS:  # the governor's counts, not a solver's
                    doc_runs[at]["governor"] = doc_runs[at].pop("solver")
                keep = (r.name == "lqr_nominal" or np.isclose(r.mu, MAIN_MULTIPLIER)
                        or np.isclose(r.mu, keep_mu[ref_name]))
                if r.name in ADAPTIVE_LAWS:
                    traces = parameter_traces(run, r.plant, r.controller, K, refs[ref_name])
                    doc_runs[at]["parameters"] = parameter_summary(traces, r.controller, run)
                    if keep:
                        params[at] = traces
                if keep:
                    kept[at] = run

    try:
        local: dict[tuple[str, str, str], tuple[list[_Run], BatchResult]] = {}
        for ref_name in refs:
            for rate in RATES:
                todo = plan.runs(ref_name, rate, exclude=[g[2] for g in remote if g[:2] == (ref_name, rate)])
                for name in ROWS:
                    group = [r for r in todo if r.name == name]
                    if group:
                        local[(ref_name, rate, name)] = (group, _simulate(group, refs[ref_name], act, rate))
        record(local)
        # what needs no remote row runs before the wait (the documents' keys do not depend on the order)
        pareto = _tuning_grid(refs["feasible"], keep_mu["feasible"], preset, act, doc_runs) if tuning else []
        lipschitz = {(c, mu): l1_lipschitz(ghx_case(c, mu, preset, theta_lr=THETA_LR * np.eye(2), tracker=tracker,
                                                   controllers=("lqr_perturbed",)).plants["lqr_perturbed"], K)
                     for c in CASES for mu in mus}
        # the remote groups no worker has started yet run here, the last queued first
        record({k: _remote_group(plan, k) for k in reversed(list(pending)) if pending[k].cancel()})
        try:
            record({k: f.result() for k, f in pending.items() if not f.cancelled()})
        except BrokenProcessPool:
            raise RuntimeError("run_deploy: a worker process ended abruptly; a script that runs it with jobs > 1 "
                               "must guard its entry with `if __name__ == \"__main__\":` (or pass jobs=1)") from None
    finally:
        for f in pending.values():
            f.cancel()
    doc = _document(experiment, refs, act, preset, mus, feas, doc_runs, optimal)
    doc["l1"] = _finite({"settings": _l1_settings_doc(l1_settings()),
                         "condition": l1_condition(l1_design(tracker, settings=l1_settings()), lipschitz)})
    doc["pareto"] = _finite(pareto)
    doc["targets"] = deploy_targets(doc, elapsed_s=time.perf_counter() - start)
    # the nominal plant's runs serve every case: index them under each case for the figures
    for (case, ref_name, rate, mu, name), run in list(kept.items()):
        if case == "*":
            for c in CASES:
                kept[(c, ref_name, rate, mu, name)] = run
    for (case, ref_name, rate, mu, name), run in list(params.items()):
        if case == "*":
            for c in CASES:
                params[(c, ref_name, rate, mu, name)] = run
    return DeployResult(experiment, refs, act, doc, kept, pareto, params)


def _one_step_targets(doc: dict[str, Any], mus: list[float]) -> dict[str, Any]:
    """Issue 22's adaptive-law targets for each ``osa_*`` row at each ``(case, mu)`` with an
    ``optimal``: the candidates' checks of :func:`adaptive_target` over :data:`ONE_STEP_ROWS`, with
    ``met`` per part."""
    points = [{**c, "case": p["case"], "multiplier": p["multiplier"], "optimal_wmae": p["optimal_wmae"],
               "step_share_of_mpc_nominal": (None if not p["mpc_nominal_step_s"]
                                             else c["step_s"] / p["mpc_nominal_step_s"]),
               "compiled_share_of_mpc_nominal": (None if not p["mpc_nominal_solve_s"] or c["compiled_step_s"] is None
                                                 else c["compiled_step_s"] / p["mpc_nominal_solve_s"]),
               "met": c["parts"]}
              for p in adaptive_target(doc, candidates=tuple(ONE_STEP_ROWS), mus=mus)["points"]
              if p["optimal_wmae"] is not None for c in p["candidates"]]
    adaptive = [p for p in points if p["controller"] == "osa_adaptive"]
    return {"rule": (f"issue 22's adaptive-law targets: wmae <= {ADAPTIVE_TARGET_RATIO:g}x optimal's where that exceeds "
                     f"{MPC_TARGET_FLOOR:g}, else <= {ADAPTIVE_TARGET_FLOOR:g}; not diverged; command within the range "
                     f"widened by {COMMAND_MARGIN:g} of it on each side; travel <= {ADAPTIVE_TRAVEL_RATIO:g}x "
                     f"lqr_nominal's per input; step <= {ADAPTIVE_COMPUTE_SHARE:g} of mpc_nominal's median (at the "
                     "point, else the median of the case's mpc_nominal rows), like for like: the step inside a "
                     "compiled loop against OSQP's own time per solve (compute_figure), the Python-called step "
                     "against the MPC's Python-called step beside it"),
            "points": points, "met": bool(adaptive) and all(all(p["met"].values()) for p in adaptive)}


def optimal_points(mus: Sequence[float]) -> list[tuple[str, str, float]]:
    """``(case, reference, mu)`` where the study computes ``optimal``: the ``feasible`` reference at
    every mu of the sweep without the disturbance and at :data:`MATCHED_OPTIMAL_MUS` (the sweep's) with it, and both
    references at :data:`MAIN_MULTIPLIER` (each bound costs a linear programme of seconds, the matched
    case's up to four; they are cached on disk)."""
    pts = [("no_disturbance", "feasible", mu) for mu in mus]
    pts += [("matched_disturbance", "feasible", mu) for mu in mus if any(np.isclose(mu, m) for m in MATCHED_OPTIMAL_MUS)]
    pts += [(c, "paper", MAIN_MULTIPLIER) for c in CASES]
    return pts


def _optimal_points(refs: dict[str, ReferenceTrajectory], mus: list[float], act: Actuators,
                    cache: Any) -> dict[tuple[str, str, float], dict[str, Any]]:
    """``(case, reference, mu) -> {"record", "x", "u"}`` of :func:`~.optimal.optimal_bound`."""
    out = {}
    for case, ref_name, mu in optimal_points(mus):
        plant = ghx_case(case, mu, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",)).plants["lqr_perturbed"]
        record, x, u = optimal_bound(plant, refs[ref_name], act, cache=cache)
        out[(case, ref_name, mu)] = {"record": record, "x": x, "u": u, "t": refs[ref_name].t}
    return out


def _feasibility(refs: dict[str, ReferenceTrajectory], mus: list[float], act: Actuators) -> dict[tuple[str, str, float], float]:
    """``(case, reference, mu) -> feasible_fraction`` of the perturbed plant, and the nominal plant's."""
    out = {}
    for ref_name, ref in refs.items():
        for case in CASES:
            for mu in mus:
                plant = ghx_case(case, mu, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",)).plants["lqr_perturbed"]
                out[(case, ref_name, mu)] = feasibility(plant, ref, act).feasible_fraction
        out[("nominal", ref_name, 1.0)] = feasibility(ghx_case().nominal, ref, act).feasible_fraction
    return out


def _document(experiment: Experiment, refs: dict[str, ReferenceTrajectory], act: Actuators, preset: StudyPreset,
              mus: list[float], feas: dict, runs: dict, optimal: dict | None = None) -> dict[str, Any]:
    """The ``metrics.json`` document (``cases``, ``sweep``, ``feasibility``) from the run records.

    Every record gets ``wmae`` (spec section 8, the reference's spans) and, at ``1s`` where
    ``optimal`` was computed, ``wmae_ratio`` (its ``wmae`` over ``optimal``'s; ``None`` where that is
    at most :data:`OPTIMAL_ZERO`, or at the ``continuous`` rate, whose inputs are not held over the
    samples the bound holds them over). ``optimal`` itself is a row of the ``1s`` blocks.
    """
    spans = {name: np.ptp(ref.x_ref, axis=0) for name, ref in refs.items()}
    optimal = optimal or {}

    def opt_wmae(case: str, ref: str, mu: float) -> float | None:
        o = optimal.get((case, ref, mu))
        return None if o is None else float(o["record"]["wmae"])

    def ratio(w: float, case: str, ref: str, rate: str, mu: float) -> float | None:
        o = opt_wmae(case, ref, mu)
        return None if (rate != "1s" or o is None or o <= OPTIMAL_ZERO) else w / o

    def record(case: str, ref: str, rate: str, mu: float, name: str) -> dict[str, Any] | None:
        if name == OPTIMAL:
            return _optimal_doc(optimal, case, ref, mu, act, feas, runs, spans[ref]) if rate == "1s" else None
        key = ("*", ref, rate, 1.0, name) if name == "lqr_nominal" else (case, ref, rate, mu, name)
        rec = runs.get(key)
        if rec is None:
            return None
        base = runs.get((case, ref, rate, mu, "lqr_perturbed"))
        w = weighted_mae(rec["mae"], spans[ref])
        # lqr_nominal runs on the nominal plant: the perturbed plant's bound is not its limit
        return {**rec, "nmae": _nmae(rec["mae"], None if base is None else base["mae"], spans[ref]), "wmae": w,
                "wmae_ratio": None if name == "lqr_nominal" else ratio(w, case, ref, rate, mu)}

    names = (*ROWS, OPTIMAL)
    cases: dict[str, Any] = {}
    sweep = []
    for case in CASES:
        cases[case] = {}
        for ref in REFERENCES:
            cases[case][ref] = {}
            for rate in RATES:
                ctrls = {n: r for n in names if (r := record(case, ref, rate, MAIN_MULTIPLIER, n)) is not None}
                cases[case][ref][rate] = {"feasible_fraction": feas[(case, ref, MAIN_MULTIPLIER)], "controllers": ctrls,
                                          "optimal_wmae": opt_wmae(case, ref, MAIN_MULTIPLIER) if rate == "1s" else None}
                for mu in mus:
                    for n in names:
                        r = record(case, ref, rate, mu, n)
                        if r is None:
                            continue
                        sweep.append({"case": case, "reference": ref, "rate": rate, "multiplier": mu, "controller": n,
                                      "nmae": r["nmae"], "mae": r["mae"], "wmae": r["wmae"],
                                      "wmae_ratio": r["wmae_ratio"], "cpu_s": r["cpu_s"],
                                      "travel": {k: v["travel"] for k, v in r["inputs"].items()},
                                      "feasible_fraction": r["feasible_fraction"], "diverged": r["diverged"],
                                      **({k: r[k] for k in ("parameters", "supervised", "step_s", "solve_s", "compiled_step_s", "bound", "u_cmd_min",
                                                            "u_cmd_max", "governor") if k in r})})
    return _finite({
        "data": {"source": experiment.label(), "synthetic": bool(experiment.synthetic),
                 "n_samples": int(refs["paper"].n_samples), "dt": float(np.median(np.diff(refs["paper"].t)))},
        "actuators": act.to_dict(),
        "preset": {"name": preset.name, **preset.to_dict()},
        "protected": _settings_doc(protected_settings()),
        "concurrent": {**_concurrent_doc(concurrent_settings()), "law": "protected + concurrent term",
                       "rates": ["1s"]},
        "mpc": {"horizon": MPC_HORIZON, "sample_time_s": 1.0, "rates": ["1s"],
                "state_weights_per_span2": list(MPC_STATE_WEIGHTS), "input_weight_per_range2": MPC_INPUT_WEIGHT,
                "terminal": "dare", "offset_free": True, "solver": "OSQP",
                "multipliers": sorted({r["multiplier"] for r in sweep if r["controller"] in MPC_CONTROLLERS})},
        "governor": {"rows": {n: {"law": law, "compensation": comp} for n, (law, comp) in GOVERNED_ROWS.items()},
                     "multipliers": list(GOVERNED_MUS), "kind": "scalar",
                     **{k: v for k, v in asdict(deploy_governor(True)).items() if k != "compensation"}},
        "antiwindup": {L1_AW: {"law": "l1", **_l1_settings_doc(l1_aw_settings()),
                               "predictor_input": l1_aw_settings().predictor_input, "multipliers": "sweep"},
                       MRAC_HEDGED: {"law": "mrac_protected", "hedging": "B_h = B_r", "multipliers": list(HEDGED_MUS),
                                     "supervisor_max_error": list(PROTECTED_SUPERVISOR.max_error)}},
        "mpc_adaptive": {"points": [{"case": c, "multiplier": m} for c, m in MPC_ADAPTIVE_POINTS],
                         **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(deploy_rls()).items()}},
        "one_step": {"rows": {n: {"adapt": a, **{k: (list(v) if isinstance(v, tuple) else v)
                                                 for k, v in asdict(one_step_design(n)).items()}}
                              for n, a in ONE_STEP_ROWS.items()}, "rates": ["1s"], "reference": "feasible"},
        "optimal": {"zero": OPTIMAL_ZERO, "spans": {k: v.tolist() for k, v in spans.items()},
                    "points": [{"case": c, "reference": r, "multiplier": mu, **o["record"]}
                               for (c, r, mu), o in sorted(optimal.items())]},
        "theta_lr": THETA_LR,
        "multiplier": MAIN_MULTIPLIER,
        "nmae_zero_divisor": ZERO_DIVISOR,
        "feasibility": [{"case": c, "reference": r, "multiplier": mu, "feasible_fraction": feas[(c, r, mu)]}
                        for c in CASES for r in REFERENCES for mu in mus]
                       + [{"case": "nominal_plant", "reference": r, "multiplier": 1.0,
                           "feasible_fraction": feas[("nominal", r, 1.0)]} for r in REFERENCES],
        "cases": cases,
        "sweep": sweep,
    })


def _optimal_doc(optimal: dict, case: str, ref: str, mu: float, act: Actuators, feas: dict, runs: dict,
                 span: np.ndarray) -> dict[str, Any] | None:
    """The ``optimal`` row: the bound's trajectory measured as a run (inputs, MAE, ``wmae``)."""
    o = optimal.get((case, ref, mu))
    if o is None:
        return None
    rec, x, u = o["record"], o["x"], o["u"]
    t = o["t"]
    am = actuator_metrics(t, u, act)
    base = runs.get((case, ref, "1s", mu, "lqr_perturbed"))
    ce = np.abs(u).sum(axis=1)
    return {
        "inputs": {name: {k: v[k] for k in ("travel", "time_at_limit", "peak_rate", "hf_share")}
                   for name, v in am.to_dict().items()},
        "mae": list(rec["mae"]), "nmae": _nmae(list(rec["mae"]), None if base is None else base["mae"], span),
        "wmae": float(rec["wmae"]), "wmae_ratio": 1.0 if rec["wmae"] > OPTIMAL_ZERO else None,
        "ce_l1": float(np.trapezoid(ce, t)), "u_min": am.u_min.tolist(), "u_max": am.u_max.tolist(),
        "diverged": False, "cpu_s": float(rec["solve_s"]), "feasible_fraction": float(feas[(case, ref, mu)]),
        "bound": {k: rec[k] for k in ("method", "kind", "status", "cached", "iterations", "best_iteration", "residual",
                                      "wmae_open_loop_replay", "computed_s") if k in rec},
    }


def _settings_doc(s: MRACSettings) -> dict[str, Any]:
    return {"gamma": s.gamma, "q_lyap": s.q_lyap, "sigma": s.sigma, "explicit_d": s.explicit_d,
            "use_basis": s.use_basis, "initial": s.initial, "leak_to": s.leak_to, "augmented_error": s.augmented_error,
            "gamma_d": s.gamma_d, "projection": s.projection, "projection_eps": s.projection_eps,
            "e_modification": s.e_modification, "dead_zone": s.dead_zone, "crm": s.crm,
            "supervisor_max_error": list(PROTECTED_SUPERVISOR.max_error)}


def _concurrent_doc(s: ConcurrentSettings) -> dict[str, Any]:
    return {"stack_size": s.stack_size, "record_threshold": s.record_threshold, "gain": s.gain, "window": s.window,
            "polyorder": s.polyorder}


def _l1_settings_doc(s: L1Settings) -> dict[str, Any]:
    return {"law": s.law, "sample_period": s.sample_period, "bandwidth": np.asarray(s.bandwidth, float).tolist(),
            "filter_order": s.filter_order, "rates": list(RATES),
            "projection": "none (the piecewise law has no projection; theta_max, sigma_max and gain are unused)"}


def _tuning_grid(ref: ReferenceTrajectory, mu: float, preset: StudyPreset, act: Actuators,
                 runs: dict) -> list[dict[str, Any]]:
    """``mrac_protected`` over :data:`TUNING_GRID` at ``mu`` on ``ref`` at 1 s, both cases.

    Each point: per case the nMAE (against that case's ``lqr_perturbed``) and the travel ratio (the
    largest over the inputs of travel / ``lqr_nominal``'s travel).
    """
    span = np.ptp(ref.x_ref, axis=0)
    nom = runs[("*", "feasible", "1s", 1.0, "lqr_nominal")]
    nom_travel = np.array([v["travel"] for v in nom["inputs"].values()])
    grid = [(g, s) for g in TUNING_GRID["gamma"] for s in TUNING_GRID["sigma"]]
    points = [{"gamma": g, "sigma": s, "q_lyap": 1e-6, "cases": {}} for g, s in grid]
    for case in CASES:
        c = ghx_case(case, mu, preset, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
        plant = c.plants["lqr_perturbed"]
        ctrls = [mrac_controller(plant, protected_settings(gamma=g, sigma=s), tracker=c.tracker, name="grid") for g, s in grid]
        res = simulate_sampled([plant] * len(ctrls), ctrls, ref, actuators=act)
        base = runs[(case, "feasible", "1s", mu, "lqr_perturbed")]["mae"]
        for p, run, m, d in zip(points, res.runs, res.metrics, res.diverged):
            trav = np.array([np.abs(np.diff(run.u[:, j])).sum() for j in range(run.u.shape[1])])
            p["cases"][case] = {"nmae": _nmae(m.mae.tolist(), base, span), "mae": m.mae.tolist(),
                                "travel_ratio": float(np.max(trav / np.where(nom_travel > 0, nom_travel, np.inf))),
                                "diverged": bool(d)}
    for p in points:
        p["multiplier"] = mu
        p["protected"] = bool(np.isclose(p["gamma"], protected_settings().gamma) and p["sigma"] == protected_settings().sigma)
    return points


def deploy_targets(doc: dict[str, Any], *, elapsed_s: float | None = None, limit_s: float = 120.0) -> dict[str, Any]:
    """Issue 11's targets (and issue 13's MPC comparison), met or missed, with the numbers.

    On the ``feasible`` reference at ``1s``, both cases: (a) at every sweep point above mu = 1 with
    ``feasible_fraction`` 1, ``mrac_protected``'s nMAE <= 0.5 on both states and its travel <= 2x
    ``lqr_nominal``'s (per input); (b) at every sweep point it does not diverge and its nMAE <= 1
    wherever defined; (c) the command takes <= ``limit_s``; (d) ``mrac_protected``'s MAE is no
    worse than ``mpc_nominal``'s on both states at the points of (a). The targets are stated for
    the real data; on the embedded data they are computed the same way and marked so.
    """
    sweep = [r for r in doc["sweep"] if r["reference"] == "feasible" and r["rate"] == "1s"]
    by = {(r["case"], r["multiplier"], r["controller"]): r for r in sweep}
    mus = sorted({r["multiplier"] for r in sweep})
    out: dict[str, Any] = {"applies_to": "real data, feasible reference, rate 1s",
                           "data_is_synthetic": bool(doc["data"]["synthetic"])}
    a_points, b_points, d_points = [], [], []
    for case in CASES:
        nom = by.get((case, 1.0, "lqr_nominal")) or next(r for r in sweep if r["controller"] == "lqr_nominal")
        for mu in mus:
            p = by.get((case, mu, "mrac_protected"))
            if p is None:
                continue
            nm = p["nmae"]
            ok_b = (not p["diverged"]) and all(v is None or v <= 1.0 for v in nm)
            b_points.append({"case": case, "multiplier": mu, "nmae": nm, "diverged": p["diverged"], "met": ok_b})
            if mu > 1.0 and p["feasible_fraction"] == 1.0:
                ratio = {k: (p["travel"][k] / nom["travel"][k] if nom["travel"][k] > 0 else None) for k in p["travel"]}
                ok_a = (all(v is not None and v <= 0.5 for v in nm)
                        and all(v is not None and v <= 2.0 for v in ratio.values()))
                a_points.append({"case": case, "multiplier": mu, "nmae": nm, "travel_ratio": ratio, "met": ok_a})
                mpc = by.get((case, mu, "mpc_nominal"))
                if mpc is not None:
                    ok_d = all(a <= b for a, b in zip(p["mae"], mpc["mae"]))
                    d_points.append({"case": case, "multiplier": mu, "mae_mrac_protected": p["mae"],
                                     "mae_mpc_nominal": mpc["mae"], "met": ok_d})
    out["feasible_points"] = {"rule": "nMAE <= 0.5 on both states and travel <= 2x lqr_nominal per input",
                              "points": a_points, "met": bool(a_points) and all(p["met"] for p in a_points)}
    out["all_points"] = {"rule": "not diverged and nMAE <= 1 on both states where defined",
                         "points": b_points, "met": bool(b_points) and all(p["met"] for p in b_points)}
    out["mpc_nominal"] = {"rule": "mrac_protected MAE <= mpc_nominal MAE on both states at the points above",
                          "points": d_points, "met": bool(d_points) and all(p["met"] for p in d_points)}
    e_points = []
    for case in CASES:
        for mu in mus:
            opt = by.get((case, mu, OPTIMAL))
            if opt is None:
                continue
            for name in MPC_CONTROLLERS:
                r = by.get((case, mu, name))
                if r is None:
                    continue
                o = float(opt["wmae"])
                if o > MPC_TARGET_FLOOR:
                    ok = (not r["diverged"]) and r["wmae"] <= MPC_TARGET_RATIO * o
                else:
                    ok = (not r["diverged"]) and r["wmae"] <= 2.0 * MPC_TARGET_FLOOR
                e_points.append({"case": case, "multiplier": mu, "controller": name, "wmae": r["wmae"],
                                 "optimal_wmae": o, "wmae_ratio": r["wmae_ratio"], "met": bool(ok)})
    nd = [p for p in e_points if p["case"] == "no_disturbance"]
    out["mpc_optimal"] = {"rule": (f"mpc_nominal and mpc_oracle wmae <= {MPC_TARGET_RATIO:g}x optimal's where that "
                                   f"exceeds {MPC_TARGET_FLOOR:g}, else <= {2 * MPC_TARGET_FLOOR:g}, at every sweep point "
                                   "without the disturbance (issue 22)"),
                          "points": e_points, "met": bool(nd) and all(p["met"] for p in nd)}
    out["adaptive_optimal"] = adaptive_target(doc)
    out["one_step"] = _one_step_targets(doc, mus)
    if elapsed_s is not None:
        out["runtime"] = {"rule": f"the whole deploy command <= {limit_s:g} s", "seconds": float(elapsed_s),
                          "limit_s": limit_s, "met": bool(elapsed_s <= limit_s),
                          "note": "measured up to writing the outputs (the figures and report come after)"}
    return _finite(out)


def mpc_solve_per_step_s(row: dict[str, Any]) -> float | None:
    """An MPC row's solver time per step [s]: the median of OSQP's own time per solve (``solve_s``),
    None where it was not recorded."""
    v = (row.get("solve_s") or {}).get("median")
    return None if v is None or not np.isfinite(v) else float(v)


def compute_per_step_s(row: dict[str, Any], n_samples: int) -> float:
    """A row's compute per step as called from Python [s]: its measured step time (median) where it
    has one (the step controllers: MPCs, governed laws, the one-step rows), else its run's CPU time
    over its samples (the compiled loop's rows, plant integration included: an upper bound of the
    controller's share)."""
    st = row.get("step_s")
    if st and np.isfinite(st.get("median", np.nan)):
        return float(st["median"])
    return float(row["cpu_s"]) / max(int(n_samples), 1)


def compiled_per_step_s(row: dict[str, Any]) -> float | None:
    """A row's step inside a compiled loop [s per sample] (``compiled_step_s``, :data:`TIMED_COMPILED`),
    None where it was not measured."""
    v = row.get("compiled_step_s")
    return None if v is None or not np.isfinite(v) else float(v)


#: Which of a candidate's two compute figures issue 22's compute part reads, each against
#: ``mpc_nominal``'s figure of the same kind: ``"compiled"``, the law's step inside a compiled loop
#: (:func:`compiled_per_step_s`) against OSQP's own time per solve (:func:`mpc_solve_per_step_s`: the
#: update of the problem's vectors and the solve, in the solver's C, no Python); ``"python"``, the
#: Python-called step (:func:`compute_per_step_s`) against the MPC's Python-called step (its observer,
#: the vectors built in numpy and OSQP's call). The compiled pair is the verdict's where both are
#: measured (the laws are deployed compiled: the FMU's generated C, the compiled sampled loop, and an
#: MPC is deployed as its solver), else the Python pair; both are recorded. A law's compiled step
#: against the MPC's Python-called one would credit the law with the Python call it does not pay and
#: charge the MPC with it: the two figures are compared only within a kind.
COMPUTE_FIGURE = "compiled"


def _adaptive_checks(r: dict[str, Any], opt: float | None, nom: dict[str, Any] | None, mpc_s: float | None,
                     lower: np.ndarray, upper: np.ndarray, n_samples: int,
                     compiled_median: float | None = None, mpc_solve_s: float | None = None) -> dict[str, Any]:
    """One candidate row against each part of issue 22's adaptive-law target (None: not measurable).

    ``mpc_s`` is ``mpc_nominal``'s Python-called step, ``mpc_solve_s`` OSQP's own time per solve
    [s] (:data:`COMPUTE_FIGURE`: each compared with the candidate's figure of the same kind).
    ``compiled_median``: the row's compiled step over the case's points (median), what the compute
    part reads (one replay of a millisecond or two is easily stretched by other work on the
    machine; the law's step does not depend on mu); the point's own figure where not given."""
    pad = COMMAND_MARGIN * (upper - lower)
    if "u_cmd_min" in r:
        lo_ok = np.asarray(r["u_cmd_min"], float) >= lower - pad
        hi_ok = np.asarray(r["u_cmd_max"], float) <= upper + pad
        command = bool(np.all(lo_ok) and np.all(hi_ok))
    else:
        command = None
    if opt is None:
        tracking, bound = None, None
    elif opt > MPC_TARGET_FLOOR:
        bound = ADAPTIVE_TARGET_RATIO * opt
        tracking = bool(r["wmae"] <= bound)
    else:
        bound = ADAPTIVE_TARGET_FLOOR
        tracking = bool(r["wmae"] <= bound)
    ratios = ({k: (r["travel"][k] / nom["travel"][k] if nom["travel"][k] > 0 else None) for k in r["travel"]}
              if nom is not None else {})
    travel = (all(v is not None and v <= ADAPTIVE_TRAVEL_RATIO for v in ratios.values()) if ratios else None)
    step = compute_per_step_s(r, n_samples)
    compiled = compiled_per_step_s(r) if compiled_median is None else float(compiled_median)
    ok_mpc = mpc_s is not None and np.isfinite(mpc_s)
    ok_solve = mpc_solve_s is not None and np.isfinite(mpc_solve_s)
    python_ok = bool(step <= ADAPTIVE_COMPUTE_SHARE * mpc_s) if ok_mpc else None
    compiled_ok = (bool(compiled <= ADAPTIVE_COMPUTE_SHARE * mpc_solve_s) if (ok_solve and compiled is not None)
                   else None)
    figure = "compiled" if (COMPUTE_FIGURE == "compiled" and compiled_ok is not None) else "python"
    compute = compiled_ok if figure == "compiled" else python_ok
    parts = {"tracking": tracking, "not_diverged": not r["diverged"], "command_within_bound": command,
             "travel": travel, "compute": compute}
    return {"controller": r["controller"], "wmae": r["wmae"], "wmae_ratio": r.get("wmae_ratio"),
            "wmae_bound": bound, "u_cmd_min": r.get("u_cmd_min"), "u_cmd_max": r.get("u_cmd_max"),
            "travel_ratio": ratios, "step_s": step, "compiled_step_s": compiled,
            "compiled_step_s_at_point": compiled_per_step_s(r),
            "step_figure": ("python" if (r.get("step_s") or {}).get("median") is not None
                            and np.isfinite(r["step_s"]["median"]) else "loop_cpu"),
            "compute_figure": figure, "compute_python": python_ok, "compute_compiled": compiled_ok, "parts": parts,
            "met": all(v is True for v in parts.values())}


def adaptive_target(doc: dict[str, Any], candidates: Sequence[str] = ADAPTIVE_CANDIDATES,
                    mus: Sequence[float] = SWEEP_MULTIPLIERS) -> dict[str, Any]:
    """Issue 22's target for the best adaptive law, met or missed per case and mu, with the numbers.

    On the ``feasible`` reference at ``1s``, at each case and mu of ``mus`` (1.0 to 2.0), among the
    ``candidates`` (:data:`ADAPTIVE_CANDIDATES`: the MRAC family, the L1 family, concurrent
    learning) that ran there: ``wmae`` at most :data:`ADAPTIVE_TARGET_RATIO` x ``optimal``'s where
    that exceeds :data:`MPC_TARGET_FLOOR`, else at most :data:`ADAPTIVE_TARGET_FLOOR`; not diverged;
    the command within the range widened by :data:`COMMAND_MARGIN` of its span on each side, per
    input, at every sample (``u_cmd_min``, ``u_cmd_max``); travel at most
    :data:`ADAPTIVE_TRAVEL_RATIO` x ``lqr_nominal``'s per input; compute per step
    (:func:`compute_per_step_s`) at most :data:`ADAPTIVE_COMPUTE_SHARE` of ``mpc_nominal``'s median
    step time (at the point, else the median over the sweep's ``mpc_nominal`` rows of the case). A
    point is met when one candidate meets every part; it names that candidate with the least
    ``wmae``, else the candidate with the least ``wmae`` and the parts it misses. Where ``optimal``
    was not computed the tracking part is None and the point is not met. The goal beyond the issue
    (:data:`ADAPTIVE_GOAL_RATIO`): ``goal_ratio``, the best ratio of a candidate that meets every
    other part, and ``tracking_only``, the best ratio of any candidate that does not diverge, each
    with its factor over the goal.
    """
    sweep = [r for r in doc["sweep"] if r["reference"] == "feasible" and r["rate"] == "1s"]
    by = {(r["case"], r["multiplier"], r["controller"]): r for r in sweep}
    lower, upper = np.asarray(doc["actuators"]["lower"], float), np.asarray(doc["actuators"]["upper"], float)
    n_samples = int(doc["data"]["n_samples"])
    points = []
    for case in CASES:
        nom = by.get((case, 1.0, "lqr_nominal")) or next((r for r in sweep if r["controller"] == "lqr_nominal"), None)
        mpc_rows = [r for r in sweep if r["case"] == case and r["controller"] == "mpc_nominal"]
        mpc_median = (float(np.median([compute_per_step_s(r, n_samples) for r in mpc_rows])) if mpc_rows else None)
        solves = [v for r in mpc_rows if (v := mpc_solve_per_step_s(r)) is not None]
        solve_median = float(np.median(solves)) if solves else None
        compiled = {}
        for name in candidates:
            vals = [v for r in sweep if r["case"] == case and r["controller"] == name
                    and (v := compiled_per_step_s(r)) is not None]
            compiled[name] = float(np.median(vals)) if vals else None
        for mu in mus:
            rows = [by[(case, mu, n)] for n in candidates if (case, mu, n) in by]
            if not rows:
                continue
            o = by.get((case, mu, OPTIMAL))
            opt = None if o is None else float(o["wmae"])
            mpc = by.get((case, mu, "mpc_nominal"))
            mpc_s = compute_per_step_s(mpc, n_samples) if mpc is not None else mpc_median
            solve_s = (mpc_solve_per_step_s(mpc) if mpc is not None else None) or solve_median
            checks = [_adaptive_checks(r, opt, nom, mpc_s, lower, upper, n_samples, compiled[r["controller"]], solve_s)
                      for r in rows]
            meeting = [c for c in checks if c["met"]]
            best = min(meeting or checks, key=lambda c: c["wmae"])
            # the goal beyond the issue: the best ratio among candidates that meet every part but tracking
            usable = [c for c in checks if all(v is True for k, v in c["parts"].items() if k != "tracking")]
            goal_ratio = min((c["wmae_ratio"] for c in usable if c["wmae_ratio"] is not None), default=None)
            # and on tracking alone: the best ratio of a candidate that does not diverge
            tracked = [c for c in checks if c["parts"]["not_diverged"] and c["wmae_ratio"] is not None]
            best_tracking = min(tracked, key=lambda c: c["wmae_ratio"], default=None)
            points.append({"case": case, "multiplier": mu, "optimal_wmae": opt, "mpc_nominal_step_s": mpc_s,
                           "mpc_nominal_solve_s": solve_s,
                           "mpc_step_at_point": mpc is not None, "best": best, "met": bool(best["met"]),
                           "missed": [k for k, v in best["parts"].items() if v is not True],
                           "goal_ratio": goal_ratio,
                           "goal_factor": None if goal_ratio is None else goal_ratio / ADAPTIVE_GOAL_RATIO,
                           "tracking_only": None if best_tracking is None else {
                               "controller": best_tracking["controller"], "wmae_ratio": best_tracking["wmae_ratio"],
                               "goal_factor": best_tracking["wmae_ratio"] / ADAPTIVE_GOAL_RATIO},
                           "candidates": checks})
    return {"rule": (f"the best of {', '.join(candidates)}: wmae <= {ADAPTIVE_TARGET_RATIO:g}x optimal's where that "
                     f"exceeds {MPC_TARGET_FLOOR:g}, else <= {ADAPTIVE_TARGET_FLOOR:g}; not diverged; u_cmd within the "
                     f"range widened by {COMMAND_MARGIN:g} of its span per side at every sample; travel <= "
                     f"{ADAPTIVE_TRAVEL_RATIO:g}x lqr_nominal's per input; compute per step <= "
                     f"{ADAPTIVE_COMPUTE_SHARE:g} of mpc_nominal's, like for like: the candidate's step inside a "
                     "compiled loop (its median over the case's points) against OSQP's own time per solve (median), "
                     "else its Python-called step against the MPC's Python-called step (issue 22; feasible "
                     "reference, 1 s)"),
            "compute_figure": COMPUTE_FIGURE,
            "goal_ratio": ADAPTIVE_GOAL_RATIO, "points": points,
            "met": bool(points) and all(p["met"] for p in points)}
