"""The one-step-ahead law's travel and tracking over the whole sweep, both cases (issue 22).

Run from the repository root::

    python benchmarks/bench_deploy_budget.py [--designs JSON] [--mus 1.0,1.1,...] [--cases a,b]

On the real TEDS data (``feasible`` reference, 1 s), for each case and multiplier, it runs the
one-step designs of ``--designs`` (a JSON object ``name -> changes`` to the adaptive design
:func:`~adaptive_ies.studies.deploy.deploy_one_step`; by default the deploy study's adaptive ``osa_*``
rows, each with the travel budget, and a grid of the centred rejection window's length and leak) and writes
``benchmarks/results/deploy_budget.json``: each design's ``wmae``, its ratio to ``optimal``'s (or the
absolute value under the 0.001 floor), each input's travel over ``lqr_nominal``'s, the command's
range, and issue 22's tracking, travel and command parts. ``optimal`` is read from the bound cache
only (``no bound`` where the deploy study has not computed it: nothing is solved here). Also the
travel of the nominal model's inverse of the reference, ``u_ff,k = Bd^+ (r_{k+1} - Ad r_k - c)``, over
``lqr_nominal``'s (what the travel budget's credit grows with).

These are the study's own measures, not timings, so the load does not change them.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np

import _results

DATA = _results.EXPERIMENT

DESIGNS = {
    "osa_adaptive": {},
    "osa_rejecting": {"rejection_window": 30, "deviation_leak": 0.95},
    "osa_centred": {"rejection_window": 60, "rejection_lag": 30, "deviation_leak": 0.97},
    # the travel budget (c = 3, bucket 0.05 of each range) on the three
    "osa_adaptive+budget": {"travel_budget": 3.0},
    "osa_rejecting+budget": {"rejection_window": 30, "deviation_leak": 0.95, "travel_budget": 3.0},
    "osa_centred+budget": {"rejection_window": 60, "rejection_lag": 30, "deviation_leak": 0.97, "travel_budget": 3.0},
    # the centred window's trade between tracking and travel
    **{f"centred_H{h}_leak{lk:g}": {"rejection_window": h, "rejection_lag": h // 2, "deviation_leak": lk}
       for h in (30, 40, 50, 90) for lk in (0.95, 0.97)},
    "centred_H60_leak0.95": {"rejection_window": 60, "rejection_lag": 30, "deviation_leak": 0.95},
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--designs", default=None, help="JSON object: name -> changes to the adaptive one-step design")
    p.add_argument("--mus", default=None, help="comma-separated multipliers (default: the study's sweep)")
    p.add_argument("--cases", default="no_disturbance,matched_disturbance", help="comma-separated cases")
    _results.add_arguments(p)
    args = p.parse_args()
    if _results.experiment_missing(DATA):
        return 2
    from adaptive_ies.control.discrete import zoh
    from adaptive_ies.control.one_step import OneStepController
    from adaptive_ies.control.optimal import weighted_mae
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.models.data import load_teds_csv
    from adaptive_ies.online.sampled import simulate_sampled
    from adaptive_ies.simulation.actuator_metrics import travel
    from adaptive_ies.studies.deploy import (ADAPTIVE_TARGET_FLOOR, ADAPTIVE_TARGET_RATIO, ADAPTIVE_TRAVEL_RATIO,
                                             COMMAND_MARGIN, MPC_TARGET_FLOOR, SWEEP_MULTIPLIERS, THETA_LR,
                                             deploy_one_step)
    from adaptive_ies.studies.optimal import MAX_ITERATIONS, _key, cache_folder
    from adaptive_ies.studies.references import feasible_reference
    from adaptive_ies.studies.reproduce import study_reference
    from adaptive_ies.studies.study import ghx_case, load_preset

    designs = json.loads(args.designs) if args.designs else DESIGNS
    mus = _results.floats(args.mus) if args.mus else list(SWEEP_MULTIPLIERS)
    cases = [c for c in args.cases.split(",") if c]
    act = ghx_actuators()
    nominal = ghx_case().nominal
    ref = feasible_reference(study_reference(load_teds_csv(DATA), None), nominal, act)
    span = np.ptp(ref.x_ref, axis=0)
    u0 = act.clip(ref.u_ref[0])
    lower, upper = np.asarray(act.lower, float), np.asarray(act.upper, float)
    pad = COMMAND_MARGIN * (upper - lower)
    nom = ghx_case("no_disturbance", 1.0, load_preset("tuned"), controllers=("lqr_nominal",))
    res = simulate_sampled([nom.plants["lqr_nominal"]], [nom.controllers["lqr_nominal"]], ref, actuators=act)
    nom_travel = travel(res.runs[0].u)
    z = zoh(nominal, 1.0)
    R = ref.x_ref
    u_ff = (np.linalg.pinv(z.Bd) @ (R[1:] - R[:-1] @ z.Ad.T - z.Gamma @ nominal.D).T).T
    ff_ratio = (travel(u_ff) / nom_travel).tolist()
    print(f"u_ff's travel over lqr_nominal's: {ff_ratio[0]:.3f} / {ff_ratio[1]:.3f}", flush=True)

    points = []
    for case in cases:
        for mu in mus:
            c = ghx_case(case, mu, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
            plant = c.plants["lqr_perturbed"]
            # the bound from the cache only (the key optimal_bound would use), never solved here
            path = cache_folder() / f"{_key(plant, ref, act, ref.x_ref[0], 'highs', MAX_ITERATIONS, None)}.npz"
            opt = None
            if path.is_file():
                with np.load(path, allow_pickle=False) as f:
                    opt = float(json.loads(str(f["record"]))["wmae"])
            names = list(designs)
            ctrls = [OneStepController(c.nominal, act, replace(deploy_one_step(True), **designs[k]), span=span, u0=u0)
                     for k in names]
            out = simulate_sampled([plant] * len(ctrls), ctrls, ref, actuators=act)
            rows = []
            for name, run, m, d in zip(names, out.runs, out.metrics, out.diverged):
                w = weighted_mae(m.mae, span)
                tr = travel(run.u) / nom_travel
                if opt is None:
                    track = None
                else:
                    track = bool(w <= ADAPTIVE_TARGET_RATIO * opt if opt > MPC_TARGET_FLOOR else w <= ADAPTIVE_TARGET_FLOOR)
                command = bool(np.all(run.u.min(axis=0) >= lower - pad) and np.all(run.u.max(axis=0) <= upper + pad))
                met = {"tracking": track, "not_diverged": not bool(d), "command_within_bound": command,
                       "travel": bool(np.all(tr <= ADAPTIVE_TRAVEL_RATIO))}
                rows.append({"design": name, "wmae": w,
                             "wmae_ratio": (w / opt if opt is not None and opt > MPC_TARGET_FLOOR else None),
                             "travel_ratio": tr.tolist(), "u_min": run.u.min(axis=0).tolist(),
                             "u_max": run.u.max(axis=0).tolist(), "met": met,
                             "all_met": all(v is True for v in met.values())})
                r = rows[-1]
                ratio = "no bound" if opt is None else ("-" if r["wmae_ratio"] is None else f"{r['wmae_ratio']:.3g}x")
                print(f"{case} mu {mu:.1f} {name}: wmae {w:.4g} ({ratio}) travel {tr[0]:.3g} / {tr[1]:.3g} "
                      f"{'MET' if r['all_met'] else [k for k, v in met.items() if v is not True]}", flush=True)
            points.append({"case": case, "multiplier": mu, "optimal_wmae": opt, "rows": rows})
    met = {name: sum(1 for pt in points for r in pt["rows"] if r["design"] == name and r["all_met"]) for name in designs}
    print("points met (of", len(points), "):", met, flush=True)
    _results.write("deploy_budget", {"designs": designs, "points": points, "points_met": met,
                                     "lqr_nominal_travel": nom_travel.tolist(),
                                     "u_ff_travel_ratio": ff_ratio, "data": DATA.name}, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
