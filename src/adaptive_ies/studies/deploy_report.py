"""``report.md`` of the deployment study: what is deployable, what is infeasible and why, in plain words.

Every number in the report is read from the ``metrics.json`` document, so the two always agree.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from .deploy import (ADAPTIVE_COMPUTE_SHARE, ADAPTIVE_TRAVEL_RATIO, compiled_per_step_s, compute_per_step_s,
                     mpc_solve_per_step_s)

__all__ = ["deploy_choice", "deploy_report", "write_deploy"]

#: The paper's numbers (spec section 4), without actuator limits, mu = 1.5: raw MAE of the LQR on the
#: nominal and on the perturbed plant [kg/s, kW], no disturbance and with theta_lr = I.
PAPER_MAE = {"lqr_nominal": (0.0484, 2.0617), "lqr_perturbed": (0.147, 8.885),
             "lqr_perturbed_matched": (0.1466, 12.455)}


def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return f"{v:.{digits}g}"
    return str(v)


def _pair(v: list[Any] | None, digits: int = 3) -> str:
    return "-" if v is None else " / ".join(_f(x, digits) for x in v)


def _settings_text(d: dict[str, Any]) -> str:
    """A settings mapping as ``key value`` pairs (nested tables in parentheses, lists as ``a / b``)."""
    def value(v: Any) -> str:
        if isinstance(v, dict):
            return f"({_settings_text(v)})"
        if isinstance(v, (list, tuple)):
            return _pair(list(v), 6)
        return "none" if v is None else _f(v, 6)
    return ", ".join(f"{k} {value(v)}" for k, v in d.items())


def _pct(v: float) -> str:
    return f"{100 * v:.1f} %"


def _table(doc: dict[str, Any], case: str, ref: str, rate: str) -> list[str]:
    block = doc["cases"][case][ref][rate]
    names = list(doc["actuators"].get("names") or ["u0", "u1"])
    lines = [(f"| controller | MAE (kg/s / kW) | nMAE | travel ({' / '.join(names)}) | time at limit | "
             f"peak rate | share > 0.05 Hz | diverged | CPU s |"), "|---|---|---|---|---|---|---|---|---|"]
    for name, c in block["controllers"].items():
        inp = c["inputs"]

        def col(k: str, inp: dict[str, Any] = inp) -> str:
            return " / ".join(_f(v[k]) for v in inp.values())

        lines.append(f"| {name} | {_pair(c['mae'], 4)} | {_pair(c['nmae'])} | {col('travel')} | {col('time_at_limit')} | "
                     f"{col('peak_rate')} | {col('hf_share')} | {_f(c['diverged'])} | {_f(c['cpu_s'], 2)} |")
    return lines


def _feasibility_table(doc: dict[str, Any]) -> list[str]:
    rows = doc["feasibility"]
    mus = sorted({r["multiplier"] for r in rows if r["case"] != "nominal_plant"})
    lines = ["| reference | case | " + " | ".join(f"mu = {m:g}" for m in mus) + " |",
             "|---|---|" + "---|" * len(mus)]
    for ref in ("paper", "feasible"):
        for case in ("no_disturbance", "matched_disturbance"):
            vals = {r["multiplier"]: r["feasible_fraction"] for r in rows if r["case"] == case and r["reference"] == ref}
            lines.append(f"| {ref} | {case} | " + " | ".join(_pct(vals[m]) for m in mus) + " |")
    return lines


def _targets(doc: dict[str, Any]) -> list[str]:
    t = doc["targets"]
    out = [f"Targets of issue 11 (item 6), issue 13 and issue 22 (item 2), {t['applies_to']}"
           + (" - **this run is on the embedded synthetic data; the targets are stated for the real data**"
              if t["data_is_synthetic"] else "") + ":", ""]
    a = t["feasible_points"]
    out.append(f"- **{'met' if a['met'] else 'missed'}**: at every sweep point above mu = 1 with feasible fraction 1, "
               f"{a['rule']}.")
    if not a["points"]:
        out.append("  - no such point in this run.")
    for p in a["points"]:
        out.append(f"  - {p['case']}, mu = {p['multiplier']:g}: nMAE {_pair(p['nmae'])}, travel ratio "
                   f"{' / '.join(_f(v) for v in p['travel_ratio'].values())}: {'met' if p['met'] else 'missed'}.")
    b = t["all_points"]
    out.append(f"- **{'met' if b['met'] else 'missed'}**: at every sweep point, {b['rule']}.")
    for p in b["points"]:
        if not p["met"]:
            out.append(f"  - missed at {p['case']}, mu = {p['multiplier']:g}: nMAE {_pair(p['nmae'], 7)}, "
                       f"diverged {_f(p['diverged'])}.")
    d = t["mpc_nominal"]
    out.append(f"- **{'met' if d['met'] else 'missed'}**: {d['rule']}.")
    for p in d["points"]:
        out.append(f"  - {p['case']}, mu = {p['multiplier']:g}: mrac_protected {_pair(p['mae_mrac_protected'], 4)}, "
                   f"mpc_nominal {_pair(p['mae_mpc_nominal'], 4)}.")
    e = t.get("mpc_optimal")
    if e is not None:
        out.append(f"- **{'met' if e['met'] else 'missed'}**: {e['rule']}.")
        for p in e["points"]:
            if p["case"] == "no_disturbance" or not p["met"]:
                ratio = (f"{_f(p['wmae_ratio'])}x optimal's {_f(p['optimal_wmae'])}" if p["wmae_ratio"] is not None
                         else f"optimal {_f(p['optimal_wmae'])}")
                out.append(f"  - {p['case']}, mu = {p['multiplier']:g}, {p['controller']}: wmae {_f(p['wmae'])} "
                           f"({ratio}): {'met' if p['met'] else 'missed'}.")
    out += _adaptive_target_lines(t.get("adaptive_optimal"), t.get("one_step"))
    if "runtime" in t:
        r = t["runtime"]
        out.append(f"- **{'met' if r['met'] else 'missed'}**: {r['rule']}: {r['seconds']:.1f} s ({r['note']}).")
    return out


def _sweep_summary(doc: dict[str, Any], ref: str, rate: str) -> list[str]:
    rows = [r for r in doc["sweep"] if r["reference"] == ref and r["rate"] == rate]
    names = [n for n in ("lqr_perturbed", "mrac", "mrac_protected", "mrac_cl", "l1", "mpc_nominal", "mpc_oracle")
             if any(r["controller"] == n for r in rows)]
    lines = ["| case | mu | feasible | " + " | ".join(names) + " |", "|---|---|---|" + "---|" * len(names)]
    keys = sorted({(r["case"], r["multiplier"]) for r in rows}, key=lambda k: (k[0] != "no_disturbance", k[1]))
    for case, mu in keys:
        by = {r["controller"]: r for r in rows if r["case"] == case and r["multiplier"] == mu}
        ff = by["lqr_perturbed"]["feasible_fraction"] if "lqr_perturbed" in by else None  # the perturbed plant's
        cells = []
        for n in names:
            r = by.get(n)
            cells.append("" if r is None else ("diverged" if r["diverged"] else _pair(r["nmae"])))
        lines.append(f"| {case} | {mu:g} | {_pct(ff) if ff is not None else '-'} | " + " | ".join(cells) + " |")
    return lines


def _cost_ratio(doc: dict[str, Any], case: str, mu: float) -> float:
    """CPU per run of ``mpc_nominal`` over ``mrac_protected``'s (same case, feasible reference, 1 s)."""
    rows = {r["controller"]: r for r in doc["sweep"] if r["case"] == case and r["reference"] == "feasible"
            and r["rate"] == "1s" and r["multiplier"] == mu}
    cpu = {n: r.get("cpu_s") for n, r in rows.items()}
    a, b = cpu.get("mpc_nominal"), cpu.get("mrac_protected")
    return float("nan") if not a or not b else a / b


#: Comparisons within this share of each other are called "no better by more than a few per cent".
FEW_PERCENT = 0.05
#: A controller whose mean nMAE is at least this has lost the task (it tracks like the clipped LQR
#: that ended at the limits); at most :data:`KEEPS` it keeps it.
LOST, KEEPS = 0.9, 0.5
#: The deploy choice: the controllers whose ``wmae`` is within this factor of the best (or within
#: :data:`CHOICE_FLOOR` of it, where the best is near zero) count as tracking equally well, and
#: among them the one with the least compute per step (then the least travel) is named.
CHOICE_FACTOR, CHOICE_FLOOR = 1.2, 1e-3
#: Rows that are no candidate to deploy: the clairvoyant bound and the MPC with the true model know
#: the perturbed plant, and ``lqr_nominal`` runs on the nominal plant.
NOT_DEPLOYABLE = ("optimal", "mpc_oracle", "lqr_nominal")


def _mean(v: list[Any] | None) -> float | None:
    vals = [x for x in (v or []) if x is not None]
    return float(np.mean(vals)) if vals else None


