"""The cross-validated figures of docs/identification.md, recomputed on all 80 shared runs.

The page states, for 5-fold whole-run cross-validation of the refined model with the two measured
temperatures (the configuration of ``benchmarks/bench_identify.py``: 200 ensemble members per fold,
100 band draws, seed 0): the mean held-out MAE, the inflation ``c`` chosen on all folds and its
range when each fold's is chosen on the other four, the pooled coverage of the leave-one-fold-out
95 % band, its per-run range and the runs below 85 %. This test runs that cross-validation and
reads each figure from the page, so the page cannot drift from the code. The small-configuration
test in ``tests/test_identification_claims.py`` checks the coverage computation itself against an
independent one; here each fold's inflation is also re-chosen from the fold coverages (pooled over
the other folds, log-linear interpolation to 95 %) without the package's chooser.

The cross-validation costs minutes of CPU, so outside CI it runs only with
``ADAPTIVE_IES_LONG=1``. The data come from aims-umich/TEDS_DT_AL (../shared/data/teds beside
the checkout, see its README).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from adaptive_ies.models.calibration import cross_validate
from adaptive_ies.models.data import load_teds_csv
from adaptive_ies.models.output_error import OutputErrorOptions
from conftest import TEDS_DIR, require_teds

W = ("T_pump_in", "T_heater_out")
PAGE = Path(__file__).resolve().parents[1] / "docs" / "identification.md"

pytestmark = pytest.mark.skipif(
    os.environ.get("CI", "").lower() != "true" and os.environ.get("ADAPTIVE_IES_LONG") != "1",
    reason="the 80-run cross-validation takes minutes: it runs in CI, or set ADAPTIVE_IES_LONG=1",
)


def _page() -> dict[str, object]:
    """The figures as docs/identification.md writes them."""
    text = " ".join(PAGE.read_text().split())
    mae = re.search(r"refined on simulation error \(A, B, E, D\) \| \*\*([\d.]+) kg/s\*\* \| \*\*([\d.]+) kW\*\*",
                    text)
    cal = re.search(r"95 % pooled is \*\*c = ([\d.]+)\*\* \(per fold, chosen on the other four: ([\d.]+)-([\d.]+)\)"
                    r".*?band covers \*\*([\d.]+) %\*\* of the held-out samples.*?per run it ranges from (\d+) % to "
                    r"(\d+) % \(runs ([\d, ]+) below 85 %\)", text)
    assert mae and cal, "docs/identification.md no longer states the cross-validated figures in the expected words"
    return {"mae": (float(mae[1]), float(mae[2])), "c": float(cal[1]), "c_range": (float(cal[2]), float(cal[3])),
            "coverage": float(cal[4]) / 100, "per_run": (int(cal[5]) / 100, int(cal[6]) / 100),
            "below": [int(v) for v in cal[7].split(",")]}


def _chosen(inflations: np.ndarray, pooled: np.ndarray, target: float = 0.95) -> float:
    """The smallest factor whose coverage reaches ``target``, interpolated in log(c)."""
    cov = np.maximum.accumulate(pooled)
    j = int(np.argmax(cov >= target))
    lo, hi = np.log(inflations[j - 1]), np.log(inflations[j])
    return float(np.exp(lo + (target - cov[j - 1]) / (cov[j] - cov[j - 1]) * (hi - lo)))


def test_cross_validated_figures_equal_those_of_the_docs():
    require_teds()
    page = _page()
    runs = [load_teds_csv(TEDS_DIR / "simulated_runs" / f"ghx_run{i}.csv", exogenous=W) for i in range(80)]
    cv = cross_validate(runs, 0, folds=5, n_models=200, exogenous=W, refine=OutputErrorOptions(start="measured"),
                        band_samples=100)
    # the MAE to the page's three digits
    np.testing.assert_allclose(cv.mean_mae, page["mae"], rtol=5e-3)
    # the pooled leave-one-fold-out coverage to the page's 0.1 %
    coverage = np.array([r.coverage for r in cv.runs])
    assert abs(coverage.mean() - page["coverage"]) <= 5e-4
    assert abs(coverage.min() - page["per_run"][0]) <= 5e-3 and abs(coverage.max() - page["per_run"][1]) <= 5e-3
    assert sorted(np.flatnonzero(coverage < 0.85).tolist()) == page["below"]
    # each fold's factor, re-chosen from the other folds' coverage curves (all folds hold 16 runs)
    folds = sorted({r.fold for r in cv.runs})
    assert len(folds) == 5
    for f in folds:
        pooled = np.delete(cv.coverage, f, axis=0).mean(axis=0)
        c_f = _chosen(cv.inflations, pooled)
        for r in cv.runs:
            if r.fold == f:
                assert r.inflation == pytest.approx(c_f, rel=1e-9)
    per_fold = sorted({round(r.inflation, 6) for r in cv.runs})
    assert page["c_range"][0] - 0.05 <= per_fold[0] and per_fold[-1] <= page["c_range"][1] + 0.05
    assert cv.inflation == pytest.approx(_chosen(cv.inflations, cv.coverage.mean(axis=0)), rel=1e-9)
    assert abs(cv.inflation - page["c"]) <= 0.05
