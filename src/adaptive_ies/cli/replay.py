"""``adaptive-ies replay``: the online controller against the simulated perturbed GHX, sample by sample.

Optionally injects measurement faults (missing, non-finite, stale, out of range) at a seeded rate,
and reports tracking metrics, per-input actuator metrics (against the GHX defaults), the faults the
controller saw by kind, and the latency of each ``step`` call (median and p99, in microseconds).
The replay stops where the simulated plant leaves the state envelope (the reference's range widened
by five of its spans): replay.json then says ``diverged`` (with ``divergence_time`` and ``cause``)
and the exit status is 3.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import DataError, ValidationError
from ..io import atomic_write, write_json
from ..control.mrac import mrac_controller
from ..models.actuators import Actuators, actuator_step, ghx_actuators
from ..models.data import load_teds_csv, synthetic_experiment
from ..models.linear import LinearModel
from ..online.controller import ENGINES, FAULT_KINDS, FaultSettings, OnlineController
from ..online.sampled import PlantStepper
from ..simulation.metrics import compute_metrics
from ..simulation.run_report import (
    DIVERGED_EXIT_STATUS,
    ENVELOPE_SPANS,
    actuator_block,
    diverged_line,
    first_exit,
    json_safe,
    run_status,
    state_envelope,
)
from ..studies.deploy import PROTECTED_SUPERVISOR, protected_settings
from ..studies.study import CASES, StudyPreset, ghx_case, load_preset
from ..validation import unique_names
from .args import input_file, integer, output_dir, real, refuse_given, seed

__all__ = ["register", "replay", "run"]


def register(subparsers: Any) -> None:
    """Add the ``replay`` sub-command."""
    p = subparsers.add_parser("replay", help="drive the online controller against the simulated perturbed GHX",
                              description=__doc__)
    p.add_argument("--data", type=input_file(suffixes=(".csv",)), help="TEDS-format CSV (default: the embedded synthetic experiment)")
    p.add_argument("--fault-rate", type=real(0.0, 1.0), default=0.0, help="probability of a measurement fault per sample (0..1)")
    p.add_argument("--seed", type=seed(), default=None, help="seed of the fault injection (default 0)")
    p.add_argument("--case", choices=CASES, default="no_disturbance")
    p.add_argument("--controller", choices=("mrac", "mrac_explicit_d", "lqr_perturbed", "mrac_protected"),
                   default="mrac", help="mrac_protected: the deploy study's constraint-aware law with its supervisor")
    p.add_argument("--actuators", choices=("none", "ghx"), default="none",
                   help="ghx: the plant receives the input through the GHX actuators (ghx_actuators(): limits, rate "
                        "limits) and the controller is told the applied input")
    p.add_argument("--multiplier", type=real(0.0, 100.0, strict_min=True), default=1.5, help="perturbation multiplier mu")
    p.add_argument("--fallback", choices=("hold", "nominal"), default="hold", help="input during a fault")
    p.add_argument("--samples", type=integer(5, 10_000_000), default=None, help="use only the first N samples")
    p.add_argument("--substeps", type=integer(1, 10_000), default=100,
                   help="controller calls per data sample (default 100: a 100 Hz loop on 1 s data; the tuned "
                        "adaptive loop needs about 100 Hz, see docs/online.md)")
    p.add_argument("--rate-limit", type=real(0.0, strict_min=True), default=1.0,
                   help="largest input change per second while faulted and when blending back (default 1.0)")
    p.add_argument("--engine", choices=ENGINES + ("python",), default="auto",
                   help="online step engine (the step is compiled by numba; python is the former name)")
    p.add_argument("--model", metavar="JSON", type=input_file(suffixes=(".json",)),
                   help="nominal model file (as `identify` writes); a model with E takes its measured exogenous "
                        "inputs from the data's columns of the model's exogenous names (default: the GHX model)")
    p.add_argument("--out", type=output_dir(), help="folder to write replay.json and trajectory.csv into")
    p.set_defaults(func=run)


def replay(experiment: Any, *, fault_rate: float = 0.0, seed: int = 0, case: str = "no_disturbance",
           controller: str = "mrac", multiplier: float = 1.5, fallback: str = "hold",
           preset: StudyPreset | None = None, substeps: int = 100, rate_limit: float = 1.0,
           engine: str = "auto", nominal: LinearModel | None = None, actuators: str = "none") -> dict[str, Any]:
    """Replay ``experiment``'s reference against the simulated perturbed GHX with the online controller.

    The controller runs ``substeps`` times per data sample (references and measured exogenous inputs
    interpolated linearly in between, as the simulator does); metrics are taken at the data samples,
    latency over every call.

    Divergence (:data:`~adaptive_ies.simulation.run_report.ENVELOPE_SPANS`): the run diverged when
    the simulated plant's state becomes non-finite or leaves the state envelope, the reference's
    range widened by five of its spans on each side (a span counted as at least 10 % of
    ``1 + max |x_ref|``). The controller's plausibility bounds are that
    same envelope, so from there on every measurement is an ``out_of_range`` fault and the loop is
    open. The replay stops there; the metrics cover the data samples up to it.

    Parameters
    ----------
    actuators : {"none", "ghx"}
        ``"ghx"``: the plant holds the input after the GHX actuator model (``ghx_actuators()``, one
        :func:`~adaptive_ies.models.actuators.actuator_step` per call) and the controller is told
        that applied input.
    nominal : LinearModel, optional
        The designer's model (the GHX SINDyC model if omitted). A model with measured exogenous
        inputs (``E``, e.g. from ``identify --exogenous``) takes them from ``experiment.w``, whose
        columns must be the model's ``exogenous`` names in that order.

    Returns
    -------
    dict
        ``diverged``, ``divergence_time``, ``cause``, ``supervised``; ``metrics`` (MAE, ITAE per
        state, control effort), ``actuators`` (per-input metrics against the GHX defaults
        ``ghx_actuators()``), ``faults`` injected and seen by kind, ``latency_us`` (median, p99,
        max of ``step``), and what was run; ``trajectory`` holds the arrays ``t``, ``x``,
        ``x_ref``, ``u`` at the data samples run (not JSON: :func:`run` writes them as CSV).
    """
    if not (0.0 <= fault_rate <= 1.0):
        raise ValidationError(f"--fault-rate: must be between 0 and 1, got {fault_rate}")
    if not (np.isfinite(rate_limit) and rate_limit > 0):
        raise ValidationError(f"--rate-limit: must be a positive number, got {rate_limit}")
    if not (isinstance(substeps, int) and 1 <= substeps <= 1000):
        raise ValidationError(f"--substeps: must be an integer from 1 to 1000, got {substeps}")
    preset = preset or load_preset("tuned")
    ref = experiment.reference(window=min(501, _odd_below(experiment.n_samples)))
    if actuators not in ("none", "ghx"):
        raise ValidationError(f"--actuators: expected none or ghx, got {actuators!r}")
    act_name, protected = actuators, controller == "mrac_protected"
    study = ghx_case(case, multiplier, preset, controllers=("lqr_perturbed",) if protected else (controller,),
                     nominal=nominal)
    if protected:
        plant = study.plants["lqr_perturbed"]
        design = mrac_controller(plant, protected_settings(), tracker=study.tracker, name="mrac_protected")
    else:
        plant, design = study.plants[controller], study.controllers[controller]
    kw = plant.n_exogenous
    if kw and (ref.w is None or ref.w.shape[1] != kw):
        raise ValidationError(f"the model has {kw} measured exogenous inputs ({', '.join(plant.model.exogenous)}); "
                              "the data must have those columns")
    # plausibility bounds of the controller = the divergence envelope (see the docstring)
    lower, upper = state_envelope(ref.x_ref)
    span = (upper - lower) / (1 + 2 * ENVELOPE_SPANS)  # the reference's span (with the envelope's floor)
    settings = FaultSettings(lower=lower.tolist(), upper=upper.tolist(), fallback=fallback,
                             rate_limit=(rate_limit, rate_limit))
    ctl = OnlineController(design, settings, engine=engine, supervisor=PROTECTED_SUPERVISOR if protected else None)
    act = ghx_actuators() if actuators == "ghx" else None
    if act is not None:
        act_arrays = act.kernel_arrays()
    u_app = None
    stepper = PlantStepper([plant])
    rng = np.random.default_rng(seed)
    t, N = ref.t, ref.n_samples
    # the controller's time grid: substeps calls per data interval, references linear in between
    tc = np.concatenate([np.linspace(t[k], t[k + 1], substeps, endpoint=False) for k in range(N - 1)] + [t[-1:]])

    def on_grid(v: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(tc, t, v[:, j]) for j in range(v.shape[1])])

    xr_c, ur_c = on_grid(ref.x_ref), on_grid(ref.u_ref)
    w_c = on_grid(ref.w) if kw else None
    Nc = tc.size
    x = ref.x_ref[0][None, :].copy()
    n, m = ref.x_ref.shape[1], ref.u_ref.shape[1]
    X, U = np.empty((N, n)), np.empty((N, m))
    lat = np.empty(Nc)
    injected = {k: 0 for k in FAULT_KINDS}
    t_meas, x_last = float(tc[0]), x[0].copy()
    clock = time.perf_counter_ns
    diverged, t_div, cause, kept, calls = False, float("nan"), "", 0, Nc
    for k in range(Nc):
        xm, tm = x[0], float(tc[k])
        if fault_rate and rng.random() < fault_rate:
            kind = FAULT_KINDS[int(rng.integers(len(FAULT_KINDS)))]
            injected[kind] += 1
            if kind == "missing":
                xm = None
            elif kind == "nonfinite":
                xm = np.array([np.nan, *xm[1:]])
            elif kind == "stale":
                xm, tm = x_last, t_meas
            else:
                xm = xm + 20.0 * span
        else:
            t_meas, x_last = tm, x[0].copy()
        wk = w_c[k] if kw else None
        c0 = clock()
        u = ctl.step(float(tc[k]), xm, xr_c[k], ur_c[k], t_meas=tm, w=wk, u_applied=u_app)
        lat[k] = (clock() - c0) / 1000.0
        if act is not None:  # the actuators between the command and the plant
            lo, hi, rate, tau = act_arrays
            if u_app is None:
                u_app = np.clip(u, lo, hi)
            else:
                actuator_step(u_app.copy(), u, lo, hi, rate, tau, float(tc[k] - tc[k - 1]), u_app)
            u = u_app.copy()
        if k % substeps == 0:
            X[k // substeps], U[k // substeps] = x[0], u
            kept = k // substeps + 1
        if k + 1 < Nc:
            with np.errstate(over="ignore", invalid="ignore"):  # a blow-up is caught just below
                x = stepper.advance(float(tc[k]), float(tc[k + 1]), x, u[None, :], wk, w_c[k + 1] if kw else None)
            out = first_exit(x[0], lower, upper)
            if out is not None:
                diverged, t_div, calls = True, float(tc[k + 1]), k + 1
                cause = (f"{out[1].replace(f'state {out[0]}', plant.model.state_names[out[0]])} "
                         f"({ENVELOPE_SPANS:g} spans of its reference beyond the reference's range): every "
                         "measurement from there on is out of range for the controller, so the loop is open")
                break
    met = compute_metrics(t[:kept], X[:kept], ref.x_ref[:kept], U[:kept])
    actuators = ghx_actuators() if m == 2 else Actuators.unlimited(m)
    supervisor = getattr(ctl, "supervisor", None)  # the online supervisor's record, once the controller has one
    extra = {} if supervisor is None else {"supervisor": supervisor.to_dict() if hasattr(supervisor, "to_dict")
                                           else supervisor}
    lat = lat[:calls]
    return {
        **run_status(diverged, t_div, cause, extra),
        "data": experiment.label(),
        "synthetic": bool(experiment.synthetic),
        "case": case, "controller": controller, "multiplier": multiplier,
        "preset": {"name": preset.name, **preset.to_dict()},
        "samples": int(N), "samples_run": int(kept), "substeps": substeps, "fault_rate": fault_rate, "seed": seed,
        "fallback": fallback, "rate_limit": rate_limit, "engine": ctl.engine, "actuators_applied": act_name,
        "exogenous": list(plant.model.exogenous),
        "divergence_envelope": {"lower": lower.tolist(), "upper": upper.tolist(), "spans": ENVELOPE_SPANS},
        "metrics": {"mae": met.mae.tolist(), "itae": met.itae.tolist(), "ce_l1": met.ce_l1, "ce_l2": met.ce_l2},
        "actuators": (actuator_block(t[:kept], U[:kept], actuators, "ghx_actuators()" if m == 2 else "none",
                                     plant.model.input_names) if kept >= 2 else None),
        "state_names": list(plant.model.state_names),
        "input_names": list(plant.model.input_names),
        "faults_injected": injected,
        "faults_seen": ctl.faults,
        "latency_us": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max())},
        "trajectory": {"t": t[:kept], "x": X[:kept], "x_ref": ref.x_ref[:kept], "u": U[:kept]},
    }


def _odd_below(n: int) -> int:
    w = n - 1 if n % 2 == 0 else n
    return max(w, 3)


def _experiment(data: str | None, nominal: LinearModel | None, samples: int | None) -> Any:
    """The data, with the model's measured exogenous columns (if any), shortened to ``samples``."""
    exo = tuple(nominal.exogenous) if nominal is not None else ()
    if data:
        exp = load_teds_csv(data, exogenous=exo)
    else:
        exp = synthetic_experiment()
        missing = [c for c in exo if c not in exp.exogenous_names]
        if missing:
            raise ValidationError(f"--model: the synthetic experiment has no column {', '.join(missing)}; "
                                  f"it has {', '.join(exp.exogenous_names)}")
        exp = replace(exp, w=exp.w[:, [exp.exogenous_names.index(c) for c in exo]], exogenous_names=exo)
    if samples is not None:
        if samples < 5:
            raise ValidationError(f"--samples: need at least 5, got {samples}")
        exp = replace(exp, t=exp.t[:samples], x=exp.x[:samples], u=exp.u[:samples], w=exp.w[:samples])
    if exp.n_samples < 5:
        raise ValidationError(f"replay needs at least 5 samples, the data has {exp.n_samples}")
    big = max(float(np.max(np.abs(exp.x))), float(np.max(np.abs(exp.u))))
    if big > 1e9:
        raise DataError(f"the data holds implausibly large values (|value| up to {big:.3g}); check the file's units and cells")
    return exp