def _paper_comparison(doc: dict[str, Any]) -> str:
    """How much better than the clipped LQR the best controller does at mu = 1.5 on the paper reference."""
    m = doc["multiplier"]
    parts = []
    for rate in ("continuous", "1s"):
        ctrls = doc["cases"]["no_disturbance"]["paper"][rate]["controllers"]
        cands = {n: _mean(r["nmae"]) for n, r in ctrls.items()
                 if n not in ("lqr_nominal", "lqr_perturbed", "optimal") and not r["diverged"] and _mean(r["nmae"]) is not None}
        if not cands:
            continue
        best = min(cands, key=cands.get)
        gain = 1.0 - cands[best]
        if gain <= FEW_PERCENT:
            parts.append(f"at mu = {m:g} ({rate}) no controller does better than the clipped LQR by more than "
                         f"{100 * max(gain, 0.0):.0f} % (the best, `{best}`, has a mean nMAE of {_f(cands[best])}): the "
                         "limits, not the controller, set the error")
        else:
            parts.append(f"at mu = {m:g} ({rate}) `{best}` does better than the clipped LQR: mean nMAE "
                         f"{_f(cands[best])}, {1 / cands[best]:.1f}x smaller error" if cands[best] > 0 else
                         f"at mu = {m:g} ({rate}) `{best}` tracks exactly")
    opt = doc["cases"]["no_disturbance"]["paper"]["1s"]["controllers"].get("optimal")
    lqr = doc["cases"]["no_disturbance"]["paper"]["1s"]["controllers"].get("lqr_perturbed")
    if opt and lqr:
        parts.append(f"the physical limit there (`optimal`, 1 s) is wmae {_f(opt['wmae'])} against the clipped LQR's "
                     f"{_f(lqr['wmae'])}" + (" (the clipped LQR is at the limit)" if lqr["wmae"] <= 1.2 * opt["wmae"]
                                             else f" ({lqr['wmae'] / opt['wmae']:.1f}x the limit)"))
    return ("On this reference " + "; ".join(parts) + ".") if parts else ""


def _above_band(doc: dict[str, Any], sweep: dict, feas: dict, above: list[float]) -> str:
    """Which controllers lose the feasible reference above the feasible band, and which keep it."""
    mu = above[0]
    rows = {n: sweep.get(("no_disturbance", "feasible", "1s", mu, n)) for n in
            ("lqr_perturbed", "mrac_protected", "mrac_cl", "l1", "mpc_nominal", "mpc_oracle")}
    rows = {n: r for n, r in rows.items() if r is not None}
    lost = [n for n, r in rows.items() if (v := _mean(r["nmae"])) is not None and v >= LOST]
    keep = [n for n, r in rows.items() if (v := _mean(r["nmae"])) is not None and v <= KEEPS]
    opt = sweep.get(("no_disturbance", "feasible", "1s", mu, "optimal"))
    text = (f"**Above the feasible band (no disturbance, mu = {mu:g})** exact tracking needs an out-of-range input in "
            f"{_pct(1 - feas[('no_disturbance', 'feasible', mu)])} of the samples")
    if opt is not None:
        text += f"; the physical limit there is wmae {_f(opt['wmae'])}"
    text += ". "
    if lost:
        text += ("Lose the task (mean nMAE >= " + f"{LOST:g}" + ", the inputs end at their limits): "
                 + ", ".join(f"`{n}` ({_f(_mean(rows[n]['nmae']))})" for n in lost) + ". ")
    if keep:
        text += ("Keep it (mean nMAE <= " + f"{KEEPS:g}" + "): " + ", ".join(
            f"`{n}` (nMAE {_pair(rows[n]['nmae'])}" + (f", {_f(rows[n]['wmae_ratio'])}x the limit"
                                                      if rows[n].get("wmae_ratio") is not None else "") + ")"
            for n in keep) + ". ")
    if lost and keep:
        text += "The task is recoverable: the loss is those controllers', not the task's."
    elif lost:
        text += "No controller keeps it."
    else:
        text += "No controller loses it."
    return text


def _travel_words(doc: dict[str, Any], sweep: dict, mus: list[float]) -> str:
    """How far the controllers that beat the clipped LQR under the matched disturbance move the inputs."""
    pts = []
    for mu in mus:
        nom = sweep.get(("matched_disturbance", "feasible", "1s", mu, "lqr_nominal"))
        for n in ("mrac_protected", "mrac_cl", "l1", "mpc_nominal", "mpc_oracle"):
            r = sweep.get(("matched_disturbance", "feasible", "1s", mu, n))
            if r is None or nom is None or (v := _mean(r["nmae"])) is None or v >= 1.0:
                continue
            ratios = [r["travel"][k] / nom["travel"][k] for k in r["travel"] if nom["travel"][k] > 0]
            if ratios:
                pts.append((n, mu, max(ratios), v))
    if not pts:
        return ("**Matched disturbance and actuator travel.** No controller beats the clipped LQR with the matched "
                "disturbance on the feasible reference where it is feasible.")
    low = min(p[2] for p in pts)
    text = ("**Matched disturbance and actuator travel.** Cancelling `B_r theta_lr sin(x)` needs an input that follows "
            "sin(Q_ghx), with Q_ghx in kW. Of the controllers that beat the clipped LQR there (feasible reference, "
            "1 s), the largest travel per input over `lqr_nominal`'s is " + ", ".join(
                f"`{n}` {_f(t)}x (mu = {mu:g}, mean nMAE {_f(v)})" for n, mu, t, v in pts) + ". ")
    if low > 2.0:
        text += "Every one of them travels more than 2x: a travel bound of 2x is out of reach there for these controllers."
    else:
        text += "At least one stays within 2x: a travel bound of 2x is reachable there."
    return text


def _per_step_ms(row: dict[str, Any], n_samples: int, solver: bool = True) -> float:
    """Compute per step [ms], compiled where measured: the step inside a compiled loop (``compiled_step_s``,
    the adaptive laws and the one-step rows) or, with ``solver``, the solver's own time per solve
    (``solve_s``, the MPCs' OSQP); else the measured Python-called step time (median: the governed rows,
    and the MPCs without ``solver``, their whole step with an estimator's work), else the run's CPU over
    its samples."""
    compiled = compiled_per_step_s(row)
    if compiled is None and solver:
        compiled = mpc_solve_per_step_s(row)
    return 1e3 * (compiled if compiled is not None else compute_per_step_s(row, n_samples))


def deploy_choice(doc: dict[str, Any], case: str, mu: float, reference: str = "feasible",
                  rate: str = "1s") -> dict[str, Any] | None:
    """The controller to deploy at one point, from the numbers, and why.

    Candidates: every controller of the point but those of :data:`NOT_DEPLOYABLE` (``optimal``
    and ``mpc_oracle`` know the true plant, ``lqr_nominal`` runs on the nominal one), not diverged. The best tracker has the least ``wmae``; the candidates within
    :data:`CHOICE_FACTOR` of it (or :data:`CHOICE_FLOOR` above it) track equally well. Of those, the
    ones whose travel (the worst input's ratio to ``lqr_nominal``'s) is within the deploy target's
    :data:`~adaptive_ies.studies.deploy.ADAPTIVE_TRAVEL_RATIO` are preferred when there are any, since
    an actuator that wears out is no deployment; among the preferred the least compute per step wins,
    then the least travel. Returns ``None`` where the point has no candidate.
    """
    rows = {r["controller"]: r for r in doc["sweep"] if (r["case"], r["reference"], r["rate"], r["multiplier"])
            == (case, reference, rate, mu)}
    cands = {n: r for n, r in rows.items() if n not in NOT_DEPLOYABLE and not r["diverged"]}
    if not cands:
        return None
    n_samples = int(doc["data"]["n_samples"])
    nom = rows.get("lqr_nominal") or next((r for r in doc["sweep"] if r["controller"] == "lqr_nominal"
                                           and r["reference"] == reference and r["rate"] == rate), None)

    def travel(r: dict[str, Any]) -> float:
        if nom is None:
            return float("nan")
        vals = [r["travel"][k] / nom["travel"][k] for k in r["travel"] if nom["travel"][k] > 0]
        return max(vals) if vals else float("nan")

    best = min(cands, key=lambda n: cands[n]["wmae"])
    wb = cands[best]["wmae"]
    tol = max(CHOICE_FACTOR * wb, wb + CHOICE_FLOOR)
    near = [n for n in cands if cands[n]["wmae"] <= tol]
    gentle = [n for n in near if travel(cands[n]) <= ADAPTIVE_TRAVEL_RATIO]
    choice = min(gentle or near, key=lambda n: (_per_step_ms(cands[n], n_samples), travel(cands[n])))
    opt = rows.get("optimal")
    return {"case": case, "reference": reference, "rate": rate, "multiplier": mu, "controller": choice,
            "best_tracking": best, "equally_good": sorted(near), "within_travel": sorted(gentle), "tolerance_wmae": tol,
            "wmae": cands[choice]["wmae"], "wmae_ratio": cands[choice].get("wmae_ratio"),
            "optimal_wmae": None if opt is None else opt["wmae"], "travel_ratio": travel(cands[choice]),
            "ms_per_step": _per_step_ms(cands[choice], n_samples),
            "best_wmae": wb, "best_ms_per_step": _per_step_ms(cands[best], n_samples)}


