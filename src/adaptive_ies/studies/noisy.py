"""The deployment study's ``noisy`` case and the long run of the adaptive laws (issue 22, item 4).

* ``noisy``: the ``no_disturbance`` plant on the ``feasible`` reference at ``1s`` with the
  actuators, every controller of :data:`~.deploy.CONTROLLERS` measuring the plant state through
  measurement noise with the spectrum measured on the experiment (:mod:`adaptive_ies.models.noise`).
  The plant is noise-free and every metric is of the true state. Its ``optimal`` is the
  ``no_disturbance`` bound: the clairvoyant optimum knows the plant and the reference, so no
  measurement reaches it and noise cannot change it.
* The long run (:func:`long_run`): the ``feasible`` reference repeated :data:`LONG_REPEATS` times
  (ten times the experiment), the adaptive laws of :data:`~.deploy.ADAPTIVE_LAWS` in the noisy
  case at :data:`LONG_MULTIPLIERS`. Boundedness is measured at equal phases of the periodic
  reference: the parameter drift ``||Theta(T) - Theta(T/2)||`` (both at the end of a period) and
  the MAE of the last period against the first, each over the phases after :data:`LONG_TRANSIENT_S`.

The noisy case and the long run are separate from :data:`~.deploy.CASES`, whose every entry runs
on both references, at both rates and at every mu of the sweep: ``adaptive-ies deploy`` adds them
to :func:`~.deploy.run_deploy`'s document with :func:`add_noisy_case`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..control.optimal import weighted_mae
from ..exceptions import ValidationError
from ..models.actuators import Actuators
from ..models.data import Experiment, ReferenceTrajectory
from ..models.noise import NoiseModel, estimate_noise_details
from ..online.sampled import simulate_sampled
from ..simulation.results import SimulationResult
from .study import StudyPreset

__all__ = [
    "KALMAN_PROCESS_SHARE",
    "KALMAN_SUFFIX",
    "LONG_MULTIPLIERS",
    "LONG_REPEATS",
    "LONG_TRANSIENT_S",
    "NOISE_SEED",
    "NOISY",
    "NOISY_MULTIPLIERS",
    "NOISY_SWEEP",
    "add_noisy_case",
    "boundedness",
    "law_parameters",
    "long_run",
    "noisy_case",
    "repeated_reference",
]

#: The case's name in ``metrics.json``.
NOISY = "noisy"
#: The seed of the noise draws (one draw shared by every controller at a mu: common random numbers,
#: so their differences are the controllers', not the draws').
NOISE_SEED = 22
#: The mu of the noisy case in the default ``deploy`` run (the main point; the runtime target).
NOISY_MULTIPLIERS = (1.5,)
#: The name suffix of a row fed the Kalman estimate instead of the measurement (the one-step rows).
KALMAN_SUFFIX = "+kalman"
#: The Kalman filter's process noise per sample as a share of the measurement noise's std: the
#: nominal model is trusted over one sample about three times as much as a measurement.
KALMAN_PROCESS_SHARE = 0.3
#: The mu of the noisy case with ``deploy --long``.
NOISY_SWEEP = (1.0, 1.2, 1.5, 2.0)
#: The long run's length in periods of the reference (ten times the experiment).
LONG_REPEATS = 10
#: The long run's mu.
LONG_MULTIPLIERS = (1.2, 1.5, 2.0)
#: The start of each period left out of the long run's MAE [s]: the adaptive laws' transient (the
#: protected MRAC adapts over hundreds of seconds) and the reference's jump back to its start.
LONG_TRANSIENT_S = 600.0


def repeated_reference(reference: ReferenceTrajectory, repeats: int) -> ReferenceTrajectory:
    """``reference`` repeated ``repeats`` times end to end, on a uniform time axis.

    Period ``P = N dt``: sample ``j`` of repeat ``r`` is at ``t_0 + (r N + j) dt``; at the joint the
    reference jumps from its last sample back to its first.
    """
    repeats = int(repeats)
    if repeats < 1:
        raise ValidationError(f"repeated_reference: repeats must be >= 1, got {repeats}")
    dt = np.diff(reference.t)
    if not np.allclose(dt, dt[0], rtol=1e-9, atol=0.0):
        raise ValidationError("repeated_reference: the reference's samples must be uniform")
    n = reference.n_samples * repeats
    t = reference.t[0] + np.arange(n) * float(dt[0])
    w = None if reference.w is None else np.tile(reference.w, (repeats, 1))
    return ReferenceTrajectory(t, np.tile(reference.x_ref, (repeats, 1)), np.tile(reference.u_ref, (repeats, 1)), w)


def law_parameters(run: SimulationResult) -> np.ndarray:
    """What an adaptive law adapts, per sample, flattened: (N, p).

    MRAC laws: ``Theta`` (m x q). The piecewise L1 law: its estimate ``sigmahat`` and its low-pass
    filter's state (``extra["l1_sigma"]``, ``extra["l1_filter"]``): the estimate is set afresh every
    sample, the filter integrates it, and a winding-up command lives in the filter.
    """
    if "l1_sigma" in run.extra:
        return np.hstack([np.asarray(run.extra["l1_sigma"], float).reshape(run.t.size, -1),
                          np.asarray(run.extra["l1_filter"], float).reshape(run.t.size, -1)])
    return np.asarray(run.theta, float).reshape(run.t.size, -1)


def boundedness(t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, theta: np.ndarray, period_samples: int,
                span: Any, transient_s: float = LONG_TRANSIENT_S) -> dict[str, Any]:
    """Drift and tracking of a run on a reference of period ``period_samples`` repeated ``R`` times.

    * ``drift``: ``||Theta(T) - Theta(T/2)||`` with ``Theta(T)`` at the last sample and ``Theta(T/2)``
      at the last sample of period ``R / 2`` (the same phase of the reference; ``R`` even);
    * ``drift_per_period``: ``||Theta(end of period r) - Theta(end of period 1)||``, r = 1..R: a law
      that drifts grows along it, a bounded one levels off;
    * ``mae_first`` and ``mae_last`` (per state) and their ``wmae``: over the samples of the first and
      of the last period whose phase is at least ``transient_s`` after the period's start;
      ``wmae_per_period`` the same for every period, and ``wmae_ratio_last_second`` the last
      period's against the second's: the first period starts on the reference, every later one
      where the plant was when the reference jumped back, so the second is the first like the last.

    Parameters
    ----------
    t : ndarray (R P,)
        Sample times [s].
    x, x_ref : ndarray (R P, n)
        The true state and the reference.
    theta : ndarray (R P, p)
        The law's parameters (:func:`law_parameters`).
    period_samples : int
        ``P``.
    span : array_like (n,)
        The reference's range per state (``wmae``).
    transient_s : float
        Left out at the start of each period [s].
    """
    P = int(period_samples)
    N = t.size
    if P < 2 or N % P or (N // P) % 2:
        raise ValidationError(f"boundedness: the run ({N} samples) must be an even number of periods of {P} samples")
    R = N // P
    dt = float(t[1] - t[0])
    skip = int(np.ceil(transient_s / dt))
    if skip >= P:
        raise ValidationError(f"boundedness: transient_s = {transient_s} s leaves nothing of a {P * dt:g} s period")
    theta = np.asarray(theta, float).reshape(N, -1)
    ends = theta[P - 1::P]
    err = np.abs(np.asarray(x, float) - np.asarray(x_ref, float)).reshape(R, P, -1)[:, skip:].mean(axis=1)
    w = [float(weighted_mae(e, span)) for e in err]
    return {"drift": float(np.linalg.norm(theta[-1] - theta[N // 2 - 1])),
            "theta_norm_half": float(np.linalg.norm(theta[N // 2 - 1])),
            "drift_per_period": np.linalg.norm(ends - ends[0], axis=1).tolist(),
            "mae_first": err[0].tolist(), "mae_last": err[-1].tolist(), "wmae_first": w[0], "wmae_last": w[-1],
            "wmae_ratio_last_first": w[-1] / w[0] if w[0] > 0 else None, "wmae_per_period": w,
            "wmae_ratio_last_second": w[-1] / w[1] if w[1] > 0 else None,
            "periods": int(R), "transient_s": float(transient_s)}


def add_noisy_case(result: Any, *, preset: StudyPreset, long: bool = False, optimal_cache: Any = True,
                   clock_start: float | None = None) -> dict[str, Any]:
    """Add the ``noisy`` block to a deployment study's ``metrics.json`` document, and return it.

    ``result`` is :func:`~.deploy.run_deploy`'s :class:`~.deploy.DeployResult`: the block compares
    with its ``no_disturbance`` rows (``wmae_clean``) and bounds (``optimal``, computed here, cached,
    for a mu off its sweep). The default has :data:`NOISY_MULTIPLIERS`; ``long`` has
    :data:`NOISY_SWEEP` and :func:`long_run`. With ``clock_start`` (``time.perf_counter()`` when the
    command started) the study's runtime target is measured again, the noisy case included.
    """
    import time

    from ..control.feasibility import feasibility
    from .deploy import deploy_targets
    from .reproduce import _finite
    from .optimal import optimal_bound
    from .study import ghx_case

    doc, ref, act = result.metrics, result.references["feasible"], result.actuators
    mus = NOISY_SWEEP if long else NOISY_MULTIPLIERS
    rows = [r for r in doc["sweep"] if (r["case"], r["reference"], r["rate"]) == ("no_disturbance", "feasible", "1s")]
    clean = {(1.0 if r["controller"] == "lqr_nominal" else r["multiplier"], r["controller"]): r["wmae"] for r in rows}
    points = {p["multiplier"]: p["wmae"] for p in doc["optimal"]["points"]
              if (p["case"], p["reference"]) == ("no_disturbance", "feasible")}
    bound, feas = {}, {}
    for mu in mus:
        plant = ghx_case("no_disturbance", mu, controllers=("lqr_perturbed",)).plants["lqr_perturbed"]
        # a mu off the study's sweep: the bound is one more (cached) linear programme
        bound[mu] = float(points[mu]) if mu in points else float(optimal_bound(plant, ref, act, cache=optimal_cache)[0]["wmae"])
        feas[mu] = feasibility(plant, ref, act).feasible_fraction
    feas["nominal"] = feasibility(ghx_case().nominal, ref, act).feasible_fraction
    doc["noisy"] = _finite(noisy_case(result.experiment, ref, preset=preset, actuators=act, multipliers=mus,
                                      optimal=bound, clean=clean, feasible=feas, long=long))
    if clock_start is not None:
        doc["targets"] = deploy_targets(doc, elapsed_s=time.perf_counter() - clock_start)
    return doc["noisy"]


def _noise_doc(model: NoiseModel, details: dict[str, Any], synthetic: bool) -> dict[str, Any]:
    return {**model.to_dict(), "seed": NOISE_SEED, "synthetic_data": bool(synthetic),
            "lag1_autocorrelation": details["lag1_autocorrelation"], "cross_correlation": details["cross_correlation"],
            "bic": [f["bic"] for f in details["fits"]], "fit": [f["method"] for f in details["fits"]],
            "residual": f"x - savgol(x, {details['window']}, {details['polyorder']})",
            "independent_states": True}


def _batches(runs: list[tuple[str, Any, Any]]) -> list[list[tuple[str, Any, Any]]]:
    """One batch per controller (its ``cpu_s`` is its own)."""
    names = list(dict.fromkeys(r[0] for r in runs))
    return [[r for r in runs if r[0] == n] for n in names]


def noisy_case(experiment: Experiment, reference: ReferenceTrajectory, *, preset: StudyPreset, actuators: Actuators,
               multipliers: Sequence[float], optimal: dict[float, float], clean: dict[tuple[float, str], float],
               feasible: dict[Any, float], long: bool = False) -> dict[str, Any]:
    """The ``noisy`` block of ``metrics.json``: the noise model, a row per controller and mu, the long run.

    Parameters
    ----------
    experiment : Experiment
        Where the noise is measured (:func:`~adaptive_ies.models.noise.estimate_noise_details`).
    reference : ReferenceTrajectory
        The ``feasible`` reference.
    preset, actuators
        The study's.
    multipliers : sequence of float
        The mu of the rows.
    optimal : dict
        ``mu -> wmae`` of the ``no_disturbance`` bound (the ``noisy`` case's: see the module).
    clean : dict
        ``(mu, controller) -> wmae`` of the same controller without noise (``no_disturbance``).
    feasible : dict
        ``mu -> feasible_fraction`` of the ``no_disturbance`` plant on the reference, and under
        ``"nominal"`` the nominal plant's (``lqr_nominal``'s).
    long : bool
        Run :func:`long_run` too.
    """
    import time

    from .deploy import (CONTROLLERS, ONE_STEP_ROWS, OPTIMAL_ZERO, _case_controllers, _one_step_controllers, _run_doc,
                         one_step_move_scale)

    wall, cpu = time.perf_counter(), time.process_time()
    model, details = estimate_noise_details(experiment, state_names=("m_dot_bypass", "Q_ghx"))
    span = np.ptp(reference.x_ref, axis=0)
    noise = model.sample(reference.n_samples, np.random.default_rng(NOISE_SEED))
    u0 = actuators.clip(reference.u_ref[0])
    todo = []
    for mu in multipliers:
        names = [n for n in CONTROLLERS if n != "lqr_nominal"]
        for name, (plant, ctl) in _case_controllers("no_disturbance", mu, preset, names, actuators, u0, span).items():
            todo.append((name, mu, plant, ctl))
        # the one-step-ahead rows too, on the measurement (a deadbeat law maps its noise to the input)
        # and on a Kalman estimate of the nominal model (KALMAN_SUFFIX)
        for name, (plant, make) in _one_step_controllers("no_disturbance", mu, preset, actuators, u0, span,
                                                         one_step_move_scale(reference, actuators)).items():
            todo.append((name, mu, plant, make))
            todo.append((name + KALMAN_SUFFIX, mu, plant, _estimated(make, model, name + KALMAN_SUFFIX)))
    nom = _case_controllers("no_disturbance", 1.0, preset, ["lqr_nominal"], actuators, u0)["lqr_nominal"]
    todo.append(("lqr_nominal", 1.0, *nom))
    rows = []
    for group in _batches(todo):
        res = _run_noisy(group, reference, actuators, noise)
        for (name, mu, _, _), run, m, d in zip(group, res.runs, res.metrics, res.diverged):
            ff = feasible["nominal" if name == "lqr_nominal" else mu]
            rec = _run_doc(run, m, d, actuators, ff)
            w = weighted_mae(rec["mae"], span)
            o = optimal.get(mu)
            cmd = run.extra.get("u_cmd")
            rows.append({"case": NOISY, "reference": "feasible", "rate": "1s", "multiplier": mu, "controller": name,
                         **{k: rec[k] for k in ("mae", "u_min", "u_max", "diverged", "cpu_s", "feasible_fraction")},
                         "travel": {k: v["travel"] for k, v in rec["inputs"].items()}, "wmae": w,
                         "wmae_ratio": (None if (name == "lqr_nominal" or o is None or o <= OPTIMAL_ZERO) else w / o),
                         "wmae_clean": clean.get((mu, name)),
                         **({"u_cmd_min": cmd.min(axis=0).tolist(), "u_cmd_max": cmd.max(axis=0).tolist()}
                            if cmd is not None else {}),
                         **({"supervised": rec["supervised"]} if "supervised" in rec else {})})
    for mu in multipliers:
        if (o := optimal.get(mu)) is not None:
            rows.append({"case": NOISY, "reference": "feasible", "rate": "1s", "multiplier": mu, "controller": "optimal",
                         "wmae": o, "wmae_ratio": 1.0 if o > OPTIMAL_ZERO else None,
                         "note": "the no_disturbance bound: the clairvoyant optimum knows the plant, not measurements"})
    out: dict[str, Any] = {"case": "no_disturbance plant, measurement noise on the states the controllers see",
                           "reference": "feasible", "rate": "1s", "noise": _noise_doc(model, details, experiment.synthetic),
                           "noise_std_drawn": noise.std(axis=0).tolist(), "rows": rows, "long": None,
                           "wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu}
    if long:
        wall, cpu = time.perf_counter(), time.process_time()
        out["long"] = long_run(reference, model, preset=preset, actuators=actuators)
        out["long"].update(wall_s=time.perf_counter() - wall, cpu_s=time.process_time() - cpu)
    return out


def _estimated(make: Any, model: NoiseModel, name: str) -> Any:
    """A factory of ``make()`` fed the steady-state Kalman estimate of the nominal model
    (:class:`~adaptive_ies.online.estimated.Estimated`): measurement std the noise model's stationary
    std per state, process std :data:`KALMAN_PROCESS_SHARE` of it per sample."""
    from ..control.kalman import SteadyStateKalman
    from ..online.estimated import Estimated

    def build() -> Any:
        ctl = make()
        kf = SteadyStateKalman(ctl.model, float(ctl.Ts), KALMAN_PROCESS_SHARE * model.std, model.std)
        return Estimated(ctl, kf, name=name)
    return build


def _run_noisy(group: list[tuple[str, float, Any, Any]], reference: ReferenceTrajectory, actuators: Actuators,
               noise: np.ndarray | None, supervised: bool = True) -> Any:
    """One batch; the laws of :data:`~.deploy.SUPERVISED` under their supervisor when ``supervised``."""
    from ..control.mrac import Controller
    from .deploy import PROTECTED_SUPERVISOR, SUPERVISED

    ctrls = [c if isinstance(c, Controller) else c() for _, _, _, c in group]
    supervisor = PROTECTED_SUPERVISOR if supervised and all(g[0] in SUPERVISED for g in group) else None
    return simulate_sampled([g[2] for g in group], ctrls, reference, actuators=actuators, supervisor=supervisor,
                            measurement_noise=noise)


def long_run(reference: ReferenceTrajectory, noise_model: NoiseModel, *, preset: StudyPreset, actuators: Actuators,
             multipliers: Sequence[float] = LONG_MULTIPLIERS, repeats: int = LONG_REPEATS,
             transient_s: float = LONG_TRANSIENT_S, seed: int = NOISE_SEED,
             laws: Sequence[str] | None = None, control: bool = True) -> dict[str, Any]:
    """The adaptive laws over ``reference`` repeated ``repeats`` times, with measurement noise.

    The ``no_disturbance`` plant at each mu, 1 s with the actuators, the laws of
    :data:`~.deploy.ADAPTIVE_LAWS` and the adapting one-step rows of :data:`~.deploy.ONE_STEP_ROWS`
    (their least-squares ``Theta``), each also on the Kalman estimate (:data:`KALMAN_SUFFIX`, as the
    short case runs them), one noise draw of the whole length shared by the laws (seeded
    with ``seed + 1``: not the short case's draw repeated). The supervised laws run twice: under
    their supervisor as the study deploys them (``supervised`` true: once it trips it freezes the
    estimates, so their boundedness is the supervisor's) and without it (the adaptive law's own
    protections alone). Each row is :func:`boundedness` of one run, plus ``diverged``, ``cpu_s``, the
    supervisor's first event and, with ``control``, ``wmae_last_noise_free`` and
    ``drift_noise_free``: the same run without noise, which tells what the noise does from what the
    repetition does. On a reference shorter than four times ``transient_s`` (quick looks) the
    transient left out is a quarter of the period.
    """
    from .deploy import (ADAPTIVE_LAWS, ONE_STEP_ROWS, SUPERVISED, _case_controllers, _one_step_controllers,
                         one_step_move_scale)

    adapting = [n for n, adapts in ONE_STEP_ROWS.items() if adapts]
    laws = tuple(laws or (*ADAPTIVE_LAWS, *adapting, *(n + KALMAN_SUFFIX for n in adapting)))
    one_step = [n for n in laws if n.removesuffix(KALMAN_SUFFIX) in ONE_STEP_ROWS]
    others = [n for n in laws if n not in one_step]
    transient_s = min(float(transient_s), 0.25 * reference.n_samples * float(reference.t[1] - reference.t[0]))
    long_ref = repeated_reference(reference, repeats)
    span = np.ptp(reference.x_ref, axis=0)
    noise = noise_model.sample(long_ref.n_samples, np.random.default_rng(seed + 1))
    u0 = actuators.clip(reference.u_ref[0])
    period = reference.n_samples

    def measure(group: list, supervised: bool, nz: np.ndarray | None) -> list[dict[str, Any]]:
        res = _run_noisy(group, long_ref, actuators, nz, supervised)
        out = []
        for (name, mu, _, _), run, m, d in zip(group, res.runs, res.metrics, res.diverged):
            sup = run.extra.get("supervisor")
            events = sup["events"] if sup else []
            out.append({"controller": name, "multiplier": mu, "supervised": sup is not None,
                        "supervisor_first_event_s": float(events[0]["t"]) if events else None,
                        "diverged": bool(d), "cpu_s": float(m.cpu_s),
                        **boundedness(run.t, run.x, long_ref.x_ref, law_parameters(run), period, span, transient_s)})
        return out

    def todo() -> list[tuple[str, float, Any, Any]]:  # fresh controllers: they keep state
        out = []
        for mu in multipliers:
            if others:
                out += [(name, mu, plant, ctl) for name, (plant, ctl)
                        in _case_controllers("no_disturbance", mu, preset, others, actuators, u0, span).items()]
            if one_step:
                made = _one_step_controllers("no_disturbance", mu, preset, actuators, u0, span,
                                             one_step_move_scale(reference, actuators))
                for name in one_step:
                    base = name.removesuffix(KALMAN_SUFFIX)
                    plant, make = made[base]
                    out.append((name, mu, plant, make if name == base else _estimated(make, noise_model, name)))
        return out

    batches = [(lambda g: g[0] in SUPERVISED, True), (lambda g: g[0] in SUPERVISED, False),
               (lambda g: g[0] not in SUPERVISED, False)]
    rows = []
    for pick, supervised in batches:
        if not [g for g in todo() if pick(g)]:
            continue
        got = measure([g for g in todo() if pick(g)], supervised, noise)
        if control:
            for r, c in zip(got, measure([g for g in todo() if pick(g)], supervised, None)):
                r.update(wmae_first_noise_free=c["wmae_first"], wmae_last_noise_free=c["wmae_last"],
                         drift_noise_free=c["drift"])
        rows += got
    rows.sort(key=lambda r: (laws.index(r["controller"]), not r["supervised"], r["multiplier"]))
    return {"repeats": int(repeats), "period_s": float(period * (reference.t[1] - reference.t[0])),
            "samples": int(long_ref.n_samples), "transient_s": float(transient_s), "seed": int(seed + 1),
            "case": "no_disturbance plant, measurement noise", "rate": "1s", "rows": rows,
            "parameters": "MRAC: Theta; l1: sigmahat and the filter state; osa_*: the least-squares Theta"}
