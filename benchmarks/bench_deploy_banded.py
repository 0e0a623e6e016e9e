"""The one-step-ahead law with a dead band: the trade of tracking for travel behind ``osa_banded`` (issue 22).

Run from the repository root::

    python benchmarks/bench_deploy_banded.py [--bands 0,5e-4,7e-4,1e-3] [--windows 60,90,120] [--case matched_disturbance]

On the real TEDS data (``feasible`` reference, 1 s, every multiplier where the deploy study computes
``optimal``), it writes ``benchmarks/results/deploy_banded.json``: for the deploy study's
``osa_centred`` and ``osa_banded`` and for ``osa_banded`` with its window (centred, half of it past)
and dead band varied over the grid, each with the tie-break priced per input's travel along the
reference (``move_scale``, as the study passes it) and with the ranges' scales, the ``wmae`` (ratio to
``optimal``'s, or the absolute value under the 0.001 floor), each input's travel over
``lqr_nominal``'s, and whether issue 22's tracking and travel targets are met, with the count of
points met per design.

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
    p.add_argument("--bands", default="0,5e-4,7e-4,1e-3", help="comma-separated dead bands [share of each span]")
    p.add_argument("--windows", default="90,120", help="comma-separated rejection windows [samples], centred")
    p.add_argument("--case", default="matched_disturbance", choices=("no_disturbance", "matched_disturbance"))
    p.add_argument("--mus", default=None, help="comma-separated multipliers (default: the study's optimal points)")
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
                                             MATCHED_OPTIMAL_MUS, MPC_TARGET_FLOOR, ONE_STEP_BANDED,
                                             ONE_STEP_CENTRED, THETA_LR, one_step_design, one_step_move_scale)
    from adaptive_ies.studies.optimal import optimal_bound
    from adaptive_ies.studies.references import feasible_reference
    from adaptive_ies.studies.reproduce import study_reference
    from adaptive_ies.studies.study import ghx_case, load_preset

    mus = _results.floats(args.mus) if args.mus else list(MATCHED_OPTIMAL_MUS)
    act = ghx_actuators()
    ref = feasible_reference(study_reference(load_teds_csv(DATA), None), ghx_case().nominal, act)
    span = np.ptp(ref.x_ref, axis=0)
    u0 = act.clip(ref.u_ref[0])
    scale = one_step_move_scale(ref, act)
    nom = ghx_case("no_disturbance", 1.0, load_preset("tuned"), controllers=("lqr_nominal",))
    res = simulate_sampled([nom.plants["lqr_nominal"]], [nom.controllers["lqr_nominal"]], ref, actuators=act)
    nom_travel = travel(res.runs[0].u)

    banded = one_step_design(ONE_STEP_BANDED)
    designs = {ONE_STEP_CENTRED: (one_step_design(ONE_STEP_CENTRED), True),
               ONE_STEP_BANDED: (banded, True), f"{ONE_STEP_BANDED} (range tie-break)": (banded, False)}
    for h in _results.floats(args.windows):
        for b in _results.floats(args.bands):
            s = replace(banded, rejection_window=int(h), rejection_lag=int(h) // 2, dead_band=b)
            designs.setdefault(f"H {int(h)} band {b:g}", (s, True))
    table: dict[str, list] = {k: [] for k in designs}
    for mu in mus:
        case = ghx_case(args.case, mu, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
        plant = case.plants["lqr_perturbed"]
        opt = float(optimal_bound(plant, ref, act, cache=True)[0]["wmae"])
        ctrls = [OneStepController(case.nominal, act, s, span=span, u0=u0, move_scale=scale if priced else None)
                 for s, priced in designs.values()]
        out = simulate_sampled([plant] * len(ctrls), ctrls, ref, actuators=act)
        for name, run, m, d in zip(designs, out.runs, out.metrics, out.diverged):
            w = weighted_mae(m.mae, span)
            tr = travel(run.u) / nom_travel
            track = w <= ADAPTIVE_TARGET_RATIO * opt if opt > MPC_TARGET_FLOOR else w <= ADAPTIVE_TARGET_FLOOR
            table[name].append({"multiplier": mu, "optimal_wmae": opt, "wmae": w,
                                "wmae_ratio": w / opt if opt > MPC_TARGET_FLOOR else None,
                                "travel_ratio": tr.tolist(), "diverged": bool(d),
                                "met": {"tracking": bool(track), "travel": bool(np.all(tr <= ADAPTIVE_TRAVEL_RATIO))}})
    summary = {}
    for name, rows in table.items():
        met = [r["multiplier"] for r in rows if all(r["met"].values()) and not r["diverged"]]
        summary[name] = met
        print(f"{name:34s} met at {len(met)}/{len(rows)}: " + " ".join(
            f"{r['multiplier']:g}:{'ok' if r['multiplier'] in met else 'X'}"
            f"({r['wmae']:.3g}|{'-' if r['wmae_ratio'] is None else format(r['wmae_ratio'], '.2f')}|"
            f"{r['travel_ratio'][0]:.2f}/{r['travel_ratio'][1]:.2f})" for r in rows), flush=True)
    _results.write("deploy_banded", {"case": args.case, "designs": {k: {"dead_band": s.dead_band,
                                                                         "rejection_window": s.rejection_window,
                                                                         "rejection_lag": s.rejection_lag,
                                                                         "deviation_leak": s.deviation_leak,
                                                                         "travel_priced_tie_break": priced}
                                                                     for k, (s, priced) in designs.items()},
                                     "rows": table, "met_at": summary, "move_scale": scale.tolist(),
                                     "lqr_nominal_travel": nom_travel.tolist(), "data": DATA.name}, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
