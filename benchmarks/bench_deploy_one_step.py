"""The one-step-ahead controller's move penalty: tracking against travel on the real TEDS data (issue 22).

Run from the repository root::

    python benchmarks/bench_deploy_one_step.py [--weights 1e-6,3e-4,1e-3,2e-3,4e-3] [--mus 1.0,1.1,1.2,1.5,2.0]

For each move-penalty weight (:attr:`~adaptive_ies.control.one_step.OneStepSettings.smoothing`, on
``|u_k - u_{k-1}| / range``) it runs ``osa_adaptive`` (the deploy study's design,
:func:`~adaptive_ies.studies.deploy.deploy_one_step`, with only the weight changed) on the
``feasible`` reference at 1 s, in both cases, at each mu, and prints and writes
(``benchmarks/results/deploy_one_step.json``) its ``wmae``, the ratio to ``optimal``'s (the cached
clairvoyant bound; where the study computes none the ratio is missing) and the travel of each input
over ``lqr_nominal``'s. These are the study's own measures: not a timing, so the load does not
change them.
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
    p.add_argument("--weights", default="1e-6,3e-4,1e-3,2e-3,4e-3", help="comma-separated move-penalty weights")
    p.add_argument("--mus", default="1.0,1.1,1.2,1.5,2.0", help="comma-separated multipliers")
    _results.add_arguments(p)
    args = p.parse_args()
    if _results.experiment_missing(DATA):
        return 2
    from adaptive_ies.control.one_step import OneStepController
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.models.data import load_teds_csv
    from adaptive_ies.online.sampled import simulate_sampled
    from adaptive_ies.control.optimal import weighted_mae
    from adaptive_ies.studies.deploy import CASES, THETA_LR, deploy_one_step
    from adaptive_ies.studies.optimal import optimal_bound
    from adaptive_ies.studies.references import feasible_reference
    from adaptive_ies.studies.reproduce import study_reference
    from adaptive_ies.simulation.actuator_metrics import actuator_metrics
    from adaptive_ies.studies.study import ghx_case, load_preset

    weights, mus = _results.floats(args.weights), _results.floats(args.mus)
    act = ghx_actuators()
    ref = feasible_reference(study_reference(load_teds_csv(DATA), None), ghx_case().nominal, act)
    span = np.ptp(ref.x_ref, axis=0)
    u0 = act.clip(ref.u_ref[0])

    def travel(run):
        return np.array([v["travel"] for v in actuator_metrics(run.t, run.u, act).to_dict().values()])

    nom = ghx_case("no_disturbance", 1.0, load_preset("tuned"), controllers=("lqr_nominal",))
    res = simulate_sampled([nom.plants["lqr_nominal"]], [nom.controllers["lqr_nominal"]], ref, actuators=act)
    nom_travel = travel(res.runs[0])
    rows = []
    for case in CASES:
        for mu in mus:
            c = ghx_case(case, mu, theta_lr=THETA_LR * np.eye(2), controllers=("lqr_perturbed",))
            plant = c.plants["lqr_perturbed"]
            opt = None
            if case == "no_disturbance" or any(np.isclose(mu, m) for m in (1.0, 1.1, 1.2, 1.5, 2.0)):
                opt = float(optimal_bound(plant, ref, act, cache=True)[0]["wmae"])
            ctrls = [OneStepController(c.nominal, act, replace(deploy_one_step(True), smoothing=wt), span=span, u0=u0)
                     for wt in weights]
            out = simulate_sampled([plant] * len(ctrls), ctrls, ref, actuators=act)
            for wt, run, m, d in zip(weights, out.runs, out.metrics, out.diverged):
                w = weighted_mae(m.mae, span)
                tr = travel(run) / nom_travel
                row = {"case": case, "multiplier": mu, "weight": wt, "wmae": w, "optimal_wmae": opt,
                       "wmae_ratio": None if not opt or opt <= 1e-6 else w / opt, "travel_ratio": tr.tolist(),
                       "diverged": bool(d)}
                rows.append(row)
                ratio = "-" if row["wmae_ratio"] is None else f"{row['wmae_ratio']:.3g}x"
                print(f"{case:20s} mu {mu:.1f} weight {wt:8.1e}: wmae {w:.4g} ({ratio}), travel "
                      f"{tr[0]:.3g} / {tr[1]:.3g}")
    _results.write("deploy_one_step", {"rows": rows, "weights": weights, "multipliers": mus,
                                       "lqr_nominal_travel": nom_travel.tolist(), "data": DATA.name}, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