def _choice_lines(doc: dict[str, Any]) -> list[str]:
    """Per case and mu (feasible reference, 1 s): the controller to deploy and why."""
    mus = sorted({r["multiplier"] for r in doc["sweep"] if r["reference"] == "feasible" and r["rate"] == "1s"})
    out = [(f"Rule: among the controllers a designer could deploy (not `optimal` or `mpc_oracle`, which know the "
            f"true plant) that do not diverge, those whose wmae is within {CHOICE_FACTOR:g}x of the "
            f"best (or {CHOICE_FLOOR:g} above it) track equally well; of those, the ones whose travel (worst input, "
            f"over `lqr_nominal`'s) is within {ADAPTIVE_TRAVEL_RATIO:g}x are preferred if there are any; then the "
            "least compute per step wins (compiled where measured: the step inside a compiled loop, or an MPC's "
            "OSQP time per solve; else the Python-called step's median), then the least travel. Feasible "
            "reference, 1 s."), ""]
    for case in ("no_disturbance", "matched_disturbance"):
        for mu in mus:
            c = deploy_choice(doc, case, mu)
            if c is None:
                continue
            lim = ("the limit is 0: exactly feasible" if c["optimal_wmae"] is not None and c["wmae_ratio"] is None
                   else "no limit computed" if c["optimal_wmae"] is None
                   else f"{_f(c['wmae_ratio'])}x the limit {_f(c['optimal_wmae'])}")
            line = (f"- {case}, mu = {mu:g}: deploy `{c['controller']}`: wmae {_f(c['wmae'])} ({lim}), travel "
                    f"{_f(c['travel_ratio'])}x `lqr_nominal`'s, {_f(c['ms_per_step'])} ms per step.")
            if not c["within_travel"]:
                line += f" No controller that tracks as well keeps its travel within {ADAPTIVE_TRAVEL_RATIO:g}x."
            if c["controller"] != c["best_tracking"]:
                why = ("less compute" if c["best_tracking"] in c["within_travel"] or not c["within_travel"]
                       else f"travel within {ADAPTIVE_TRAVEL_RATIO:g}x")
                line += (f" `{c['best_tracking']}` tracks best (wmae {_f(c['best_wmae'])}) at {_f(c['best_ms_per_step'])} "
                         f"ms per step; `{c['controller']}` is within the tolerance at {why}.")
            else:
                others = [n for n in c["equally_good"] if n != c["controller"]]
                line += (" It tracks best" + (f"; {', '.join(f'`{n}`' for n in others)} "
                                              f"{'track' if len(others) > 1 else 'tracks'} as well but "
                                              f"{'cost' if len(others) > 1 else 'costs'} more per step." if others else
                                              ", and no other controller is within the tolerance."))
            out.append(line)
    return out


def _limit_lines(doc: dict[str, Any]) -> list[str]:
    """The clairvoyant bound per case and mu, and each controller's ratio to it (feasible reference, 1 s)."""
    rows = [r for r in doc["sweep"] if r["reference"] == "feasible" and r["rate"] == "1s"]
    names = [n for n in ("lqr_perturbed", "mrac_protected", "mrac_cl", "l1", "mpc_nominal", "mpc_oracle")
             if any(r["controller"] == n for r in rows)]
    out = [("`optimal` is the lowest wmae any controller can reach within the actuators knowing the plant and the "
            "reference (a linear programme; with the matched disturbance the best iterate of a sequential convex "
            "programme, an achievable value, so a controller may come below it). Cells: wmae / optimal's, or the "
            "absolute wmae in brackets where optimal's is 0."), "",
           "| case | mu | feasible | optimal wmae | " + " | ".join(names) + " |", "|---|---|---|---|" + "---|" * len(names)]
    keys = sorted({(r["case"], r["multiplier"]) for r in rows if r["controller"] == "optimal"},
                  key=lambda k: (k[0] != "no_disturbance", k[1]))
    for case, mu in keys:
        by = {r["controller"]: r for r in rows if r["case"] == case and r["multiplier"] == mu}
        cells = []
        for n in names:
            r = by.get(n)
            cells.append("" if r is None else "diverged" if r["diverged"] else
                         _f(r["wmae_ratio"]) if r["wmae_ratio"] is not None else f"({_f(r['wmae'])})")
        out.append(f"| {case} | {mu:g} | {_pct(by['optimal']['feasible_fraction'])} | {_f(by['optimal']['wmae'])} | "
                   + " | ".join(cells) + " |")
    mp = [r for r in rows if r["controller"] in ("mpc_nominal", "mpc_oracle") and r.get("step_s")]
    if mp:
        med = [r["step_s"]["median"] for r in mp]
        p99 = [r["step_s"]["p99"] for r in mp]
        out += ["", (f"MPC compute per step (OSQP, horizon {doc['mpc']['horizon']}, {len(mp)} runs): median "
                     f"{_f(1e3 * min(med))}-{_f(1e3 * max(med))} ms, 99th percentile {_f(1e3 * min(p99))}-"
                     f"{_f(1e3 * max(p99))} ms per run (the Python-called step: observer, vectors and the solver's "
                     "call)")]
        sv = [r["solve_s"] for r in mp if r.get("solve_s")]
        if sv:
            out[-1] += (f"; OSQP's own time per solve (update and solve, in its C) median "
                        f"{_f(1e3 * min(v['median'] for v in sv))}-{_f(1e3 * max(v['median'] for v in sv))} ms, 99th "
                        f"percentile {_f(1e3 * min(v['p99'] for v in sv))}-{_f(1e3 * max(v['p99'] for v in sv))} ms")
        out[-1] += "."
    scp = [p for p in doc.get("optimal", {}).get("points", []) if p.get("method") == "scp"]
    if scp:
        res = [p["residual"] for p in scp]
        its = [len(p["iterations"]) for p in scp]
        out += ["", (f"Matched disturbance: the sequential convex programme ran {min(its)}-{max(its)} linear programmes "
                     f"per point; its trajectories follow the plant to within {_f(min(res))}-{_f(max(res))} of each "
                     "state's span per sample (the shooting residual; 0 would make the value exactly achievable), "
                     + ("so the matched case's `optimal` is approximate: read its ratios as indicative."
                        if max(res) > 1e-3 else "close enough to read its ratios as against an achievable optimum.")
                     )]
    return out


