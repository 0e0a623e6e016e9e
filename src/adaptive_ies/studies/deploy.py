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
* six controllers (:data:`CONTROLLERS`); the two MPCs run at ``1s`` only (a sampled-data design);

how well each tracks, what it asks of the actuators, and whether exact tracking is possible at all
(:func:`~adaptive_ies.control.feasibility.feasibility`). ``mu = 1.5`` is the main point and the
sweep runs ``mu`` over :data:`SWEEP_MULTIPLIERS`.

Every run's metrics are computed as soon as its batch ends and only the trajectories the figures
show are kept (mu = 1.5, and the last feasible sweep point of the ``feasible`` reference).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.feasibility import feasibility
from ..control.mpc import MPCController, MPCSettings
from ..control.mrac import Controller, MRACSettings, mrac_controller
from ..models.actuators import Actuators, ghx_actuators
from ..models.basis import named_basis
from ..models.data import Experiment, ReferenceTrajectory
from ..models.plant import Plant
from ..online.sampled import simulate_sampled
from ..online.supervisor import SupervisorSettings
from ..simulation.actuator_metrics import actuator_metrics
from ..simulation.results import BatchResult, SimulationResult
from ..simulation.simulate import simulate_batch
from .references import feasible_reference
from .reproduce import _finite, study_reference
from .study import StudyPreset, ghx_case, load_preset

__all__ = [
    "CASES",
    "CONTROLLERS",
    "MAIN_MULTIPLIER",
    "MPC_CONTROLLERS",
    "MPC_HORIZON",
    "RATES",
    "REFERENCES",
    "SWEEP_MULTIPLIERS",
    "THETA_LR",
    "TUNING_GRID",
    "ZERO_DIVISOR",
    "DeployResult",
    "deploy_targets",
    "mpc_settings",
    "protected_settings",
    "PROTECTED_SUPERVISOR",
    "run_deploy",
]

CASES = ("no_disturbance", "matched_disturbance")
REFERENCES = ("paper", "feasible")
RATES = ("continuous", "1s")
CONTROLLERS = ("lqr_nominal", "lqr_perturbed", "mrac", "mrac_protected", "mpc_nominal", "mpc_oracle")
#: The MPCs are sampled-data controllers: they run at the ``1s`` rate only.
MPC_CONTROLLERS = ("mpc_nominal", "mpc_oracle")
#: The main multiplier (the paper's "50 % uncertainty").
MAIN_MULTIPLIER = 1.5
#: mu from 1.0 to 2.0 in steps of 0.1 (0.1 resolves the feasible band mu <= 1.1 of the feasible reference).
SWEEP_MULTIPLIERS = tuple(round(1.0 + 0.1 * k, 2) for k in range(11))
#: The matched nonlinearity's size in ``matched_disturbance`` (times identity).
THETA_LR = 0.1
#: MPC horizon [samples of 1 s]. 30 s instead of the MPC's default 60 halves the solve time; with the
#: Riccati terminal weight the horizon only matters while a limit is active.
MPC_HORIZON = 30
#: A divisor of ``nmae`` below this share of the reference's range (per state) counts as zero: the
#: sampling error of an exact tracker (``lqr_perturbed`` at mu = 1 on the ``feasible`` reference).
ZERO_DIVISOR = 1e-4
#: The tuning grid of the Pareto figure (``mrac_protected`` around :func:`protected_settings`):
#: adaptation gains Gamma (with Q_lyap = 1e-6) and sigma-modifications [1/s].
TUNING_GRID = {"gamma": (0.01, 0.03, 0.1, 0.3, 1.0), "sigma": (0.0, 1e-5)}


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
    the nominal LQR's (see the closing note of issue 11 and docs/deploy.md).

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