def _write_trajectory(path: Path, rep: dict[str, Any]) -> None:
    """``trajectory.csv``: time, states, their references and inputs at the data samples run."""
    tr = rep["trajectory"]
    names = ["t", *rep["state_names"], *(f"{s}_ref" for s in rep["state_names"]), *rep["input_names"]]
    unique_names("trajectory.csv's columns", names)
    data = np.column_stack([tr["t"], tr["x"], tr["x_ref"], tr["u"]])
    atomic_write(path, lambda tmp: np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="",
                                              fmt="%.10g"))


def run(args: argparse.Namespace) -> int:
    """Run the replay and print its report; exit status 3 when the loop diverged."""
    if args.fault_rate == 0.0:
        refuse_given(args, ("seed",), "--seed seeds the fault injection, and --fault-rate is 0")
    args.seed = 0 if args.seed is None else args.seed
    nominal = LinearModel.from_json(args.model) if args.model else None
    exp = _experiment(args.data, nominal, args.samples)
    rep = replay(exp, fault_rate=args.fault_rate, seed=args.seed, case=args.case, controller=args.controller,
                 multiplier=args.multiplier, fallback=args.fallback, substeps=args.substeps,
                 rate_limit=args.rate_limit, engine=args.engine, nominal=nominal, actuators=args.actuators)
    print(f"data: {rep['data']}")
    p = rep["preset"]
    print(f"preset: {p['name']} (gamma={p['gamma']:g}, q_lyap={p['q_lyap']:g}, Q={p['Q']:g}, R={p['R']:g}, sigma={p['sigma']:g})")
    exo = f"; measured exogenous inputs {', '.join(rep['exogenous'])}" if rep["exogenous"] else ""
    print(f"plant: perturbed GHX, mu={rep['multiplier']:g}, case {rep['case']}; controller {rep['controller']}; "
          f"{rep['samples']} samples, {rep['substeps']} controller calls per sample{exo}")
    upto = f" (up to the divergence, {rep['samples_run']} samples)" if rep["diverged"] else ""
    for j, name in enumerate(rep["state_names"]):
        print(f"  {name}: MAE {rep['metrics']['mae'][j]:.6g}  ITAE {rep['metrics']['itae'][j]:.6g}{upto}")
    print(f"  control effort (L1): {rep['metrics']['ce_l1']:.6g}")
    seen = ", ".join(f"{k} {v}" for k, v in rep["faults_seen"].items())
    print(f"faults seen: {seen} (fault rate {rep['fault_rate']:g}, seed {rep['seed']}, fallback {rep['fallback']})")
    lat = rep["latency_us"]
    print(f"step latency ({rep['engine']} engine): median {lat['median']:.1f} us, p99 {lat['p99']:.1f} us")
    if rep["supervised"]:
        print("the online supervisor took over (see 'supervisor' in replay.json)")
    if args.out:
        out = Path(args.out)
        doc = json_safe({k: v for k, v in rep.items() if k != "trajectory"})
        path = write_json(out / "replay.json", doc)
        _write_trajectory(out / "trajectory.csv", rep)
        print(f"wrote {path} and {out / 'trajectory.csv'}")
    if rep["diverged"]:
        hint = ("raise --substeps (the tuned preset needs about a 100 Hz loop) or lower the adaptation gain"
                if rep["controller"] != "lqr_perturbed" else "a smaller --multiplier")
        print(diverged_line("replay", rep, hint), file=sys.stderr)
        return DIVERGED_EXIT_STATUS
    return 0