def _plain_words(doc: dict[str, Any]) -> list[str]:
    """The findings, each with the numbers that support it."""
    c = doc["cases"]
    feas = {(r["case"], r["reference"], r["multiplier"]): r["feasible_fraction"] for r in doc["feasibility"]}
    mus = sorted({k[2] for k in feas if k[0] != "nominal_plant"})
    feasible_mus = {case: [m for m in mus if feas[(case, "feasible", m)] == 1.0] for case in
                    ("no_disturbance", "matched_disturbance")}
    paper_nd = c["no_disturbance"]["paper"]["continuous"]["controllers"]
    out = [("**The paper's task is infeasible within the actuators' range, for every controller.** Following the "
           f"paper's reference exactly needs an input outside its range in {_pct(1 - feas[('nominal_plant', 'paper', 1.0)])} "
           f"of the samples on the nominal plant and in {_pct(1 - feas[('no_disturbance', 'paper', 1.5)])} at mu = 1.5 "
           f"({_pct(1 - feas[('matched_disturbance', 'paper', 1.5)])} with the matched disturbance). With the limits, "
           f"the LQR on the nominal plant loses tracking (MAE {_pair(paper_nd['lqr_nominal']['mae'], 3)} kg/s / kW; the "
           f"paper, without limits, reports {PAPER_MAE['lqr_nominal'][0]} / {PAPER_MAE['lqr_nominal'][1]}), and at "
           f"mu = 1.5 the clipped LQR has {_pair(paper_nd['lqr_perturbed']['mae'], 3)} (paper, no limits: "
           f"{PAPER_MAE['lqr_perturbed'][0]} / {PAPER_MAE['lqr_perturbed'][1]}). " + _paper_comparison(doc)), ""]
    sweep = {(x["case"], x["reference"], x["rate"], x["multiplier"], x["controller"]): x for x in doc["sweep"]}
    nd = feasible_mus["no_disturbance"]
    out.append(f"**Deployable: the `feasible` reference where exact tracking stays in range** (feasible fraction 1 at "
               f"mu = {', '.join(f'{m:g}' for m in nd) or 'none'} without disturbance, and at mu = "
               f"{', '.join(f'{m:g}' for m in feasible_mus['matched_disturbance']) or 'none'} with it). At 1 s:")
    for case, ms in feasible_mus.items():
        for mu in ms:
            row = {n: sweep.get((case, "feasible", "1s", mu, n)) for n in ("lqr_perturbed", "mrac_protected",
                                                                          "mpc_nominal", "mpc_oracle")}
            parts = [f"{n} MAE {_pair(r['mae'], 3)}" + (f" (nMAE {_pair(r['nmae'])})" if n != "lqr_perturbed" else "")
                     for n, r in row.items() if r is not None]
            out.append(f"- {case}, mu = {mu:g}: " + "; ".join(parts) + ".")
    wins = [(case, mu) for case, ms in feasible_mus.items() for mu in ms
            if (a := sweep.get((case, "feasible", "1s", mu, "mrac_protected"))) and (
                b := sweep.get((case, "feasible", "1s", mu, "mpc_nominal"))) and all(x > y for x, y in zip(a["mae"], b["mae"]))]
    both = [(case, mu) for case, ms in feasible_mus.items() for mu in ms
            if sweep.get((case, "feasible", "1s", mu, "mrac_protected")) and sweep.get((case, "feasible", "1s", mu, "mpc_nominal"))]
    if wins:
        out.append("")
        case, mu = max(wins, key=lambda w: (w[1] > 1.0, w[0] == "no_disturbance", w[1]))
        a, b = (sweep[(case, "feasible", "1s", mu, n)]["mae"] for n in ("mrac_protected", "mpc_nominal"))
        where = "wherever both run" if len(wins) == len(both) else f"at {len(wins)} of the {len(both)} points where both run"
        out.append(f"**The MPC a designer could build (`mpc_nominal`, offset-free, nominal model) beats `mrac_protected`** "
                   f"{where} (smaller MAE on both states): at {case}, mu = {mu:g} its MAE is {_pair(b, 3)} against "
                   f"{_pair(a, 3)} ({a[0] / b[0]:.0f}x and {a[1] / b[1]:.0f}x smaller), at about "
                   f"{_cost_ratio(doc, case, mu):.0f}x the computing cost per step.")
    elif both:
        out.append("")
        out.append(f"**`mrac_protected` is not beaten by `mpc_nominal` on both states at any of the {len(both)} points "
                   "where both run** (feasible reference, feasible fraction 1).")
    out.append("")
    above = [m for m in mus if m > max(nd, default=1.0)]
    if above:
        out.append(_above_band(doc, sweep, feas, above))
        out.append("")
    m1 = c["no_disturbance"]["paper"]["1s"]["controllers"]["mrac"]
    valve = next(iter(m1["inputs"]))
    worse = all(v is not None and v > 1 for v in m1["nmae"])
    head = ("**The unprotected tuned MRAC (clipped) is not what to deploy.**" if worse else
            "**The unprotected tuned MRAC (clipped) tracks no worse than the clipped LQR here.**")
    out.append(f"{head} With Gamma Q_lyap = "
               f"{doc['preset']['gamma'] * doc['preset']['q_lyap']:.3g} on the paper reference at 1 s it holds "
               f"{valve} at a limit {_pct(m1['inputs'][valve]['time_at_limit'])} of the time, and its nMAE is "
               f"{_pair(m1['nmae'])}" + (" (worse than the clipped LQR)" if worse else "") + ".")
    out.append("")
    out.append(_travel_words(doc, sweep, feasible_mus["matched_disturbance"]))
    return out


#: The adaptive laws the report compares (issue 14): the reference law first.
LAWS = ("mrac_protected", "mrac_cl", "l1")


def _law_points(doc: dict[str, Any]) -> list[tuple[str, str, float]]:
    """``(case, reference, mu)`` the comparison shows at 1 s: the feasible reference at every sweep
    point with feasible fraction 1, then mu = 1.5 on both references."""
    feas = {(r["case"], r["reference"], r["multiplier"]): r["feasible_fraction"] for r in doc["feasibility"]}
    pts = [(c, "feasible", mu) for (c, ref, mu), f in sorted(feas.items()) if ref == "feasible" and f == 1.0
           and c != "nominal_plant" and mu != doc["multiplier"]]
    pts.sort(key=lambda p: (p[0] != "no_disturbance", p[2]))
    return pts + [(c, ref, doc["multiplier"]) for ref in ("feasible", "paper") for c in ("no_disturbance",
                                                                                     "matched_disturbance")]


def _sweep_index(doc: dict[str, Any]) -> dict[tuple[str, str, str, float, str], dict[str, Any]]:
    return {(x["case"], x["reference"], x["rate"], x["multiplier"], x["controller"]): x for x in doc["sweep"]}


def _travel_ratio(row: dict[str, Any], nom: dict[str, Any] | None) -> str:
    if nom is None:
        return "-"
    return " / ".join(_f(v / nom["travel"][k]) if nom["travel"][k] > 0 else "-" for k, v in row["travel"].items())


def _param_cells(p: dict[str, Any] | None) -> tuple[str, str, str]:
    """``(distance initial -> final, input mismatch mean / final, stack)`` of a ``parameters`` block."""
    if not p:
        return "-", "-", "-"
    if "theta_distance" in p:
        d = p["theta_distance"]
        dist = f"Theta: {_f(d['initial'])} -> {_f(d['final'])}"
    else:
        d, u = p["estimate_distance"], p["uncertainty"]
        dist = f"sigmahat: {_f(d['final'])} (eta* {_f(u['final'])})"
    st = p.get("stack")
    stack = "-" if st is None else f"rank {st['rank']}/{st['q']} (max {st['max_rank']}), min sv {_f(st['min_sv'])}"
    return dist, f"{_f(p['input_mismatch']['mean'])} / {_f(p['input_mismatch']['final'])}", stack


def _condition_lines(doc: dict[str, Any]) -> list[str]:
    cond = doc["l1"]["condition"]
    mus = sorted({p["multiplier"] for p in cond["points"]})
    lines = [(f"The L1 design condition ({cond['rule']}; sufficient, not necessary) for the study's filter, "
             f"bandwidth {' / '.join(_f(w) for w in cond['bandwidth_rad_s'])} rad/s: ||G||_L1 = {_f(cond['norm'], 4)}; "
             "L from the perturbed plant's matrices under the nominal LQR."), "",
             "| case | " + " | ".join(f"mu = {m:g}" for m in mus) + " |", "|---|" + "---|" * len(mus)]
    for case in ("no_disturbance", "matched_disturbance"):
        by = {p["multiplier"]: p for p in cond["points"] if p["case"] == case}
        lines.append(f"| {case} | " + " | ".join(
            f"{_f(by[m]['value'])} ({'holds' if by[m]['passed'] else 'fails'})" for m in mus) + " |")
    return lines


