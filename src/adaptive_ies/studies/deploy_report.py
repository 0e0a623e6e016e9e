"""``report.md`` of the deployment study: what is deployable, what is infeasible and why, in plain words.

Every number in the report is read from the ``metrics.json`` document, so the two always agree.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any

__all__ = ["deploy_report", "write_deploy"]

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
    out = [f"Targets of issue 11 (item 6) and issue 13, {t['applies_to']}"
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
    if "runtime" in t:
        r = t["runtime"]
        out.append(f"- **{'met' if r['met'] else 'missed'}**: {r['rule']}: {r['seconds']:.1f} s ({r['note']}).")
    return out


def _sweep_summary(doc: dict[str, Any], ref: str, rate: str) -> list[str]:
    rows = [r for r in doc["sweep"] if r["reference"] == ref and r["rate"] == rate]
    names = [n for n in ("lqr_perturbed", "mrac", "mrac_protected", "mpc_nominal", "mpc_oracle")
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
           f"{PAPER_MAE['lqr_perturbed'][0]} / {PAPER_MAE['lqr_perturbed'][1]}). At mu = 1.5 no controller does "
           "better than the clipped LQR by more than a few per cent on this reference (tables below): the limits, "
           "not the controller, set the error."), ""]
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
    if wins:
        out.append("")
        case, mu = max(wins, key=lambda w: (w[1] > 1.0, w[0] == "no_disturbance", w[1]))
        a, b = (sweep[(case, "feasible", "1s", mu, n)]["mae"] for n in ("mrac_protected", "mpc_nominal"))
        out.append(f"**The MPC a designer could build (`mpc_nominal`, offset-free, nominal model) beats `mrac_protected`** "
                   f"wherever both track: at {case}, mu = {mu:g} its MAE is {_pair(b, 3)} against {_pair(a, 3)} "
                   f"({a[0] / b[0]:.0f}x and {a[1] / b[1]:.0f}x smaller), at about "
                   f"{_cost_ratio(doc, case, mu):.0f}x the computing cost per step.")
    out.append("")
    above = [m for m in mus if m > max(nd, default=1.0)]
    if above:
        mu = above[0]
        lqr = sweep.get(("no_disturbance", "feasible", "1s", mu, "lqr_perturbed")) or {}
        oracle = sweep.get(("no_disturbance", "feasible", "1s", 1.5, "mpc_oracle")) or {}
        out.append(f"**Above that the feasible reference is lost as well.** At mu = {mu:g} exact tracking needs an "
                   f"out-of-range input in {_pct(1 - feas[('no_disturbance', 'feasible', mu)])} of the samples; once the "
                   "valve has saturated there, the perturbed plant (extra heating, D[1] x mu) drifts to where the "
                   "inputs sit at their lower limits and does not come back while the reference stays where it is: "
                   f"the clipped LQR's MAE is {_pair(lqr.get('mae'), 3)}, and at mu = 1.5 even the MPC with the true "
                   f"model has nMAE {_pair(oracle.get('nmae'))}. A feasible fraction below 1 is enough to lose the "
                   "task: the share of feasible samples does not measure how recoverable it is.")
        out.append("")
    m1 = c["no_disturbance"]["paper"]["1s"]["controllers"]["mrac"]
    valve = next(iter(m1["inputs"]))
    worse = all(v is not None and v > 1 for v in m1["nmae"])
    out.append("**The unprotected tuned MRAC (clipped) is not what to deploy.** With Gamma Q_lyap = "
               f"{doc['preset']['gamma'] * doc['preset']['q_lyap']:.3g} on the paper reference at 1 s it holds "
               f"{valve} at a limit {_pct(m1['inputs'][valve]['time_at_limit'])} of the time, and its nMAE is "
               f"{_pair(m1['nmae'])}" + (" (worse than the clipped LQR)" if worse else "") + ". Without the limits "
               "(issue 11) it asks for inputs far outside the range and needs about 100 Hz.")
    out.append("")
    out.append("**Matched disturbance and actuator travel.** Cancelling `B_r theta_lr sin(x)` needs an input that "
               "follows sin(Q_ghx), with Q_ghx in kW: it oscillates whenever Q_ghx moves by a few kW, so any "
               "controller that cancels it travels far more than the LQR on the nominal plant (see the travel "
               "columns of `mpc_oracle` and `mrac_protected`); a travel bound of 2x is out of reach there by "
               "construction, not by tuning.")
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
        f"{doc['protected']}. MPCs: horizon {doc['mpc']['horizon']} samples, 1 s, hard magnitude and rate limits; "
        f"**at the 1 s rate only** (a sampled-data design), at mu = {', '.join(f'{m:g}' for m in doc['mpc']['multipliers'])}. "
        f"nMAE = MAE / MAE of the clipped `lqr_perturbed` (same case, reference, rate, mu); '-' where that divisor is "
        f"below {doc['nmae_zero_divisor']:g} of the reference's range (an exact tracker)."), "",
        "## In plain words", "", *_plain_words(doc), "",
        "## Targets", "", *_targets(doc), "",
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
