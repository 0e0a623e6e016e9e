"""The one-step-ahead law's travel with the matched disturbance: why, the physical limit, a fix (issue 22).

Run from the repository root::

    python benchmarks/bench_deploy_rejection.py [--windows 0,20,30,45] [--leaks 0.9,0.95] [--budget 3]

On the real TEDS data (``feasible`` reference, 1 s, the matched-disturbance case at the multipliers
where the deploy study computes ``optimal``), it writes ``benchmarks/results/deploy_rejection.json``:

- **why**: each input's travel over ``lqr_nominal``'s for ``osa_adaptive`` (the deploy study's design),
  for ``optimal`` (the clairvoyant bound, which minimises ``wmae`` alone), and the travel of the
  matched term's pump channel itself along ``osa_adaptive``'s trajectory, ``0.1 |sin(Q)|``'s total
  variation (what cancelling it sample by sample costs);
- **the limit with a travel budget**: ``optimal`` with each input's travel at most ``--budget`` times
  ``lqr_nominal``'s (:func:`~adaptive_ies.studies.optimal.optimal_bound`'s ``travel``; cached like
  the bound, about 6 minutes per point cold), its ``wmae`` and its ratio to the unbudgeted bound;
- **the fix**: ``osa_adaptive`` with frequency-selective rejection
  (:attr:`~adaptive_ies.control.one_step.OneStepSettings.rejection_window` ``H`` and
  ``deviation_leak``) over the grid, its ``wmae`` (ratio to ``optimal``, or the absolute value under
  the 0.001 floor), travel ratios and command range, and whether it meets issue 22's tracking and
  travel targets there.

These are the study's own measures, not timings, so the load does not change them.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

import _results

DATA = _results.EXPERIMENT


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--windows", default="0,20,30,45", help="comma-separated rejection windows [samples] (0: none)")
    p.add_argument("--leaks", default="0.9,0.95", help="comma-separated deviation leaks")
    p.add_argument("--budget", type=float, default=3.0, help="the bound's travel budget over lqr_nominal's")
    p.add_argument("--mus", default=None, help="comma-separated multipliers (default: the study's matched optimal points)")
    _results.add_arguments(p)
    args = p.parse_args()
    if _results.experiment_missing(DATA):
        return 2
    from adaptive_ies.control.one_step import OneStepController
    from adaptive_ies.control.optimal import weighted_mae
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.models.data import load_teds_csv
    from adaptive_ies.online.sampled import simulate_sampled
    from adaptive_ies.simulation.actuator_metrics import travel
    from adaptive_ies.studies.deploy import (ADAPTIVE_TARGET_FLOOR, ADAPTIVE_TARGET_RATIO, ADAPTIVE_TRAVEL_RATIO,
                                             MATCHED_OPTIMAL_MUS, MPC_TARGET_FLOOR, THETA_LR, deploy_one_step)
    from adaptive_ies.studies.optimal import optimal_bound
    from adaptive_ies.studies.references import feasible_reference
    from adaptive_ies.studies.reproduce import study_reference
    from adaptive_ies.studies.study import ghx_case, load_preset

    mus = _results.floats(args.mus) if args.mus else list(MATCHED_OPTIMAL_MUS)
    grid = [(0, 0.0)] + [(int(h), lk) for h in _results.floats(args.windows) if int(h) > 0 for lk in _results.floats(args.leaks)]
    act = ghx_actuators()
    ref = feasible_reference(study_reference(load_teds_csv(DATA), None), ghx_case().nominal, act)
    span = np.ptp(ref.x_ref, axis=0)
    u0 = act.clip(ref.u_ref[0])
    nom = ghx_case("no_disturbance", 1.0, load_preset("tuned"), controllers=("lqr_nominal",))
    res = simulate_sampled([nom.plants["lqr_nominal"]], [nom.controllers["lqr_nominal"]], ref, actuators=act)
    nom_travel = travel(res.runs[0].u)

    def met(w: float, opt: float, tr: np.ndarray) -> dict[str, bool]:
        track = w <= ADAPTIVE_TARGET_RATIO * opt if opt > MPC_TARGET_FLOOR else w <= ADAPTIVE_TARGET_FLOOR
        return {"tracking": bool(track), "travel": bool(np.all(tr <= ADAPTIVE_TRAVEL_RATIO))}

    points = []
    for mu in mus:
        case = ghx_case("matched_disturbance", mu, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
        plant, nominal = case.plants["lqr_perturbed"], case.nominal
        rec, _, u_opt = optimal_bound(plant, ref, act, cache=True)
        opt = float(rec["wmae"])
        # the budget from lqr_nominal's travel rounded to 1e-8 [input units]: a stable cache key
        brec, _, u_b = optimal_bound(plant, ref, act, cache=True, travel=args.budget * np.round(nom_travel, 8))
        ctrls = [OneStepController(nominal, act, replace(deploy_one_step(True), rejection_window=h,
                                                         deviation_leak=lk if h else 0.9), span=span, u0=u0)
                 for h, lk in grid]
        out = simulate_sampled([plant] * len(ctrls), ctrls, ref, actuators=act)
        base = out.runs[0]
        rows = []
        for (h, lk), run, m, d in zip(grid, out.runs, out.metrics, out.diverged):
            w = weighted_mae(m.mae, span)
            tr = travel(run.u) / nom_travel
            rows.append({"rejection_window": h, "deviation_leak": lk if h else None, "wmae": w,
                         "wmae_ratio": w / opt if opt > MPC_TARGET_FLOOR else None, "travel_ratio": tr.tolist(),
                         "u_min": run.u.min(axis=0).tolist(), "u_max": run.u.max(axis=0).tolist(),
                         "diverged": bool(d), "met": met(w, opt, tr)})
            r = rows[-1]
            print(f"mu {mu:.1f} H {h:3d} leak {lk:.2f}: wmae {w:.4g} "
                  f"({'-' if r['wmae_ratio'] is None else format(r['wmae_ratio'], '.3g') + 'x'}) travel "
                  f"{tr[0]:.3g} / {tr[1]:.3g} {r['met']}", flush=True)
        points.append({
            "multiplier": mu, "optimal_wmae": opt,
            "why": {"osa_adaptive_travel_ratio": (travel(base.u) / nom_travel).tolist(),
                    "optimal_travel_ratio": (travel(u_opt) / nom_travel).tolist(),
                    "pump_channel_term_travel_ratio": float(np.abs(np.diff(THETA_LR * np.sin(base.x[:, 1]))).sum()
                                                            / nom_travel[1]),
                    "corr_pump_moves_with_term": float(np.corrcoef(np.diff(base.u[:, 1]),
                                                                   np.diff(-THETA_LR * np.sin(base.x[:, 1])))[0, 1])},
            "budgeted_optimal": {"budget_ratio": args.budget, "wmae": float(brec["wmae"]),
                                 "ratio_to_optimal": float(brec["wmae"]) / opt if opt > MPC_TARGET_FLOOR else None,
                                 "travel_ratio": (travel(u_b) / nom_travel).tolist(), "residual": brec.get("residual")},
            "rows": rows})
        b = points[-1]["budgeted_optimal"]
        print(f"mu {mu:.1f}: optimal {opt:.4g}, with travel <= {args.budget:g}x: {b['wmae']:.4g}; why "
              f"{points[-1]['why']}", flush=True)
    _results.write("deploy_rejection", {"points": points, "lqr_nominal_travel": nom_travel.tolist(),
                                        "grid": grid, "data": DATA.name}, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
