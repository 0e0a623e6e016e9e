"""``adaptive-ies check``: design checks, the paper's Assumptions 1-4, and feasibility within the actuators' limits."""

from __future__ import annotations

import argparse
import json

from .args import input_file, real, refuse_given

from ..control.design import check_assumptions
from ..control.feasibility import FeasibilityReport, feasibility
from ..control.lqr import LQRTracker
from ..laws.registry import LAWS
from ..models.actuators import Actuators, ghx_actuators
from ..models.linear import ghx_model
from ..models.plant import perturb


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``check`` sub-command."""
    p = sub.add_parser("check", help="controllability, stability, the paper's assumptions and feasibility within the "
                       "actuators' limits, for the GHX or a scenario",
                       description="Print the design checks: controllability matrix (rank, singular values, condition "
                       "number), the reference model's poles, Lambda = B_r^-1 B and Assumptions 1-4 with their numbers; "
                       "for an L1 controller, the L1-norm design condition ||G||_L1 L < 1; "
                       "then the feasibility of the task: the input that makes the plant follow the reference exactly, "
                       "and the share of the samples where it leaves the actuators' range.")
    p.add_argument("scenario", nargs="?", type=input_file(suffixes=(".toml",)),
                   help="scenario TOML file (default: the built-in GHX study)")
    # the GHX-only flags default to None so that one given beside a scenario file can be refused
    p.add_argument("--multiplier", type=real(0.0, 100.0, strict_min=True), default=None,
                   help="GHX only: multiplier mu of the paper's perturbation (default 1.5)")
    p.add_argument("--Q", type=real(0.0, strict_min=True), default=None,
                   help="GHX only: LQR state weight (times I; default 10)")
    p.add_argument("--R", type=real(0.0, strict_min=True), default=None,
                   help="GHX only: LQR input weight (times I; default 1000)")
    p.add_argument("--data", type=input_file(suffixes=(".csv",)),
                   help="GHX only: TEDS-format CSV for the reference of the feasibility check "
                   "(default: the embedded synthetic experiment)")
    p.add_argument("--no-feasibility", action="store_true", help="skip the feasibility check")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=run)


def _ghx_feasibility(nominal, perturbed, mu: float, data: str | None) -> tuple[list[FeasibilityReport], list[FeasibilityReport]]:
    from ..models.data import load_teds_csv, synthetic_experiment
    from ..studies.references import feasible_reference

    exp = load_teds_csv(data) if data else synthetic_experiment()
    label = "embedded synthetic experiment" if exp.synthetic else exp.label()
    paper = exp.reference()
    act = ghx_actuators()
    feasible = feasible_reference(paper, nominal, act)
    lim = "PV006 in [0, 1], pump in [0.15, 0.85] kg/s"
    nom = [feasibility(nominal, paper, act, title=f"Exact tracking of the paper reference ({label}) on the nominal "
                       f"model, {lim}")]
    pert = [feasibility(perturbed, paper, act, title=f"Exact tracking of the paper reference ({label}) on the "
                        f"perturbed plant (mu = {mu:g}), {lim}"),
            feasibility(perturbed, feasible, act, title=f"Exact tracking of the 'feasible' reference (nominal model "
                        f"driven by the measured inputs squeezed into the middle 40 % of each range) on the perturbed "
                        f"plant (mu = {mu:g})")]
    return nom, pert


GHX_DEFAULTS = {"multiplier": 1.5, "Q": 10.0, "R": 1000.0, "data": None}


def run(args: argparse.Namespace) -> int:
    """Run the checks and print the report(s)."""
    reports, feas, conditions, law_checks = [], [], [], []
    if args.scenario:
        refuse_given(args, tuple(GHX_DEFAULTS), "a scenario file's plant, controller and reference are in the file")
    for key, value in GHX_DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.scenario:
        from ..studies.scenario import load_scenario

        sc = load_scenario(args.scenario)
        A_h = sc.controller.reference.A_m
        reports.append(check_assumptions(
            sc.plant.model, sc.nominal, A_h, plant_basis_names=sc.plant.basis.names if sc.plant.has_nonlinearity else None,
            controller_basis_names=sc.controller.basis.names, title=f"Design checks: {sc.name}"))
        items: list[FeasibilityReport] = []
        if not args.no_feasibility and sc.has_state_reference:
            act = sc.actuators
            note = ""
            if act is None:
                act, note = Actuators.unlimited(sc.nominal.n_inputs), " (no [actuators] table: no limits)"
            items.append(feasibility(sc.plant, sc.reference, act,
                                     title=f"Exact tracking of the reference ({sc.source}) on the plant{note}"))
        feas.append(items)
        for law in LAWS:  # the added laws' own design checks (a failed one raises DesignError) and conditions
            design = law.design(sc.controller)
            if design is None:
                continue
            if law.condition is not None:
                conditions.append(law.condition(design))
            if law.check is not None:
                law.check(design, sc.controller, sc.actuators)
                law_checks.append(f"{law.title}: its design checks pass")
    else:
        nominal = ghx_model()
        tracker = LQRTracker(nominal, args.Q, args.R)
        perturbed = perturb(nominal, args.multiplier)
        reports.append(check_assumptions(nominal, nominal, tracker.A_h,
                                         title=f"GHX nominal model under LQR (Q = {args.Q:g} I, R = {args.R:g} I)"))
        reports.append(check_assumptions(perturbed, nominal, tracker.A_h,
                                         title=f"GHX perturbed plant, mu = {args.multiplier:g} (paper's entries)"))
        if args.no_feasibility:
            feas = [[], []]
        else:
            feas = list(_ghx_feasibility(nominal, perturbed, args.multiplier, args.data))
    if args.json:
        docs = []
        for r, items in zip(reports, feas):
            d = r.to_dict()
            d["feasibility"] = [f.to_dict() for f in items]
            docs.append(d)
        if law_checks:
            docs[0]["law_checks"] = law_checks
        for key, _, record in conditions:
            docs[0][key] = record
        print(json.dumps(docs, indent=2))
    else:
        blocks = []
        for r, items in zip(reports, feas):
            blocks.append("\n\n".join([r.to_text()] + [f.summary() for f in items]))
        blocks += [f"{title}: {record['message']}" for _, title, record in conditions] + law_checks
        print("\n\n".join(blocks))
    return 0
