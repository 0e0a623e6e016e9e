"""The paper's tables (ours beside the paper's) and the study's ``report.md``.

Table 3 of the paper holds the normalised MAE and ITAE of each state; Table 4 the computing time
and control effort. Both are laid out as in the paper, with our value and the paper's side by side.
"""

from __future__ import annotations

import csv
import io
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from ..io import write_text

__all__ = ["PAPER", "actuator_lines", "table3_rows", "table4_rows", "study_tables", "markdown_table", "write_report"]

STATES = ("m_dot_bypass", "Q_ghx")
UNITS = ("kg/s", "kW")

#: The paper's published numbers (spec section 4): per case, per controller.
PAPER: dict[str, Any] = {
    "nmae": {
        "no_disturbance": {"lqr_perturbed": (3.0326, 4.309), "mrac": (1.208, 4.239), "mrac_explicit_d": (1.134, 2.915)},
        "matched_disturbance": {"lqr_perturbed": (3.0313, 6.0409), "mrac": (1.311, 4.525),
                                "mrac_explicit_d": (1.194, 3.0178)},
    },
    "nitae": {
        "no_disturbance": {"lqr_perturbed": (4.737, 6.100), "mrac": (1.421, 5.857), "mrac_explicit_d": (1.202, 3.844)},
        "matched_disturbance": {"lqr_perturbed": (3.858, 8.788), "mrac": (1.641, 6.254),
                                "mrac_explicit_d": (1.362, 3.989)},
    },
    "mae": {
        "no_disturbance": {"lqr_nominal": (0.0484, 2.0617), "lqr_perturbed": (0.147, 8.885)},
        "matched_disturbance": {"lqr_nominal": (0.0484, 2.0617), "lqr_perturbed": (0.1466, 12.455)},
    },
    "cpu_s": {
        "no_disturbance": {"lqr_perturbed": 1.1, "mrac": 3.9, "mrac_explicit_d": 4.7},
        "matched_disturbance": {"lqr_perturbed": 1.4, "mrac": 4.8, "mrac_explicit_d": 6.0},
    },
    "nce_adaptive": {"no_disturbance": 2.6, "matched_disturbance": 4.0},
    "worst_cpu_s_per_physical_s": 0.0011,
}

COLUMNS = ("lqr_perturbed", "mrac", "mrac_explicit_d")
COLUMN_TITLES = {"lqr_nominal": "LQR (nominal)", "lqr_perturbed": "LQR (x)", "mrac": "LQR (x) + AC",
                 "mrac_explicit_d": "+ AC, explicit D"}
CASE_TITLES = {"no_disturbance": "no matched disturbance", "matched_disturbance": "with matched disturbance"}


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "diverged"
    if isinstance(v, str):
        return v
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"


def _ctrl(doc: dict[str, Any], case: str, name: str) -> dict[str, Any]:
    return doc["cases"][case]["controllers"][name]


def _value(m: dict[str, Any], key: str, j: int | None = None) -> Any:
    if m.get("diverged"):
        return None
    v = m.get(key)
    return v if j is None or v is None else v[j]


def table3_rows(doc: dict[str, Any]) -> list[list[str]]:
    """Paper's Table 3: normalised MAE/ITAE per state; ``ours / paper`` for each case and controller.

    Returns
    -------
    list of rows
        The first row is the header.
    """
    header = ["state", "metric"]
    for case in doc["cases"]:
        for name in COLUMNS:
            header += [f"{COLUMN_TITLES[name]}, {CASE_TITLES[case]}: ours", "paper"]
    rows = [header]
    for j, state in enumerate(STATES):
        for key, title in (("nmae", "MAE"), ("nitae", "ITAE")):
            row = [state, title]
            for case in doc["cases"]:
                for name in COLUMNS:
                    row += [_fmt(_value(_ctrl(doc, case, name), key, j)), _fmt(PAPER[key][case][name][j])]
            rows.append(row)
    return rows


def table4_rows(doc: dict[str, Any]) -> list[list[str]]:
    """Paper's Table 4 (and the text around it): raw MAE, control effort and CPU time, ours beside the paper's."""
    rows = [["case", "controller", "MAE m_dot_bypass [kg/s]: ours", "paper", "MAE Q_ghx [kW]: ours", "paper",
             "normalised CE: ours", "paper", "CPU s per trajectory: ours", "paper", "CPU s per simulated s: ours"]]
    for case in doc["cases"]:
        for name in ("lqr_nominal", *COLUMNS):
            m = _ctrl(doc, case, name)
            pm = PAPER["mae"][case].get(name, (None, None))
            pce = {"lqr_nominal": "1", "lqr_perturbed": "-"}.get(name, f"about {PAPER['nce_adaptive'][case]}")
            rows.append([
                CASE_TITLES[case], COLUMN_TITLES[name],
                _fmt(_value(m, "mae", 0)), _fmt(pm[0]) if pm[0] is not None else "-",
                _fmt(_value(m, "mae", 1)), _fmt(pm[1]) if pm[1] is not None else "-",
                _fmt(_value(m, "nce")), pce,
                _fmt(m.get("cpu_s"), 3), _fmt(PAPER["cpu_s"][case].get(name)) if name in PAPER["cpu_s"][case] else "-",
                _fmt(m.get("cpu_s_per_physical_s"), 3),
            ])
    return rows


