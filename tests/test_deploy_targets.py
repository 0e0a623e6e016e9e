"""The deploy study's met/missed verdicts follow the documented thresholds (docs/deploy.md).

``deploy_targets`` turns a ``metrics.json`` document into issue 11's, 13's and 22's verdicts, and
``deploy_report`` prints them. Here a hand-made document sits just inside every threshold the docs
state, on the ``feasible`` reference at 1 s, both cases:

* (a) at every point above mu = 1 with feasible fraction 1: ``mrac_protected``'s nMAE <= 0.5 on both
  states and its travel <= 2x ``lqr_nominal``'s (at mu = 1) per input;
* (b) at every point: not diverged and nMAE <= 1 where defined;
* (d) at the points of (a): ``mrac_protected``'s MAE <= ``mpc_nominal``'s on both states;
* (e) without the disturbance, ``mpc_nominal`` and ``mpc_oracle`` ``wmae`` <= 1.2x ``optimal``'s
  where that exceeds 0.001, else <= 0.002 (issue 22); points with the disturbance are reported,
  not judged;
* (c) the whole command <= 120 s.

Each test moves one number across one threshold and expects exactly that verdict to flip, in
``metrics.json``'s targets and in the report's line. The thresholds are the docs' numbers, written
here, not read from the package's constants.
"""

from __future__ import annotations

import copy

import pytest

from adaptive_ies.studies.deploy import deploy_targets
from adaptive_ies.studies.deploy_report import _targets

VERDICTS = ("feasible_points", "all_points", "mpc_nominal", "mpc_optimal", "runtime")
CASES = ("no_disturbance", "matched_disturbance")
# the documented bounds
NMAE_FEASIBLE, TRAVEL_RATIO, NMAE_ALL, MPC_RATIO, MPC_FLOOR, LIMIT_S = 0.5, 2.0, 1.0, 1.2, 1e-3, 120.0
INSIDE, OUTSIDE = 1.0 - 1e-3, 1.0 + 1e-3  # a relative step to either side of a product bound


def _row(case, mu, controller, **kw):
    base = {"case": case, "reference": "feasible", "rate": "1s", "multiplier": mu, "controller": controller,
            "nmae": [0.2, 0.2], "mae": [0.01, 1.0], "wmae": 0.05, "wmae_ratio": 1.0, "diverged": False,
            "travel": {"PV006": 1.0, "pump": 1.0}, "feasible_fraction": 1.0, "cpu_s": 1.0}
    return {**base, **kw}


def _doc():
    """Every verdict met. mu = 1.1 has feasible fraction 1 (a point of (a) and (d)), mu = 1.5 does not.
    A paper-reference row and a 0.1 s row with failing numbers must be ignored by every target."""
    sweep = []
    for case in CASES:
        sweep.append(_row(case, 1.0, "lqr_nominal", travel={"PV006": 2.0, "pump": 4.0}))
        for mu, frac in ((1.0, 1.0), (1.1, 1.0), (1.5, 0.68)):
            # nMAE at (a)'s bound on one state, (b)'s elsewhere; travel at 2x on the valve (2 * 2.0)
            sweep.append(_row(case, mu, "mrac_protected", nmae=[NMAE_FEASIBLE, 0.3] if mu == 1.1 else [NMAE_ALL, None],
                              mae=[0.010, 1.0], travel={"PV006": 4.0 * INSIDE, "pump": 3.0}, feasible_fraction=frac))
            sweep.append(_row(case, mu, "mpc_nominal", mae=[0.011, 1.0], wmae=MPC_RATIO * 0.05 * INSIDE))
            sweep.append(_row(case, mu, "mpc_oracle", wmae=0.05))
            sweep.append(_row(case, mu, "optimal", wmae=0.05))
    sweep.append(_row("no_disturbance", 1.1, "mrac_protected", reference="paper", nmae=[9.0, 9.0], diverged=True))
    sweep.append(_row("no_disturbance", 1.1, "mpc_nominal", rate="0.1s", wmae=9.0, diverged=True))
    return {"sweep": sweep, "actuators": {"lower": [0.0, 0.15], "upper": [1.0, 0.85]},
            "data": {"n_samples": 5251, "synthetic": False}}


def _find(doc, case, mu, controller):
    (r,) = [r for r in doc["sweep"] if (r["case"], r["multiplier"], r["controller"], r["reference"], r["rate"])
            == (case, mu, controller, "feasible", "1s")]
    return r


def _verdicts(doc, elapsed_s=LIMIT_S):
    t = deploy_targets(doc, elapsed_s=elapsed_s)
    lines = _targets({"targets": t})
    # the report's verdict lines, one per target, in the order it prints them
    heads = [line for line in lines if line.startswith("- **")]
    words = {}
    for key, rule in (("feasible_points", "at every sweep point above mu = 1"), ("all_points", "at every sweep point, not"),
                      ("mpc_nominal", "mrac_protected MAE <="), ("mpc_optimal", "mpc_nominal and mpc_oracle wmae"),
                      ("runtime", "the whole deploy command")):
        (line,) = [h for h in heads if rule in h]
        words[key] = line.startswith("- **met**")
    return {k: t[k]["met"] for k in VERDICTS}, words, t