def _laws_section(doc: dict[str, Any]) -> list[str]:
    """Issue 14 item 4: l1 and mrac_cl against mrac_protected, tracking, travel and parameter convergence."""
    sw = _sweep_index(doc)
    l1s, cl = doc["l1"]["settings"], doc["concurrent"]
    out = [(f"`l1`: the nominal LQR augmented by L1, the {l1s['law']} law at T_s = {_f(l1s['sample_period'])} s, a "
            f"first-order filter of {' / '.join(_f(w) for w in np.atleast_1d(l1s['bandwidth']))} rad/s, no projection "
            "(the piecewise law has none), at both rates. `mrac_cl`: `mrac_protected`'s law plus concurrent learning "
            f"(stack {cl['stack_size']}, recording threshold {_f(cl['record_threshold'])}, Gamma_c {_f(cl['gain'])}, "
            f"Savitzky-Golay window {cl['window']}), at 1 s only (the concurrent term is stiff in continuous time), "
            "under the same supervisor as `mrac_protected`. Parameter distances: `Theta` is the MRAC laws' "
            "||Theta - Theta*||_F over every block (Theta* the matching gains); `sigmahat` is L1's "
            "||sigmahat - eta*|| against the plant's matched uncertainty eta* in input units (its size in brackets); "
            "`u mismatch` is ||u_law - u*||, the law's input before the actuators against the matching input "
            "u* = Theta* xi [input units], one scale for the three laws. `final` values are means over the last "
            "10 % of the run."), "", *_condition_lines(doc), "",
           ("| case | reference | mu | feasible | law | MAE (kg/s / kW) | nMAE | travel / lqr_nominal | "
            "parameters: distance | u mismatch (mean / final) | stack | supervised |"),
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for case, ref, mu in _law_points(doc):
        nom = sw.get((case, ref, "1s", mu, "lqr_nominal"))
        for law in LAWS:
            r = sw.get((case, ref, "1s", mu, law))
            if r is None:
                continue
            sup = _f(r.get("supervised"))
            dist, mism, stack = _param_cells(r.get("parameters"))
            out.append(f"| {case} | {ref} | {mu:g} | {_pct(r['feasible_fraction'])} | {law} | {_pair(r['mae'], 3)} | "
                       f"{_pair(r['nmae'])} | "
                       f"{_travel_ratio(r, nom)} | {dist} | {mism} | {stack} | {sup} |")
    out += ["", *_laws_plain_words(doc, sw)]
    return out


def _weak_words(ex: dict[str, Any]) -> str:
    """The remaining error's share along the two least excited directions, and what they mix."""
    along = np.asarray(ex["final_error_along"], float)
    total = float(np.sum(along ** 2))
    share = float(np.sum(along[:2] ** 2)) / total if total > 0 else 0.0
    lam = ex["gram_eigenvalues"]
    dirs = "; ".join(" ".join(f"{v:+.2f} {k}" for k, v in w["loadings"].items()) for w in ex["weakest"])
    return (f"{100 * share:.0f} % of the remaining ||Theta - Theta*||^2 lies along the two least excited directions "
            f"of the run's regressor (eigenvalues {_f(lam[0])} and {_f(lam[1])} of mean(xi xi^T), against "
            f"{_f(lam[-1])}; they mix {dirs})")


def _distance_words(name: str, d: dict[str, float]) -> str:
    change = 1.0 - d["final"] / d["initial"] if d["initial"] > 0 else 0.0
    verdict = ("converges" if d["final"] <= 0.1 * d["initial"] else
               "moves towards Theta* but does not converge" if change >= 0.05 else "barely moves")
    return (f"`{name}`'s ||Theta - Theta*|| goes from {_f(d['initial'])} to {_f(d['final'])} (closest "
            f"{_f(d['min'])}): it {verdict}")


def _laws_plain_words(doc: dict[str, Any], sw: dict) -> list[str]:
    """The comparison's findings in words, every number from ``doc``."""
    out = []
    pts = [p for p in _law_points(doc) if p[2] != doc["multiplier"]]
    for case, ref, mu in pts:
        rows = {n: sw.get((case, ref, "1s", mu, n)) for n in LAWS}
        if any(v is None for v in rows.values()) or all(v is None for v in rows["l1"]["nmae"]):
            continue  # no uncertainty to learn (the nominal plant): nothing to compare
        nom = sw.get((case, ref, "1s", mu, "lqr_nominal"))
        parts = [f"`{n}` nMAE {_pair(r['nmae'])}, travel {_travel_ratio(r, nom)}x `lqr_nominal`'s"
                 for n, r in rows.items()]
        out.append(f"- **Tracking and travel at {case}, mu = {mu:g}** (feasible reference, 1 s, exact tracking "
                   "within the limits): " + "; ".join(parts) + ".")
        p, c, l1 = (rows[n].get("parameters", {}) for n in LAWS)
        if not (p and c and l1):
            continue
        st = c["stack"]
        gq = doc["protected"]["gamma"] * doc["protected"]["q_lyap"]
        words = [f"{_distance_words('mrac_protected', p['theta_distance'])} (Gamma Q_lyap = {gq:.3g})",
                 f"{_distance_words('mrac_cl', c['theta_distance'])}; its stack ends at rank {st['rank']} of "
                 f"{st['q']} (at most {st['max_rank']} over the run, minimum singular value {_f(st['min_sv'])}), "
                 + ("so the concurrent term pins Theta only along the recorded directions, and "
                    + _weak_words(c["excitation"]) + ": the run does not excite them (no persistent excitation), and "
                    "a stack can only record what the run contains" if st["max_rank"] < st["q"] else
                    "full rank: the recorded data excite every direction of the regressor")]
        e, u = l1["estimate_distance"]["final"], l1["uncertainty"]["final"]
        rel = e / u if u > 0 else float("inf")
        words.append(f"`l1`'s estimate is {_f(e)} from the plant's uncertainty eta* (size {_f(u)}, "
                     f"{100 * rel:.0f} %)" + (": it follows it" if rel <= 0.1 else ""))
        words.append(f"on the common scale the inputs are {_f(p['input_mismatch']['final'])} (`mrac_protected`), "
                     f"{_f(c['input_mismatch']['final'])} (`mrac_cl`) and {_f(l1['input_mismatch']['final'])} "
                     "(`l1`) from the matching input")
        out.append(f"- **Parameters at {case}, mu = {mu:g}.** " + "; ".join(words) + ".")
    m = doc["multiplier"]
    c15 = sw.get(("no_disturbance", "feasible", "1s", m, "mrac_cl"))
    if c15 and c15.get("parameters"):
        outside = c15["parameters"].get("ideal_outside_projection", [])
        if outside:
            out.append(f"- **At mu = {m:g} the MRAC laws cannot converge by construction:** Theta* lies outside "
                       "the projection balls around the nominal gains (" + ", ".join(
                           f"{o['block']} {_f(o['distance'])} > {_f(o['radius'])}" for o in outside) + ")"
                       + (", and the supervisor hands the loop to the LQR once the error exceeds its bounds"
                          if c15.get("supervised") else "") + f" (`mrac_cl` nMAE {_pair(c15['nmae'])}).")
    lo, hi = np.asarray(doc["actuators"]["lower"], float), np.asarray(doc["actuators"]["upper"], float)
    explained = False
    for ref in ("feasible", "paper"):
        l15 = sw.get(("no_disturbance", ref, "1s", m, "l1"))
        if not (l15 and l15.get("parameters")):
            continue
        lp = l15["parameters"]
        others = {n: sw[k]["nmae"] for n in ("lqr_perturbed", "mrac_protected", "mrac_cl", "mpc_oracle")
                  if (k := ("no_disturbance", ref, "1s", m, n)) in sw}
        wound = bool(np.any(np.asarray(lp["u_law_min"]) < lo - (hi - lo)) or np.any(np.asarray(lp["u_law_max"]) > hi + (hi - lo)))
        text = (f"- **L1 at mu = {m:g}, {ref} reference (no disturbance):** nMAE {_pair(l15['nmae'])} ("
                + ", ".join(f"`{n}` {_pair(v)}" for n, v in others.items()) + f"); its estimate is "
                f"{_f(lp['estimate_distance']['final'])} from the plant's uncertainty (size {_f(lp['uncertainty']['final'])})")
        if wound:
            text += (f", and its command spans {_pair(lp['u_law_min'])} to {_pair(lp['u_law_max'])}, far outside the "
                     "actuators' range, which clip it: the command winds up")
            if not explained:
                text += (". The piecewise law has no projection, and where an input is clipped its estimate takes "
                         "the actuators' deficit u_applied - u_cmd for uncertainty, so the filtered input integrates "
                         "it; the estimate then measures the windup, not the plant. Deploying it would need an "
                         "anti-windup (the predictor fed the applied input) or a bound on the estimate")
                explained = True
        out.append(text + ".")
    return out


#: Issue 22 item 3: each row beside the row it is compared with (the same law ungoverned, the MPC
#: with the constant-disturbance observer).
ITEM3_PAIRS = {"l1_governed": "l1", "mrac_protected_governed": "mrac_protected", "mpc_adaptive": "mpc_nominal",
               "l1_aw": "l1", "mrac_hedged": "mrac_protected"}
#: The issue's bound on an adaptive law's command: the range widened by this share of it on each side.
COMMAND_MARGIN = 0.25


def _versus(a: float, b: float) -> str:
    """``a`` against ``b`` (smaller is better) in words: within :data:`FEW_PERCENT` of each other is "as well"."""
    if a < (1.0 - FEW_PERCENT) * b:
        return "better"
    if a > (1.0 + FEW_PERCENT) * b:
        return "worse"
    return "as well"


def _within_command_range(row: dict[str, Any], doc: dict[str, Any]) -> bool | None:
    """Whether the row's command stays within the range widened by :data:`COMMAND_MARGIN` of it on each side."""
    if "u_cmd_min" not in row:
        return None
    lo, hi = np.asarray(doc["actuators"]["lower"], float), np.asarray(doc["actuators"]["upper"], float)
    pad = COMMAND_MARGIN * (hi - lo)
    return bool(np.all(np.asarray(row["u_cmd_min"]) >= lo - pad) and np.all(np.asarray(row["u_cmd_max"]) <= hi + pad))


def _ratio_text(row: dict[str, Any]) -> str:
    return f"{_f(row['wmae_ratio'])}x optimal" if row.get("wmae_ratio") is not None else "optimal 0"


def _item3_lines(doc: dict[str, Any]) -> list[str]:
    """The governed rows and ``mpc_adaptive`` against the rows they change, every comparison from the numbers."""
    sw = _sweep_index(doc)
    pts = sorted({(k[0], k[3]) for k in sw if k[1:3] == ("feasible", "1s") and k[4] in ITEM3_PAIRS},
                 key=lambda p: (p[0] != "no_disturbance", p[1]))
    if not pts:
        return []
    gov, ad, aw = doc.get("governor", {}), doc.get("mpc_adaptive", {}), doc.get("antiwindup", {})
    n_samples = int(doc["data"]["n_samples"])
    out = [(f"`*_governed`: the law behind a scalar reference governor (`control/governor.py`) on the nominal model "
            f"under the nominal LQR, every command over the horizon within the actuators' magnitude and rate limits "
            f"and the steady state within {_f(100 * gov.get('epsilon', 0))} % of each range from its limits, with the "
            "matched-uncertainty estimate; at each sample the largest step kappa in [0, 1] from the last governed "
            "reference towards the given one that keeps that so, or, where none does, the step of least violation "
            "(an 'inadmissible' sample). `mpc_adaptive`: `mpc_nominal` with its prediction model learned online by "
            f"recursive least squares on the matched uncertainty (regressor {', '.join(ad.get('regressors', []))}) and "
            "pushed into the OSQP problem. "
            + (f"`l1_aw`: `l1` with its state predictor on the input the actuators applied (predictor_input = "
               f"'{aw['l1_aw'].get('predictor_input')}'). `mrac_hedged`: `mrac_protected` with pseudo-control hedging "
               f"({aw['mrac_hedged'].get('hedging')}) at mu = {', '.join(f'{m:g}' for m in aw['mrac_hedged']['multipliers'])}. "
               if aw else "")
            + "Feasible reference, 1 s. The command bound is the issue's: the range "
            f"widened by {_f(100 * COMMAND_MARGIN)} % of it on each side."), "",
           ("| case | mu | row | wmae | against | its wmae | u_cmd min | u_cmd max | command within bound | "
            "travel / lqr_nominal | ms per step (median / p99) | inadmissible samples |"),
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    words = []
    for case, mu in pts:
        nom = sw.get((case, "feasible", "1s", mu, "lqr_nominal")) or next(
            (r for r in doc["sweep"] if r["controller"] == "lqr_nominal" and r["reference"] == "feasible"
             and r["rate"] == "1s"), None)
        for name, base_name in ITEM3_PAIRS.items():
            r, b = sw.get((case, "feasible", "1s", mu, name)), sw.get((case, "feasible", "1s", mu, base_name))
            if r is None or b is None:
                continue
            st = r.get("step_s") or {}
            ms = (f"{_f(1e3 * st['median'])} / {_f(1e3 * st['p99'])}" if st else
                  f"{_f(_per_step_ms(r, n_samples))} (CPU per sample)")
            g = r.get("governor")
            inad = "-" if not g else f"{g['inadmissible']} of {g['admissible'] + g['inadmissible']}"
            inside = _within_command_range(r, doc)
            out.append(f"| {case} | {mu:g} | {name} | {_f(r['wmae'])} ({_ratio_text(r)}) | {base_name} | "
                       f"{_f(b['wmae'])} ({_ratio_text(b)}) | {_pair(r.get('u_cmd_min'))} | {_pair(r.get('u_cmd_max'))} | "
                       f"{_f(inside)} | {_travel_ratio(r, nom)} | {ms} | {inad} |")
            if r["diverged"] or b["diverged"]:
                words.append(f"- {case}, mu = {mu:g}: `{name}` {'diverged' if r['diverged'] else 'ran'}, `{base_name}` "
                             f"{'diverged' if b['diverged'] else 'ran'}: no comparison of tracking.")
                continue
            verdict = _versus(r["wmae"], b["wmae"])
            text = (f"- {case}, mu = {mu:g}: `{name}` tracks {verdict} {'as' if verdict == 'as well' else 'than'} "
                    f"`{base_name}` (wmae {_f(r['wmae'])} against {_f(b['wmae'])}"
                    + (f", {b['wmae'] / r['wmae']:.2g}x smaller" if verdict == "better" and r["wmae"] > 0 else
                       f", {r['wmae'] / b['wmae']:.2g}x larger" if verdict == "worse" and b["wmae"] > 0 else "") + ")")
            if g:
                b_inside = _within_command_range(b, doc)
                text += (f"; its command {'stays within' if inside else 'leaves'} the bound (valve and pump "
                         f"{_pair(r['u_cmd_min'])} to {_pair(r['u_cmd_max'])}), "
                         + ("as the ungoverned law's does" if b_inside == inside else
                            "where the ungoverned law's leaves it" if inside else
                            "where the ungoverned law's stays within it")
                         + f"; an admissible reference existed at {g['admissible']} of {g['admissible'] + g['inadmissible']} "
                         "samples")
            else:
                # like for like: the MPCs' whole Python-called steps (the adaptive one's estimator is in Python)
                a_ms, b_ms = _per_step_ms(r, n_samples, solver=False), _per_step_ms(b, n_samples, solver=False)
                text += f", at {a_ms / b_ms:.2g}x its compute per step (median)" if b_ms > 0 else ""
            words.append(text + ".")
    return out + [""] + words

#: The parts of issue 22's adaptive-law target, in words (``deploy_targets``' ``adaptive_optimal``).
ADAPTIVE_PARTS = {"tracking": "tracking", "not_diverged": "divergence", "command_within_bound": "command bound",
                  "travel": "travel", "compute": "compute"}


def _us(v: float | None) -> str:
    return "-" if v is None else f"{_f(1e6 * v)} us"


def _missed_parts(o: dict[str, Any]) -> list[str]:
    """The parts of issue 22's target a one-step row's check (``targets.one_step``) does not meet."""
    return [k for k, v in o["met"].items() if v is not True]


def _best_one_step(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """Of the adapting one-step rows' checks at a point, the one to show: the least ``wmae`` of those
    meeting every part, else the fewest parts missed (then the least ``wmae``)."""
    return min(rows, key=lambda o: (len(_missed_parts(o)), o["wmae"]), default=None)


def _osa_verdict(o: dict[str, Any] | None) -> str:
    """The best adapting one-step row's check at a point (``targets.one_step``), in words."""
    if o is None:
        return ""
    missed = _missed_parts(o)
    tv = o["travel_ratio"]
    return (f"; beside it the best adaptive one-step-ahead row `{o['controller']}` (Goodwin & Sin's law, which the "
            "issue names as a candidate worth measuring, outside the families its target lists) "
            f"**{'meets every part' if not missed else 'misses ' + ', '.join(ADAPTIVE_PARTS[k] for k in missed)}**: "
            f"wmae {_f(o['wmae'])}" + (f" ({_f(o['wmae_ratio'])}x)" if o["wmae_ratio"] is not None else "")
            + f", travel {' / '.join(_f(v) for v in tv.values()) if tv else '-'}x, {_us(o.get('compiled_step_s'))} "
            f"compiled ({_us(o['step_s'])} Python-called)")


def _adaptive_target_lines(a: dict[str, Any] | None, one_step: dict[str, Any] | None = None) -> list[str]:
    """Issue 22's adaptive-law target per case and mu, and the distance from the goal, from the numbers;
    with ``one_step`` (``targets.one_step``) the best adapting one-step row's check beside each point's, and
    the points where one of them meets every part."""
    if not a:
        return []
    adapting = [o for o in (one_step or {}).get("points", []) if o["controller"] != "osa_nominal"]
    osa = {key: _best_one_step([o for o in adapting if (o["case"], o["multiplier"]) == key])
           for key in {(o["case"], o["multiplier"]) for o in adapting}}
    out = [f"- **{'met' if a['met'] else 'missed'}**: {a['rule']}. Compute: each candidate's step inside a compiled "
           "loop (its runs' first samples replayed through the same compiled step, no plant, no Python call; the "
           "median over the case's points, since one replay of a millisecond or two is easily stretched by other "
           "work on the machine) where measured, against OSQP's own time per solve in `mpc_nominal` (the update of "
           "its vectors and the solve, in the solver's C: the compiled figure of the MPC); the Python-called step's "
           "median beside it, against the MPC's Python-called step; each figure is compared only with its own kind. "
           "The governed rows (whose governor steps in Python) have the Python-called figure only."]
    for p in a["points"]:
        b = p["best"]
        ratio = (f"{_f(b['wmae_ratio'])}x optimal's {_f(p['optimal_wmae'])}" if b["wmae_ratio"] is not None
                 else f"optimal {_f(p['optimal_wmae'])}" if p["optimal_wmae"] is not None else "optimal not computed")
        tv = b["travel_ratio"]
        text = (f"  - {p['case']}, mu = {p['multiplier']:g}: **{'met' if p['met'] else 'missed'}**, best `{b['controller']}` "
                f"wmae {_f(b['wmae'])} ({ratio}; bound {_f(b['wmae_bound'])}), u_cmd {_pair(b['u_cmd_min'])} to "
                f"{_pair(b['u_cmd_max'])}, travel {' / '.join(_f(v) for v in tv.values()) if tv else '-'}x "
                f"lqr_nominal's, {_us(b.get('compiled_step_s'))} per step compiled ({_us(b['step_s'])} "
                + ("Python-called" if b.get("step_figure", "python") == "python" else
                   "the compiled loop's CPU per sample, plant included") + "; "
                f"the verdict reads the {b.get('compute_figure', 'python')} one) against 1/100 of mpc_nominal's of "
                f"the same kind (OSQP's solve {_us(p.get('mpc_nominal_solve_s'))} compiled, its step "
                f"{_us(p['mpc_nominal_step_s'])} Python-called)")
        if p["missed"]:
            text += "; misses: " + ", ".join(ADAPTIVE_PARTS[k] + (" (not measured)" if b["parts"][k] is None else "")
                                             for k in p["missed"])
        goal = ("no candidate meets the other parts" if p["goal_ratio"] is None else
                f"best ratio of a candidate meeting the other parts {_f(p['goal_ratio'])}x, "
                f"{_f(p['goal_factor'])}x the {_f(a['goal_ratio'])}x goal")
        tr = p.get("tracking_only")
        if tr is not None:
            goal += (f"; on tracking alone `{tr['controller']}` {_f(tr['wmae_ratio'])}x, {_f(tr['goal_factor'])}x "
                     "the goal")
        out.append(text + f"; goal: {goal}" + _osa_verdict(osa.get((p["case"], p["multiplier"]))) + ".")
    if osa:
        met = sorted(k for k, o in osa.items() if not _missed_parts(o))
        rows = sorted({o["controller"] for k, o in osa.items() if k in met})
        out.append(f"  - The adaptive one-step-ahead rows: one of them meets every part at {len(met)} of the {len(osa)} "
                   "points with a limit" + (f" ({', '.join(f'`{r}`' for r in rows)})" if rows else "") + "; "
                   + ("none misses anywhere." if len(met) == len(osa) else "missed everywhere." if not met
                      else "missed at " + "; ".join(f"{c}, mu = {m:g}" for c, m in sorted(set(osa) - set(met))) + "."))
        but = sorted(k for k, o in osa.items() if _missed_parts(o) == ["compute"])
        if but:
            shares = [o["compiled_share_of_mpc_nominal"] for k, o in osa.items() if k in but
                      and o.get("compiled_share_of_mpc_nominal") is not None]
            rest = sorted(set(osa) - set(met) - set(but))
            out.append(f"  - One of them meets every part but compute at {len(but)} of the {len(osa)} points"
                       + (f" (not at {'; '.join(f'{c}, mu = {m:g}' for c, m in rest)})" if rest else "")
                       + (f": the compiled step is {_f(min(shares))}-{_f(max(shares))} of OSQP's own solve in "
                          f"`mpc_nominal` against the {ADAPTIVE_COMPUTE_SHARE:g} asked" if shares else "") + ".")
    return out


def _one_step_lines(doc: dict[str, Any]) -> list[str]:
    """The ``osa_*`` rows at every sweep point against ``optimal`` and issue 22's adaptive-law targets, from the numbers."""
    tg = (doc.get("targets") or {}).get("one_step")
    if not tg or not tg["points"]:
        return []
    rows = doc.get("one_step", {}).get("rows", {})
    out = [("`osa_nominal` and `osa_adaptive` (`control/one_step.py`): at each 1 s sample the input within the "
            "magnitude and rate limits that minimises the one-step prediction's span-weighted absolute error, the "
            "small linear programme solved exactly in closed form (compiled, no solver); `osa_nominal` predicts with "
            "the nominal model, `osa_adaptive` learns the matched uncertainty by recursive least squares (regressor "
            f"{', '.join(rows.get('osa_adaptive', {}).get('regressors', []))}) with "
            "its input gain projected to stay invertible and sign-correct; `osa_rejecting` is `osa_adaptive` cancelling "
            "the learned sin term only in its mean over the next "
            f"{rows.get('osa_rejecting', {}).get('rejection_window', '-')} samples "
            "of the reference (the rest left as a planned deviation: less travel with the matched disturbance); "
            "`osa_centred` the same with the mean over "
            f"{rows.get('osa_centred', {}).get('rejection_window', '-')} samples centred on the present "
            f"({rows.get('osa_centred', {}).get('rejection_lag', '-')} of them past), which does not lag the slow "
            "part it cancels, with its unplanned error decaying by "
            f"{rows.get('osa_centred', {}).get('error_pole', '-')} per sample (not deadbeat); `osa_banded` the "
            "centred rejection over "
            f"{rows.get('osa_banded', {}).get('rejection_window', '-')} samples with a slower leak "
            f"({rows.get('osa_banded', {}).get('deviation_leak', '-')} per sample) and a dead band of "
            f"{rows.get('osa_banded', {}).get('dead_band', '-')} of each state's span on the predicted error, "
            "so the input does not chase the errors the deviation plan does not foresee (less travel where the "
            "uncertainty is large, for tracking where the limit is near zero). Every row's tie-break prices a "
            "move by the input's travel along the reference (with the dead band it decides which input takes "
            "up the moves). Feasible reference, 1 s. Targets: "
            f"{tg['rule']}; where `optimal` was not computed no target is checked."), "",
           ("| case | mu | row | wmae | wmae / optimal | u_cmd min | u_cmd max | travel / lqr_nominal | "
            "step median / p99 [us] | compiled step [us] | "
            "step / mpc_nominal's (Python-called / compiled against OSQP's solve) | "
            "targets met |"),
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    sw = _sweep_index(doc)
    for p in tg["points"]:
        r = sw[(p["case"], "feasible", "1s", p["multiplier"], p["controller"])]
        st = r.get("step_s") or {}
        missed = _missed_parts(p)
        out.append(f"| {p['case']} | {p['multiplier']:g} | {p['controller']} | {_f(p['wmae'])} | "
                   f"{_f(p['wmae_ratio']) if p['wmae_ratio'] is not None else 'optimal 0'} | {_pair(p['u_cmd_min'])} | "
                   f"{_pair(p['u_cmd_max'])} | {_pair(list(p['travel_ratio'].values()))} | "
                   f"{_f(1e6 * st['median']) if st else '-'} / {_f(1e6 * st['p99']) if st else '-'} | "
                   f"{_f(1e6 * p['compiled_step_s']) if p.get('compiled_step_s') is not None else '-'} | "
                   f"{_f(p['step_share_of_mpc_nominal'])} / {_f(p.get('compiled_share_of_mpc_nominal'))} | "
                   f"{'all' if not missed else 'not ' + ', '.join(missed)} |")
    words = []
    for name in dict.fromkeys(p["controller"] for p in tg["points"]):
        pts = [p for p in tg["points"] if p["controller"] == name]
        if not pts:
            continue
        for case in sorted({p["case"] for p in pts}, key=lambda c: c != "no_disturbance"):
            cp = [p for p in pts if p["case"] == case]
            ratios = [p["wmae_ratio"] for p in cp if p["wmae_ratio"] is not None and p["optimal_wmae"] > 1e-3]
            small = [p["wmae"] for p in cp if not p["optimal_wmae"] > 1e-3]
            missed = sorted({k for p in cp for k, v in p["met"].items() if not v})
            worst_t = max(max(v for v in p["travel_ratio"].values() if v is not None) for p in cp)
            text = f"- `{name}`, {case}: "
            if ratios:
                text += f"wmae within {max(ratios):.3g}x of optimal's where that exceeds 0.001"
            if small:
                text += ("; " if ratios else "") + f"wmae at most {max(small):.2g} where optimal's does not"
            text += (f"; travel up to {worst_t:.3g}x lqr_nominal's; "
                     + ("every target met at every checked mu" if not missed else f"missed: {', '.join(missed)}") + ".")
            words.append(text)
    a = {(p["case"], p["multiplier"]): p for p in tg["points"] if p["controller"] == "osa_adaptive"}
    n = {(p["case"], p["multiplier"]): p for p in tg["points"] if p["controller"] == "osa_nominal"}
    both = sorted(set(a) & set(n), key=lambda k: (k[0] != "no_disturbance", k[1]))
    better = [k for k in both if a[k]["wmae"] < (1.0 - FEW_PERCENT) * n[k]["wmae"]]
    worse = [k for k in both if a[k]["wmae"] > (1.0 + FEW_PERCENT) * n[k]["wmae"]]
    if both:
        words.append(f"- Adaptation: `osa_adaptive` tracks better than `osa_nominal` (by more than "
                     f"{_f(100 * FEW_PERCENT)} % of wmae) at {len(better)} of {len(both)} points"
                     + (f" ({', '.join(f'{c} mu = {m:g}' for c, m in better)})" if better else "")
                     + (f", worse at {', '.join(f'{c} mu = {m:g}' for c, m in worse)}" if worse else ", worse at none")
                     + ", as well at the rest.")
    return out + [""] + words


def _noisy_lines(doc: dict[str, Any]) -> list[str]:
    """The ``noisy`` case (issue 22, item 4): the noise model, every controller's ``wmae``, the long run."""
    nz = doc.get("noisy")
    if not nz:
        return ["Not computed."]
    m = nz["noise"]
    states = ", ".join(f"`{k}`: AR({v['order']}), std {_f(v['std'])} (residual {_f(v.get('residual_std'))}), innovation "
                       f"std {_f(v['innovation_std'])}" for k, v in m["states"].items())
    cc = m["cross_correlation"][0][1] if len(m["cross_correlation"]) > 1 else 0.0
    out = [(f"Measurement noise on the states the controllers see (the plant and every metric are noise-free), "
            f"measured on {m['source']}: {m['residual']} fitted per state by an AR model ({m['model']}): {states}. "
            f"Lag-1 autocorrelation of the residual {_pair(m['lag1_autocorrelation'])}: mostly slow. The states' "
            f"residuals correlate ({_f(cc, 2)}); the model draws them independently. One seeded draw (seed "
            f"{m['seed']}) is shared by every controller at a mu. `optimal` is the `no_disturbance` bound: the "
            "clairvoyant optimum knows the plant, not a measurement, so noise cannot change it."), "",
           ("| mu | controller | wmae | wmae without noise | wmae / optimal | diverged | u_cmd min | u_cmd max | "
            "travel / noisy lqr_nominal's |"),
           "|---|---|---|---|---|---|---|---|---|"]
    rows = sorted(nz["rows"], key=lambda r: (r["multiplier"], r["wmae"] if r["wmae"] is not None else np.inf))
    nom = next((r for r in rows if r["controller"] == "lqr_nominal"), None)
    for r in rows:
        out.append(f"| {r['multiplier']:g} | {r['controller']} | {_f(r['wmae'])} | {_f(r.get('wmae_clean'))} | "
                   f"{_f(r['wmae_ratio'])} | {_f(r.get('diverged'))} | {_pair(r.get('u_cmd_min'))} | "
                   f"{_pair(r.get('u_cmd_max'))} | {_travel_ratio(r, nom) if nom and 'travel' in r else '-'} |")
    out.append("")
    for mu in sorted({r["multiplier"] for r in rows}):
        ctl = [r for r in rows if r["multiplier"] == mu and r["controller"] not in ("optimal", "lqr_nominal")]
        if not ctl:
            continue
        best = min(ctl, key=lambda r: r["wmae"])
        hurt = [r for r in ctl if r.get("wmae_clean")]
        worst = max(hurt, key=lambda r: r["wmae"] / r["wmae_clean"], default=None)
        text = f"At mu = {mu:g} with noise, `{best['controller']}` tracks best (wmae {_f(best['wmae'])})"
        if worst is not None:
            text += (f"; noise costs `{worst['controller']}` the most ({_f(worst['wmae'] / worst['wmae_clean'])}x its "
                     "wmae without noise)")
        if nom is not None and all(v > 0 for v in nom["travel"].values()):
            def worst(kalman: bool) -> list[float]:
                return [max(r["travel"][k] / nom["travel"][k] for k in r["travel"]) for r in ctl
                        if r["controller"].startswith("osa_") and r["controller"].endswith("+kalman") == kalman
                        and "travel" in r]
            plain, filtered = worst(False), worst(True)
            if plain:
                text += (f". The one-step-ahead rows on the measurement travel {_f(min(plain))}-{_f(max(plain))}x "
                         "the noisy `lqr_nominal`'s on their worst input (what a law cancels in one sample "
                         "includes the noise)")
            if filtered:
                text += (f"; on the Kalman estimate of the nominal model (`+kalman`) {_f(min(filtered))}-"
                         f"{_f(max(filtered))}x")
        out.append(text + ".")
    out.append("")
    lr = nz.get("long")
    if not lr:
        out.append("The long run (the reference repeated ten times) is not in this run: `adaptive-ies deploy --long`.")
        return out
    out += [(f"**Long run**: the feasible reference repeated {lr['repeats']} times ({lr['samples']} samples, "
             f"period {lr['period_s']:g} s), {lr['case']}, {lr['rate']}; parameters: {lr['parameters']}. Drift "
             f"`||Theta(T) - Theta(T/2)||` at the same phase of the reference; MAE of the first and last period "
             f"after the first {lr['transient_s']:g} s of each."), "",
            "| law | mu | supervisor (first trip) | drift | ||Theta(T/2)|| | largest drift from period 1 | wmae first | "
            "wmae last | last / first | last / second | without noise: first, last, drift | diverged |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in lr["rows"]:
        sup = "no" if not r["supervised"] else (f"yes ({_f(r['supervisor_first_event_s'])} s)"
                                                  if r["supervisor_first_event_s"] is not None else "yes (never)")
        free = (f"{_f(r['wmae_first_noise_free'])}, {_f(r['wmae_last_noise_free'])}, {_f(r['drift_noise_free'])}"
                if "wmae_last_noise_free" in r else "-")
        out.append(f"| {r['controller']} | {r['multiplier']:g} | {sup} | {_f(r['drift'])} | {_f(r['theta_norm_half'])} | "
                   f"{_f(max(r['drift_per_period']))} | {_f(r['wmae_first'])} | {_f(r['wmae_last'])} | "
                   f"{_f(r['wmae_ratio_last_first'])} | {_f(r['wmae_ratio_last_second'])} | {free} | "
                   f"{_f(r['diverged'])} |")
    out += ["", ("The first period starts on the reference; every later one starts where the plant was when the "
                 "reference jumped back to its start, so `last / second` compares like with like. "
                 "A supervised law's estimates freeze once its supervisor trips (the nominal LQR holds the loop), "
                 "so its drift there measures the supervisor; the unsupervised rows measure the law's own "
                 "protections (projection, leakage, augmented error).")]
    return out


def deploy_report(doc: dict[str, Any], figures: list[Path], path: Path) -> None:
    """Write ``report.md`` for the metrics document ``doc`` and the figure files."""
    d = doc["data"]
    lines = [
        "# Deploying adaptive control on TEDS: what the actuators allow", "",
        (f"Data: {d['source']}, {d['n_samples']} samples at {d['dt']:g} s. "
        f"Actuators: {doc['actuators'].get('names')}, lower {doc['actuators']['lower']}, upper "
        f"{doc['actuators']['upper']}, rate {doc['actuators']['rate']} per s (the `1s` rate applies all of them; "
        "`continuous` the magnitude limits). Cases: `no_disturbance` and `matched_disturbance` with "
        f"theta_lr = {doc['theta_lr']:g} I (the paper's I needs +-1 of each input to cancel, more than the valve's "
        f"range). Unprotected `mrac`: preset `{doc['preset']['name']}` (clipped). `mrac_protected`: "
        f"{_settings_text(doc['protected'])}. MPCs: horizon {doc['mpc']['horizon']} samples, 1 s, hard magnitude and rate limits; "
        f"**at the 1 s rate only** (a sampled-data design), at mu = {', '.join(f'{m:g}' for m in doc['mpc']['multipliers'])}. "
        "`mrac_cl` (1 s only) and `l1`: see their section below. "
        f"nMAE = MAE / MAE of the clipped `lqr_perturbed` (same case, reference, rate, mu); '-' where that divisor is "
        f"below {doc['nmae_zero_divisor']:g} of the reference's range (an exact tracker)."), "",
        "## In plain words", "", *_plain_words(doc), "",
        "## Which controller to deploy", "", *_choice_lines(doc), "",
        "## The physical limit (`optimal`) and how close each controller comes", "", *_limit_lines(doc), "",
        "## Targets", "", *_targets(doc), "",
        "## A reference governor, an adaptive MPC and anti-windup (issue 22, item 3)", "", *_item3_lines(doc), "",
        "## L1 and concurrent learning against mrac_protected (issue 14)", "", *_laws_section(doc), "",
        "## Constrained one-step-ahead control (`osa_*`, issue 22)", "", *_one_step_lines(doc), "",
        "## Sensor noise (`noisy`, issue 22)", "", *_noisy_lines(doc), "",
        "## Feasibility: share of samples whose exact-tracking input is within the limits", "",
        *_feasibility_table(doc), "",
        "## The sweep (nMAE per state, m_dot_bypass / Q_ghx)", "",
    ]
    for ref in ("feasible", "paper"):
        for rate in ("1s", "continuous"):
            lines += [f"### {ref} reference, {rate}", "", *_sweep_summary(doc, ref, rate), ""]
    lines += [f"## mu = {doc['multiplier']:g}: every controller", ""]
    for case in doc["cases"]:
        for ref in doc["cases"][case]:
            for rate in doc["cases"][case][ref]:
                block = doc["cases"][case][ref][rate]
                lines += [f"### {case}, {ref} reference, {rate} (feasible fraction {_pct(block['feasible_fraction'])})",
                          "", *_table(doc, case, ref, rate), ""]
    if doc.get("pareto"):
        lines += ["## Tuning grid of mrac_protected (Pareto figure)", "",
                  "| Gamma | sigma | " + " | ".join(f"{c}: nMAE, travel ratio" for c in doc["pareto"][0]["cases"]) + " |",
                  "|---|---|" + "---|" * len(doc["pareto"][0]["cases"])]
        for p in doc["pareto"]:
            cells = [f"{_pair(v['nmae'])}, {_f(v['travel_ratio'])}" for v in p["cases"].values()]
            lines.append(f"| {p['gamma']:g}{' (protected)' if p['protected'] else ''} | {p['sigma']:g} | "
                         + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Figures", ""] + [f"![{f.stem}]({f.name})" for f in figures] + [""]
    path.write_text("\n".join(lines), encoding="utf-8")


def write_deploy(result: Any, out_dir: str | PathLike[str]) -> list[Path]:
    """Write a study's ``metrics.json``, figures (PNG) and ``report.md`` into ``out_dir``, atomically.

    ``result`` is a :class:`~adaptive_ies.studies.deploy.DeployResult`; the files appear in
    ``out_dir`` only when all are written (:func:`~adaptive_ies.io.atomic_folder`). Returns their paths.
    """
    from ..io import atomic_folder, write_json
    from .deploy_figures import deploy_figures

    def fill(tmp: Path) -> None:
        write_json(tmp / "metrics.json", result.metrics)
        deploy_report(result.metrics, deploy_figures(result, tmp), tmp / "report.md")

    return atomic_folder(out_dir, fill)