def markdown_table(rows: list[list[str]]) -> str:
    """A GitHub Markdown table of ``rows`` (first row: header)."""
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(out) + "\n"


def _csv_text(rows: list[list[str]]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def study_tables(doc: dict[str, Any], out_dir: str | PathLike[str]) -> dict[str, str]:
    """Write ``table3.csv/.md`` and ``table4.csv/.md``; returns ``{name: markdown}``."""
    out = Path(out_dir)
    tables = {"table3": table3_rows(doc), "table4": table4_rows(doc)}
    md = {}
    for name, rows in tables.items():
        write_text(out / f"{name}.csv", _csv_text(rows))
        md[name] = markdown_table(rows)
        write_text(out / f"{name}.md", md[name])
    return md


def _pair(v: Any) -> str:
    return "diverged" if v is None else f"({_fmt(v[0])}, {_fmt(v[1])})"


def _closeness(ours: Any, paper: tuple[float, float], tol: float = 0.25) -> str:
    """Which raw errors are within ``tol`` (relative) of the paper's, in words."""
    if ours is None:
        return ""
    close = [abs(ours[j] / paper[j] - 1.0) <= tol for j in range(2)]
    if all(close):
        return f"both raw errors are within {tol:.0%} of the paper's; "
    if any(close):
        return (f"the raw {STATES[close.index(True)]} error is within {tol:.0%} of the paper's, the "
                f"{STATES[close.index(False)]} error is not; ")
    return f"neither raw error is within {tol:.0%} of the paper's; "


def _findings(doc: dict[str, Any]) -> list[str]:
    """Plain-words comparison with the paper, computed from the numbers."""
    cases = doc["cases"]
    lines = []
    nom = _ctrl(doc, "no_disturbance", "lqr_nominal")
    lines.append(
        f"- **Nominal baseline.** LQR on the nominal model tracks the filtered reference with MAE "
        f"{_pair(nom['mae'])} (kg/s, kW); the paper reports (0.0484, 2.0617). Every normalised number "
        "divides by this baseline, so a smaller baseline inflates our normalised values."
    )
    meas = doc.get("notes", {}).get("error_against_measured_states", {})
    if "no_disturbance/lqr_nominal" in meas:
        lines.append(
            "- **Against the raw measurements.** Measured against the raw (unfiltered) states instead of the "
            f"Savitzky–Golay reference, the nominal LQR's MAE is {_pair(meas['no_disturbance/lqr_nominal']['mae'])}, "
            "so part of the paper's larger baseline may come from measuring against noisier data; spec section 4 "
            "defines the error against x_ref, which is what every table here uses."
        )
    for case in cases:
        pert = _ctrl(doc, case, "lqr_perturbed")
        paper = PAPER["mae"][case]["lqr_perturbed"]
        lines.append(
            f"- **LQR on the perturbed plant, {CASE_TITLES[case]}.** Raw MAE {_pair(_value(pert, 'mae'))} against "
            f"the paper's ({paper[0]}, {paper[1]}): "
            + _closeness(_value(pert, "mae"), paper)
            + f"normalised {_pair(_value(pert, 'nmae'))} against the paper's "
            f"({PAPER['nmae'][case]['lqr_perturbed'][0]}, {PAPER['nmae'][case]['lqr_perturbed'][1]})."
        )
    cap = doc.get("notes", {}).get("theta_lr_1.5", {})
    if cap.get("lqr_perturbed"):
        lines.append(
            "- **theta_lr = 1.5 (the paper's figure caption).** LQR on the perturbed plant then has raw MAE "
            f"{_pair(_value(cap['lqr_perturbed'], 'mae'))}, against the paper's table value (0.1466, 12.455) "
            "for its matched-disturbance case; the study itself keeps theta_lr = I (spec section 4)."
        )
    for case in cases:
        for name in ("mrac", "mrac_explicit_d"):
            m = _ctrl(doc, case, name)
            pm = PAPER["nmae"][case][name]
            nm = _value(m, "nmae")
            if nm is None:
                lines.append(f"- **{COLUMN_TITLES[name]}, {CASE_TITLES[case]}:** diverged with this preset.")
                continue
            better = [nm[j] <= pm[j] for j in range(2)]
            ce_ok = m["nce"] is not None and m["nce"] <= PAPER["nce_adaptive"][case]
            verdict = ("no worse than the paper on both states" if all(better) else
                       "worse than the paper on " + " and ".join(s for s, b in zip(STATES, better) if not b))
            lines.append(
                f"- **{COLUMN_TITLES[name]}, {CASE_TITLES[case]}.** Normalised MAE {_pair(nm)} vs the paper's "
                f"({pm[0]}, {pm[1]}): {verdict}; normalised CE {_fmt(m['nce'])} "
                f"({'within' if ce_ok else 'above'} the paper's about {PAPER['nce_adaptive'][case]})."
            )
    worst = max((_ctrl(doc, c, n).get("cpu_s_per_physical_s") or 0.0) for c in cases for n in COLUMNS)
    lines.append(
        f"- **Computing time.** Worst {worst:.3g} CPU s per simulated second (runs are integrated in batches and a "
        f"batch's CPU time is shared equally among its runs); the paper reports at worst "
        f"{PAPER['worst_cpu_s_per_physical_s']} on its own machine."
    )
    return lines


def actuator_lines(doc: dict[str, Any]) -> list[str]:
    """Issue 22 item 5: per controller shown, the share of samples whose input leaves the GHX range.

    Read from each controller's ``actuators`` block (``fraction_outside``, overall and per input);
    the sentence after the table says which runs stay within the range, from those numbers.
    """
    lines = ["The paper's study does not limit the inputs. Share of the samples whose input lies outside the GHX "
             "actuators' range (`ghx_actuators()`: PV006 in [0, 1], pump in [0.15, 0.85] kg/s; the pump's range is "
             "an assumption), per controller shown:", "",
             "| case | controller | any input outside | per input |", "|---|---|---|---|"]
    inside, outside = [], []
    for case in doc["cases"]:
        for name in ("lqr_nominal", *COLUMNS):
            m = doc["cases"][case]["controllers"].get(name)
            if not m or "actuators" not in m or "fraction_outside" not in m["actuators"]:
                continue
            a = m["actuators"]
            share = float(a["fraction_outside"])
            per = ", ".join(f"{k} {100 * float(v['fraction_outside']):.1f} %" for k, v in a["inputs"].items())
            lines.append(f"| {CASE_TITLES[case]} | {COLUMN_TITLES[name]} | {100 * share:.1f} % | {per} |")
            (inside if share == 0.0 else outside).append(f"{COLUMN_TITLES[name]} ({CASE_TITLES[case]})")
    lines.append("")
    if outside and not inside:
        lines.append("Every run shown asks for inputs the GHX cannot apply in part of the run: none of them is "
                     "deployable as it stands.")
    elif outside:
        lines.append("Within the range throughout: " + ", ".join(inside) + ". Outside it in part of the run: "
                     + ", ".join(outside) + ".")
    elif inside:
        lines.append("Every run shown stays within the GHX actuators' range.")
    lines.append("For what is deployable behind the actuators (clipped inputs, rate limits, the physical limit of "
                 "tracking, and the controller to deploy per case and mu) run `adaptive-ies deploy` "
                 "(docs/deploy.md).")
    return lines


def write_report(result: Any, tables: dict[str, str], figures: dict[str, str], path: str | PathLike[str]) -> Path:
    """Write ``report.md``: data source, preset, findings, tables and figures.

    Parameters
    ----------
    result : StudyResult
        From :func:`adaptive_ies.studies.reproduce.run_study`.
    tables : dict
        ``{name: markdown}`` from :func:`study_tables`.
    figures : dict
        ``{caption: file name}`` of the PNG files, relative to the report.
    """
    doc = result.metrics
    data = doc["data"]
    synth = " — **SYNTHETIC DATA**, not the TEDS measurement" if data["synthetic"] else ""
    hp = doc["hyperparameters"]
    parts = [
        f"# Reproduction of the paper's GHX study{' (synthetic data)' if data['synthetic'] else ''}\n",
        f"- Data: {data['source']}{synth}; {data['n_samples']} samples at {data['dt']:g} s.",
        f"- Preset: `{doc['preset']}` (Q = {hp['Q']:g} I, R = {hp['R']:g} I, Gamma = {hp['gamma']:g} I, "
        f"Q_lyap = {hp['q_lyap']:g} I, sigma = {hp['sigma']:g} 1/s); multiplier mu = {doc['multiplier']}.",
        "- Definitions (spec section 4): errors against the Savitzky–Golay reference x_ref at the samples; "
        "normalised values divide by LQR on the nominal model; CE = trapezoid of ||u||_1.",
        "",
        "## Where we agree with the paper and where we differ\n",
    ]
    if data["synthetic"]:
        parts.append("The data are synthetic, so the paper's numbers are shown for orientation only.\n")
    parts += _findings(doc)
    parts += ["", "## The inputs against the GHX actuators\n", *actuator_lines(doc)]
    parts += ["", "## Table 3: normalised MAE and ITAE (ours / paper)\n", tables["table3"],
              "## Table 4: raw MAE, control effort and computing time\n", tables["table4"],
              "## Figures\n"]
    diverged = [r for r in doc["sweep"] if r.get("diverged")]
    if diverged:
        parts.append(f"{len(diverged)} sweep point(s) diverged; they are drawn as crosses at the top of Fig. 4.\n")
    for caption, name in figures.items():
        parts += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    return write_text(path, "\n".join(parts) + "\n")