def test_every_target_is_met_just_inside_its_bounds():
    got, words, t = _verdicts(_doc())
    assert got == dict.fromkeys(VERDICTS, True) and words == got
    # (a) and (d) judge exactly the points above mu = 1 with feasible fraction 1, per case
    for key in ("feasible_points", "mpc_nominal"):
        assert [(p["case"], p["multiplier"]) for p in t[key]["points"]] == [(c, 1.1) for c in CASES]
    assert t["feasible_points"]["points"][0]["travel_ratio"] == pytest.approx({"PV006": 2.0 * INSIDE, "pump": 0.75})
    assert len(t["all_points"]["points"]) == 6  # both cases at mu = 1, 1.1, 1.5; the paper reference left out


FLIPS = [
    # (a): nMAE above 0.5 on one state, travel above 2x on one input
    ("feasible_points", lambda d: _find(d, "matched_disturbance", 1.1, "mrac_protected").update(nmae=[0.5001, 0.3])),
    ("feasible_points", lambda d: _find(d, "no_disturbance", 1.1, "mrac_protected")["travel"].update(PV006=4.0 * OUTSIDE)),
    # (b): nMAE above 1 where defined, or a diverged run (numbers otherwise fine)
    ("all_points", lambda d: _find(d, "no_disturbance", 1.5, "mrac_protected").update(nmae=[1.0001, None])),
    ("all_points", lambda d: _find(d, "matched_disturbance", 1.0, "mrac_protected").update(diverged=True)),
    # (d): mrac_protected's MAE above mpc_nominal's on one state at a point of (a)
    ("mpc_nominal", lambda d: _find(d, "no_disturbance", 1.1, "mpc_nominal").update(mae=[0.011, 0.999])),
    # (e): an MPC above 1.2x optimal without the disturbance
    ("mpc_optimal", lambda d: _find(d, "no_disturbance", 1.5, "mpc_oracle").update(wmae=MPC_RATIO * 0.05 * OUTSIDE)),
    ("mpc_optimal", lambda d: _find(d, "no_disturbance", 1.0, "mpc_nominal").update(diverged=True)),
]


@pytest.mark.parametrize("target, flip", FLIPS, ids=[f"{t}-{i}" for i, (t, _) in enumerate(FLIPS)])
def test_one_number_across_one_threshold_flips_that_verdict_only(target, flip):
    doc = _doc()
    flip(doc)
    got, words, _ = _verdicts(doc)
    want = {k: k != target for k in VERDICTS}
    assert got == want and words == want


def test_points_outside_a_targets_scope_do_not_change_it():
    """(a) and (d) judge only feasible-fraction-1 points above mu = 1, (e) only the case without the
    disturbance: failing numbers elsewhere leave their verdicts met."""
    doc = _doc()
    _find(doc, "no_disturbance", 1.5, "mrac_protected")["travel"].update(PV006=40.0)  # fraction 0.68
    _find(doc, "no_disturbance", 1.0, "mpc_nominal").update(mae=[0.0, 0.0])  # mu = 1: not a point of (d)
    _find(doc, "matched_disturbance", 1.5, "mpc_oracle").update(wmae=1.0)  # with the disturbance
    got, words, t = _verdicts(doc)
    assert got == dict.fromkeys(VERDICTS, True) and words == got
    (p,) = [p for p in t["mpc_optimal"]["points"] if (p["case"], p["multiplier"], p["controller"])
            == ("matched_disturbance", 1.5, "mpc_oracle")]
    assert not p["met"]  # reported as missed at its point, not counted in the verdict


@pytest.mark.parametrize("optimal, mpc, met", [(MPC_FLOOR, 2 * MPC_FLOOR * INSIDE, True),
                                                (MPC_FLOOR, 2 * MPC_FLOOR * OUTSIDE, False),
                                                (MPC_FLOOR * OUTSIDE, MPC_RATIO * MPC_FLOOR * OUTSIDE ** 2, False),
                                                (MPC_FLOOR * OUTSIDE, MPC_RATIO * MPC_FLOOR, True)])
def test_mpc_target_uses_the_absolute_floor_where_optimal_is_below_it(optimal, mpc, met):
    """Where optimal's wmae is at most 0.001 the bound is 0.002 absolute; above it, 1.2x optimal's
    (so 0.0012 misses just above the floor although it is under 0.002)."""
    doc = _doc()
    _find(doc, "no_disturbance", 1.5, "optimal").update(wmae=optimal)
    _find(doc, "no_disturbance", 1.5, "mpc_nominal").update(wmae=mpc)
    _find(doc, "no_disturbance", 1.5, "mpc_oracle").update(wmae=min(mpc, optimal))
    got, words, _ = _verdicts(doc)
    assert got["mpc_optimal"] is met and words["mpc_optimal"] is met
    assert all(got[k] for k in VERDICTS if k != "mpc_optimal")


@pytest.mark.parametrize("seconds, met", [(LIMIT_S, True), (LIMIT_S + 0.01, False)])
def test_runtime_target_is_the_documented_120_s(seconds, met):
    got, words, t = _verdicts(copy.deepcopy(_doc()), elapsed_s=seconds)
    assert got["runtime"] is met and words["runtime"] is met
    assert t["runtime"]["limit_s"] == LIMIT_S
    assert all(got[k] for k in VERDICTS if k != "runtime")
