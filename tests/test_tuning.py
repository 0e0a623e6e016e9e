"""The tune search: the invariance it relies on, its choice against a plain re-computation, the
trade-off curve, and the shipped tuned preset against the paper's published targets."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest

from adaptive_ies.cli import main
from adaptive_ies.models.data import load_teds_csv
from adaptive_ies.studies.study import StudyPreset, ghx_case, load_preset, run_cases
from adaptive_ies.studies.tuning import EffortLimits, TuneGrid, pareto_front, tune


def _teds_csv():
    """The real experiment (skips, or fails under CI=true, when ../shared is missing)."""
    from conftest import EXPERIMENT_CSV, require_teds

    require_teds()
    return EXPERIMENT_CSV


CASES = ("no_disturbance", "matched_disturbance")
ADAPTIVE = ("mrac", "mrac_explicit_d")
N_SHORT = 150
# The paper's published normalised MAE and CE of the adaptive controllers (spec section 4).
PAPER_NMAE = {
    ("no_disturbance", "mrac"): (1.208, 4.239), ("no_disturbance", "mrac_explicit_d"): (1.134, 2.915),
    ("matched_disturbance", "mrac"): (1.311, 4.525), ("matched_disturbance", "mrac_explicit_d"): (1.194, 3.0178),
}
PAPER_NCE = {"no_disturbance": 2.6, "matched_disturbance": 4.0}


@pytest.fixture(scope="module")
def reference():
    return load_teds_csv(_teds_csv()).reference().truncate(N_SHORT)


def _metrics(reference, gamma, q_lyap, sigma):
    """Normalised MAE and CE of the adaptive runs, simulated directly (not through tune)."""
    preset = StudyPreset("t", gamma=gamma, q_lyap=q_lyap, sigma=sigma)
    idx, res = run_cases([ghx_case(c, 1.5, preset) for c in CASES], reference, keep_trajectories=False)
    base = {c.case: res.metrics[i] for c, name, i in idx if name == "lqr_nominal"}
    out = {}
    for c, name, i in idx:
        if name in ADAPTIVE:
            m = res.metrics[i]
            out[(c.case, name)] = (m.mae / base[c.case].mae, m.ce_l1 / base[c.case].ce_l1)
    return out


def test_equal_gamma_times_q_lyap_gives_the_same_closed_loop(reference):
    """The search simulates one point per product; check that the product is all that matters."""
    a = _metrics(reference, 10.0, 1e-6, 1e-5)
    b = _metrics(reference, 100.0, 1e-7, 1e-5)
    for key in a:
        np.testing.assert_allclose(a[key][0], b[key][0], rtol=1e-6)
        np.testing.assert_allclose(a[key][1], b[key][1], rtol=1e-8)


def test_tune_picks_the_feasible_point_with_lowest_mean_nmae(reference):
    grid = TuneGrid(gammas=(1.0, 100.0), q_lyaps=(1e-6,), sigmas=(0.0, 1e-3))
    res = tune(load_teds_csv(_teds_csv()), grid, n_samples=N_SHORT, progress=False)
    # recompute every point plainly and choose by the documented rule
    scores = {}
    for g in grid.gammas:
        for s in grid.sigmas:
            m = _metrics(reference, g, 1e-6, s)
            mean_nmae = float(np.mean([v for key in m for v in m[key][0]]))
            feasible = all(m[(c, n)][1] <= PAPER_NCE[c] for c in CASES for n in ADAPTIVE)
            scores[(g, s)] = (mean_nmae, feasible)
    feasible = {k: v[0] for k, v in scores.items() if v[1]}
    expected = min(feasible, key=feasible.get)
    assert (res.best["gamma"], res.best["sigma"]) == expected
    assert res.best["objective"] == pytest.approx(feasible[expected], rel=1e-9)
    for cand in res.candidates:
        assert cand["feasible"] == scores[(cand["gamma"], cand["sigma"])][1]
    preset = res.preset()
    assert (preset.gamma, preset.sigma) == expected and "search" in preset.extra


def test_pareto_front_matches_brute_force():
    rng = np.random.default_rng(7)
    pts = [{"objective": float(a), "worst_nce_ratio": float(b)} for a, b in rng.uniform(0, 1, (60, 2))]
    front = pareto_front(pts)
    for p in pts:
        dominated = any(q["objective"] <= p["objective"] and q["worst_nce_ratio"] <= p["worst_nce_ratio"]
                        and q != p for q in pts)
        assert (p in front) == (not dominated)
    ratios = [p["worst_nce_ratio"] for p in front]
    assert ratios == sorted(ratios)
    # along the front, accepting more effort must buy lower error
    objs = [p["objective"] for p in front]
    assert objs == sorted(objs, reverse=True)


def test_shipped_tuned_preset_records_its_search_and_meets_the_paper_targets():
    doc = json.loads(resources.files("adaptive_ies").joinpath("presets").joinpath("tuned.json").read_text())
    search = doc["search"]
    for key in ("grid", "data", "objective", "constraint", "best", "pareto", "candidates"):
        assert key in search, key
    assert search["data"]["source"] == "experiment_ghx_formatted.csv" and search["data"]["synthetic"] is False
    assert search["data"]["n_samples"] == 5251
    best = search["best"]
    preset = load_preset("tuned")
    assert (preset.gamma, preset.q_lyap, preset.sigma) == (best["gamma"], best["q_lyap"], best["sigma"])
    assert best["gamma"] in search["grid"]["gammas"] and best["q_lyap"] in search["grid"]["q_lyaps"]
    for (case, name), paper in PAPER_NMAE.items():
        r = best["runs"][case][name]
        assert r["nmae"][0] <= paper[0] and r["nmae"][1] <= paper[1], (case, name)
        assert r["nce"] <= PAPER_NCE[case]
    # the best point is the feasible minimum of the recorded candidates
    feas = [c["objective"] for c in search["candidates"] if c["feasible"]]
    assert best["objective"] == min(feas)


@pytest.mark.parametrize("argv", [["--gammas", "1,x"], ["--gammas", "-1"], ["--sigmas", "-0.1"],
                                  ["--data", "missing.csv"], ["--n-samples", "1"]])
def test_tune_cli_bad_input_is_one_line(argv, tmp_path, capsys):
    out = tmp_path / "t.json"
    try:
        rc = main(["tune", *argv, "--out", str(out), "--quiet"])
    except SystemExit as exc:  # argparse's own errors exit through the parser
        rc = exc.code
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("adaptive-ies:")
    assert not out.exists()


def _travel_and_peak(reference, gamma, q_lyap, sigma):
    """Per adaptive run: travel and peak rate of each input, by hand from the simulated inputs."""
    preset = StudyPreset("t", gamma=gamma, q_lyap=q_lyap, sigma=sigma)
    idx, res = run_cases([ghx_case(c, 1.5, preset, controllers=ADAPTIVE) for c in CASES], reference)
    out = {}
    for c, name, i in idx:
        u, t = res.runs[i].u, res.runs[i].t
        du = np.abs(u[1:] - u[:-1])
        out[(c.case, name)] = (du.sum(axis=0), (du / (t[1:] - t[:-1])[:, None]).max(axis=0))
    return out


def test_tune_refuses_a_candidate_over_the_travel_limit(reference):
    grid = TuneGrid(gammas=(1.0, 100.0), q_lyaps=(1e-6,), sigmas=(0.0, 1e-3))
    data = load_teds_csv(_teds_csv())
    free = tune(data, grid, n_samples=N_SHORT, progress=False)
    hand = {(g, s): _travel_and_peak(reference, g, 1e-6, s) for g in grid.gammas for s in grid.sigmas}
    key = (free.best["gamma"], free.best["sigma"])
    cap = 0.99 * max(tr.max() for tr, _ in hand[key].values())  # the unconstrained choice travels further
    res = tune(data, grid, n_samples=N_SHORT, progress=False, limits=EffortLimits(max_travel=cap))
    by_key = {(c["gamma"], c["sigma"]): c for c in res.candidates}
    assert not by_key[key]["feasible"] and any("travel" in v for v in by_key[key]["violations"])
    for k, cand in by_key.items():
        within = all(tr.max() <= cap for tr, _ in hand[k].values())
        assert cand["feasible"] == (free_feasible(free, k) and within)
    feasible = {k: c["objective"] for k, c in by_key.items() if c["feasible"]}
    if feasible:
        assert (res.best["gamma"], res.best["sigma"]) == min(feasible, key=feasible.get)
    else:
        assert res.best is None
    assert res.to_dict()["constraint"]["max_travel"] == [cap]
    # a per-input peak-rate limit below the hand-computed PV006 peak rate of every run refuses every point
    low = 0.5 * min(pk[0] for runs in hand.values() for _, pk in runs.values())
    res = tune(data, grid, n_samples=N_SHORT, progress=False, limits=EffortLimits(max_peak_rate=[low, np.inf]))
    assert res.best is None and all("peak rate" in c["violations"][0] for c in res.candidates)


def free_feasible(result, key):
    """Whether the unconstrained search found ``key`` feasible (CE within the paper's bound)."""
    return next(c["feasible"] for c in result.candidates if (c["gamma"], c["sigma"]) == key)


def test_effort_limits_refuse_bad_values():
    from adaptive_ies.exceptions import ValidationError

    for bad in (0.0, -1.0, [1.0, float("nan")], []):
        with pytest.raises(ValidationError, match="positive number"):
            EffortLimits(max_travel=bad)