def mpc_settings(actuators: Actuators, horizon: int = MPC_HORIZON) -> MPCSettings:
    """The deploy MPC: 1 s period, the LQR's weights, the actuators' magnitude and rate limits."""
    return MPCSettings(sample_time=1.0, horizon=horizon, lower=actuators.lower, upper=actuators.upper,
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
    """

    experiment: Experiment
    references: dict[str, ReferenceTrajectory]
    actuators: Actuators
    metrics: dict[str, Any]
    runs: dict[tuple[str, str, str, float, str], SimulationResult]
    pareto: list[dict[str, Any]] = field(default_factory=list)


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
                      actuators: Actuators, u0: np.ndarray) -> dict[str, tuple[Plant, Any]]:
    """``name -> (plant, controller)`` of one case at ``mu``; MPCs as factories (they keep state)."""
    base = [n for n in ("lqr_nominal", "lqr_perturbed", "mrac") if n in names]
    c = ghx_case(case, mu, preset, theta_lr=THETA_LR * np.eye(2), controllers=tuple({*base, "lqr_perturbed"}))
    plant = c.plants["lqr_perturbed"]
    out: dict[str, tuple[Plant, Any]] = {n: (c.plants[n], c.controllers[n]) for n in base}
    if "mrac_protected" in names:
        out["mrac_protected"] = (plant, mrac_controller(plant, protected_settings(), tracker=c.tracker,
                                                        name="mrac_protected"))
    settings = mpc_settings(actuators)
    for name, model in (("mpc_nominal", c.nominal), ("mpc_oracle", c.perturbed)):
        if name in names:
            out[name] = (plant, _mpc_factory(model, settings, u0, name))
    return out


def _mpc_factory(model: Any, settings: MPCSettings, u0: np.ndarray, name: str) -> Any:
    def make() -> MPCController:
        mpc = MPCController(model, settings, u0=u0)
        mpc.name = name
        return mpc
    return make


def _simulate(runs: list[_Run], reference: ReferenceTrajectory, actuators: Actuators, rate: str) -> BatchResult:
    plants = [r.plant for r in runs]
    ctrls = [r.controller if isinstance(r.controller, Controller) else r.controller() for r in runs]
    if rate == "1s":
        supervisor = PROTECTED_SUPERVISOR if all(r.name == "mrac_protected" for r in runs) else None
        return simulate_sampled(plants, ctrls, reference, actuators=actuators, supervisor=supervisor)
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
        **({"solver": res.extra["counts"]} if "counts" in res.extra else {}),
        **({"supervised": bool(res.extra["supervisor"]["events"]),
            "supervisor_events": res.extra["supervisor"]["events"]} if "supervisor" in res.extra else {}),
    }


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

    Returns
    -------
    DeployResult
    """
    start = time.perf_counter() if clock_start is None else clock_start
    preset = preset or load_preset("tuned")
    act = actuators or ghx_actuators()
    paper = study_reference(experiment, n_samples)
    refs = {"paper": paper, "feasible": feasible_reference(paper, ghx_case().nominal, act)}
    mus = sorted({round(float(m), 6) for m in multipliers} | {MAIN_MULTIPLIER})
    feas = _feasibility(refs, mus, act)

    # The MPCs (about 20x the cost of an MRAC run) run at mu = 1.5 and, on the feasible reference,
    # at the sweep points where exact tracking stays within the limits (the comparison).
    mpc_mus = {(ref, c): {MAIN_MULTIPLIER} | ({mu for mu in mus if feas[(c, ref, mu)] == 1.0} if ref == "feasible" else set())
               for ref in REFERENCES for c in CASES}
    # the figures show mu = 1.5 and the largest mu at which the feasible reference is feasible in a case
    feasible_mus = {mu for c in CASES for mu in mpc_mus[("feasible", c)]} - {MAIN_MULTIPLIER}
    keep_mu = {"paper": MAIN_MULTIPLIER, "feasible": max(feasible_mus, default=MAIN_MULTIPLIER)}
    doc_runs: dict[tuple[str, str, str, float, str], dict[str, Any]] = {}
    kept: dict[tuple[str, str, str, float, str], SimulationResult] = {}
    for ref_name, ref in refs.items():
        u0 = act.clip(ref.u_ref[0])
        for rate in RATES:
            todo: list[_Run] = []
            for case in CASES:
                for mu in mus:
                    names = [n for n in CONTROLLERS if n != "lqr_nominal" and not (n in MPC_CONTROLLERS and (
                        rate != "1s" or mu not in mpc_mus[(ref_name, case)]))]
                    for name, (plant, ctl) in _case_controllers(case, mu, preset, names, act, u0).items():
                        todo.append(_Run(case, ref_name, rate, mu, name, plant, ctl))
            # lqr_nominal (the LQR on the nominal model) depends on neither the case nor mu
            nom = _case_controllers("no_disturbance", 1.0, preset, ["lqr_nominal"], act, u0)["lqr_nominal"]
            todo.append(_Run("*", ref_name, rate, 1.0, "lqr_nominal", *nom))
            for name in CONTROLLERS:  # one batch per controller: its cpu_s is its own
                group = [r for r in todo if r.name == name]
                if not group:
                    continue
                res = _simulate(group, ref, act, rate)
                for r, i in zip(group, range(len(group))):
                    run = res.runs[i]
                    ff = feas[("nominal", ref_name, 1.0)] if r.name == "lqr_nominal" else feas[(r.case, ref_name, r.mu)]
                    doc_runs[(r.case, ref_name, rate, r.mu, r.name)] = _run_doc(run, res.metrics[i], res.diverged[i], act, ff)
                    if r.name == "lqr_nominal" or np.isclose(r.mu, MAIN_MULTIPLIER) or np.isclose(r.mu, keep_mu[ref_name]):
                        kept[(r.case, ref_name, rate, r.mu, r.name)] = run

    pareto = _tuning_grid(refs["feasible"], keep_mu["feasible"], preset, act, doc_runs) if tuning else []
    doc = _document(experiment, refs, act, preset, mus, feas, doc_runs)
    doc["pareto"] = _finite(pareto)
    doc["targets"] = deploy_targets(doc, elapsed_s=time.perf_counter() - start)
    # the nominal plant's runs serve every case: index them under each case for the figures
    for (case, ref_name, rate, mu, name), run in list(kept.items()):
        if case == "*":
            for c in CASES:
                kept[(c, ref_name, rate, mu, name)] = run
    return DeployResult(experiment, refs, act, doc, kept, pareto)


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
              mus: list[float], feas: dict, runs: dict) -> dict[str, Any]:
    """The ``metrics.json`` document (``cases``, ``sweep``, ``feasibility``) from the run records."""
    spans = {name: np.ptp(ref.x_ref, axis=0) for name, ref in refs.items()}

    def record(case: str, ref: str, rate: str, mu: float, name: str) -> dict[str, Any] | None:
        key = ("*", ref, rate, 1.0, name) if name == "lqr_nominal" else (case, ref, rate, mu, name)
        rec = runs.get(key)
        if rec is None:
            return None
        base = runs.get((case, ref, rate, mu, "lqr_perturbed"))
        return {**rec, "nmae": _nmae(rec["mae"], None if base is None else base["mae"], spans[ref])}

    cases: dict[str, Any] = {}
    sweep = []
    for case in CASES:
        cases[case] = {}
        for ref in REFERENCES:
            cases[case][ref] = {}
            for rate in RATES:
                ctrls = {n: r for n in CONTROLLERS if (r := record(case, ref, rate, MAIN_MULTIPLIER, n)) is not None}
                cases[case][ref][rate] = {"feasible_fraction": feas[(case, ref, MAIN_MULTIPLIER)], "controllers": ctrls}
                for mu in mus:
                    for n in CONTROLLERS:
                        r = record(case, ref, rate, mu, n)
                        if r is None:
                            continue
                        sweep.append({"case": case, "reference": ref, "rate": rate, "multiplier": mu, "controller": n,
                                      "nmae": r["nmae"], "mae": r["mae"], "cpu_s": r["cpu_s"],
                                      "travel": {k: v["travel"] for k, v in r["inputs"].items()},
                                      "feasible_fraction": r["feasible_fraction"], "diverged": r["diverged"]})
    return _finite({
        "data": {"source": experiment.label(), "synthetic": bool(experiment.synthetic),
                 "n_samples": int(refs["paper"].n_samples), "dt": float(np.median(np.diff(refs["paper"].t)))},
        "actuators": act.to_dict(),
        "preset": {"name": preset.name, **preset.to_dict()},
        "protected": _settings_doc(protected_settings()),
        "mpc": {"horizon": MPC_HORIZON, "sample_time_s": 1.0, "rates": ["1s"],
                "multipliers": sorted({r["multiplier"] for r in sweep if r["controller"] in MPC_CONTROLLERS})},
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


def _settings_doc(s: MRACSettings) -> dict[str, Any]:
    return {"gamma": s.gamma, "q_lyap": s.q_lyap, "sigma": s.sigma, "explicit_d": s.explicit_d,
            "use_basis": s.use_basis, "initial": s.initial, "leak_to": s.leak_to, "augmented_error": s.augmented_error,
            "gamma_d": s.gamma_d, "projection": s.projection, "projection_eps": s.projection_eps,
            "e_modification": s.e_modification, "dead_zone": s.dead_zone, "crm": s.crm,
            "supervisor_max_error": list(PROTECTED_SUPERVISOR.max_error)}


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
    if elapsed_s is not None:
        out["runtime"] = {"rule": f"the whole deploy command <= {limit_s:g} s", "seconds": float(elapsed_s),
                          "limit_s": limit_s, "met": bool(elapsed_s <= limit_s),
                          "note": "measured up to writing the outputs (the figures and report come after)"}
    return _finite(out)

