"""Identification's figures against an independent computation on the shared TEDS data.

The package's SINDyC fit, its held-out open-loop MAE and its band coverage are recomputed here
without its code: the library ``[1, x, u, w]`` of the Savitzky-Golay-smoothed states (scipy,
window 501, order 2, ``mode="interp"``) against their centred differences (``np.gradient``, what
pysindy's ``FiniteDifference`` computes), solved by ``np.linalg.lstsq`` with the STLSQ threshold
applied once and the kept terms refit (pysindy's ``unbias``); the prediction by the exact
zero-order-hold discretization (one ``scipy.linalg.expm`` of the augmented matrix) and a plain
recursion; the band by drawing the coefficients as the docs say (eigen-decomposition of the
covariance, standard normal draws from the seeded generator) and numpy's quantiles.

The claims (README "Identification from data", docs/identification.md): with the two measured
temperatures as exogenous inputs the model predicts held-out runs better than without them and
better than the paper's published matrices; on the real experiment, identified from it alone,
the in-sample MAE is 0.0338 kg/s and 14.6 kW with the temperatures, 0.147 kg/s and 45.3 kW without,
against 0.0987 kg/s and 33.2 kW for the paper's matrices.

The data come from aims-umich/TEDS_DT_AL (../shared/data/teds beside the checkout, see its
README); outside CI the tests skip without them, in CI their absence fails (tests/conftest.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.signal import savgol_filter

from adaptive_ies.models.coefficients import CoefficientGaussian, coefficient_names
from adaptive_ies.models.data import load_teds_csv
from adaptive_ies.models.identification import fit_sindyc, validate
from adaptive_ies.models.linear import ghx_model
from conftest import EXPERIMENT_CSV, TEDS_DIR, require_teds

W = ("T_pump_in", "T_heater_out")
THRESHOLD = 1e-6  # SINDyCOptions' default STLSQ threshold
# the paper's GHX matrices (spec section 2), written out rather than read from the package
PAPER_A = np.array([[-1.27006037e-03, 0.0], [-1.67511974e00, -4.89615042e-03]])
PAPER_B = np.array([[-0.00083076, 0.00462962], [0.51405729, 0.57604899]])
PAPER_D = np.array([-0.0022987, 0.68611759])


def _runs(idx, exogenous=W):
    require_teds()
    return [load_teds_csv(TEDS_DIR / "simulated_runs" / f"ghx_run{i}.csv", exogenous=exogenous) for i in idx]


def _lstsq_fit(runs, exogenous=True):
    """``(A, B, E, D)`` of ``dx/dt = A x + B u + E w + D`` by least squares over the stacked runs,
    the threshold applied to the full fit and the kept terms refit, one state at a time."""
    rows, ders = [], []
    for e in runs:
        xs = savgol_filter(e.x, 501, 2, axis=0, mode="interp")
        rows.append(np.column_stack([np.ones(e.t.size), xs, e.u] + ([e.w] if exogenous else [])))
        ders.append(np.gradient(xs, e.t, axis=0, edge_order=2))
    theta, dx = np.vstack(rows), np.vstack(ders)
    coef = np.linalg.lstsq(theta, dx, rcond=None)[0]
    for j in range(dx.shape[1]):
        keep = np.abs(coef[:, j]) >= THRESHOLD
        coef[:, j] = 0.0
        coef[keep, j] = np.linalg.lstsq(theta[:, keep], dx[:, j], rcond=None)[0]
    n, m = runs[0].x.shape[1], runs[0].u.shape[1]
    C = coef.T
    return C[:, 1:1 + n], C[:, 1 + n:1 + n + m], C[:, 1 + n + m:], C[:, 0]


def _zoh_many(A, B, E, D, e, x0):
    """Open-loop predictions of a stack of models (leading axis), the inputs held over each sample:
    ``x[k+1] = Ad x[k] + Gd [u; w; 1]`` with ``[Ad, Gd]`` from the exponential of ``[[A, G], [0, 0]] dt``."""
    count, n = A.shape[0], A.shape[1]
    G = np.concatenate([B, E, D[:, :, None]], axis=2)
    M = np.zeros((count, n + G.shape[2], n + G.shape[2]))
    M[:, :n, :n], M[:, :n, n:] = A, G
    Phi = np.array([expm(Mi * (e.t[1] - e.t[0])) for Mi in M])
    Ad, Gd = Phi[:, :n, :n], Phi[:, :n, n:]
    v = np.column_stack([e.u] + ([e.w] if E.shape[2] else []) + [np.ones(e.t.size)])
    x = np.empty((count, e.t.size, n))
    x[:, 0] = x0
    for j in range(e.t.size - 1):
        x[:, j + 1] = np.einsum("kij,kj->ki", Ad, x[:, j]) + Gd @ v[j]
    return x


def _zoh(A, B, E, D, e, x0):
    """:func:`_zoh_many` of one model."""
    return _zoh_many(*(np.asarray(v, float)[None] for v in (A, B, E, D)), e, x0)[0]


@pytest.fixture(scope="module")
def held_out():
    """Runs 0-7 fit, runs 8 and 9 held out (noise-free simulated runs: predictions start at the
    first measured state)."""
    runs = _runs(range(10))
    return runs[:8], runs[8:]


def test_sindyc_fit_with_temperatures_is_the_least_squares_fit(held_out):
    train, _ = held_out
    got = fit_sindyc(train, exogenous=W).model
    A, B, E, D = _lstsq_fit(train)
    for name, a, b in (("A", got.A, A), ("B", got.B, B), ("E", got.E, E), ("D", got.D, D)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15, err_msg=name)
    assert (E == 0).sum() == 1  # the threshold removes one coefficient of E here, in both fits


def test_held_out_mae_and_band_coverage_equal_an_independent_computation(held_out):
    """validate's MAE of the model and of the paper's matrices per held-out run (to 1e-9), and its
    band coverage of 200 draws from a Gaussian on the coefficients (to one sample in 10^3)."""
    train, held = held_out
    model = fit_sindyc(train, exogenous=W).model
    A, B, E, D = _lstsq_fit(train)
    names = coefficient_names(2, 2, 2)
    assert list(names) == [f"{M}[{i},{j}]" for M in "ABE" for i in range(2) for j in range(2)] + ["D[0]", "D[1]"]
    mean = np.concatenate([A.ravel(), B.ravel(), E.ravel(), D])  # the documented order: A, B, E, D row-major
    cov = np.diag((0.02 * mean) ** 2)  # 2 % of each coefficient (zero where the threshold removed it)
    gaussian = CoefficientGaussian(names, mean, cov)
    got = validate(model, held, reference=ghx_model(), gaussian=gaussian, n_samples=200, rng=1, start="measured")
    # the draws as the docs describe them, from the same seed
    w, V = np.linalg.eigh(cov)
    draws = mean + (np.random.default_rng(1).standard_normal((200, mean.size)) * np.sqrt(np.clip(w, 0, None))) @ V.T
    dA, dB, dE, dD = np.split(draws, np.cumsum([4, 4, 4]), axis=1)
    for case, e in zip(got.cases, held):
        mae = np.abs(_zoh(A, B, E, D, e, e.x[0]) - e.x).mean(axis=0)
        np.testing.assert_allclose(case.mae, mae, rtol=1e-9)
        paper = np.abs(_zoh(PAPER_A, PAPER_B, np.zeros((2, 0)), PAPER_D, e, e.x[0]) - e.x).mean(axis=0)
        np.testing.assert_allclose(case.mae_reference, paper, rtol=1e-9)
        xs = _zoh_many(dA.reshape(-1, 2, 2), dB.reshape(-1, 2, 2), dE.reshape(-1, 2, 2), dD, e, e.x[0])
        band = np.quantile(xs, [0.025, 0.975], axis=0)
        coverage = ((e.x >= band[0]) & (e.x <= band[1])).mean(axis=0)
        np.testing.assert_allclose(case.coverage, coverage, atol=1e-3)
        assert 0.0 < coverage.min() and coverage.max() < 1.0  # a band that decides something


def test_temperatures_beat_the_published_model_and_the_fit_without_them_on_held_out_runs(held_out):
    """On each held-out run and in both states, the SINDyC fit with the measured temperatures
    predicts better than without them and better than the paper's matrices (the figures: about
    0.025 kg/s and 13 kW, against 0.14-0.19 kg/s and 99-125 kW without and 0.10 kg/s and 58 kW)."""
    train, held = held_out
    with_w = validate(fit_sindyc(train, exogenous=W).model, held, reference=ghx_model(), start="measured")
    plain = _runs(range(10), exogenous=())
    without = validate(fit_sindyc(plain[:8]).model, plain[8:], start="measured")
    A0, B0, E0, D0 = _lstsq_fit(plain[:8], exogenous=False)
    for a, b, e in zip(with_w.cases, without.cases, held):
        np.testing.assert_allclose(b.mae, np.abs(_zoh(A0, B0, E0, D0, e, e.x[0]) - e.x).mean(axis=0), rtol=1e-9)
        assert np.all(a.mae < b.mae) and np.all(a.mae < a.mae_reference), (a.mae, b.mae, a.mae_reference)


@pytest.mark.parametrize("exogenous, figures", [(W, (0.0338, 14.6)), ((), (0.147, 45.3))],
                         ids=["with temperatures", "without"])
def test_experiment_alone_in_sample_figures_of_the_docs(exogenous, figures):
    """docs/identification.md's table (and the README): identified from the real experiment alone,
    in-sample MAE from the smoothed x_ref(0); the paper's matrices on the same data 0.0987 kg/s, 33.2 kW."""
    require_teds()
    e = load_teds_csv(EXPERIMENT_CSV, exogenous=exogenous)
    got = validate(fit_sindyc(e, exogenous=exogenous).model, e, reference=ghx_model()).cases[0]
    A, B, E, D = _lstsq_fit([e], exogenous=bool(exogenous))
    x0 = savgol_filter(e.x, 501, 2, axis=0, mode="interp")[0]
    mae = np.abs(_zoh(A, B, E, D, e, x0) - e.x).mean(axis=0)
    np.testing.assert_allclose(got.mae, mae, rtol=1e-9)
    assert [float(f"{v:.3g}") for v in mae] == list(figures)
    paper = np.abs(_zoh(PAPER_A, PAPER_B, np.zeros((2, 0)), PAPER_D, e, x0) - e.x).mean(axis=0)
    np.testing.assert_allclose(got.mae_reference, paper, rtol=1e-9)
    assert [float(f"{v:.3g}") for v in paper] == [0.0987, 33.2]


def test_identify_writes_the_coverage_of_its_calibrated_band(tmp_path, monkeypatch):
    """``adaptive-ies identify`` with the calibration: validation.json's held-out MAE and 95 % band
    coverage are those of model.json's refined-mean matrices and its calibrated Gaussian
    (``inflation^2`` times the ensemble covariance, both written there), recomputed here from their
    definitions (the zero-order-hold recursion, the documented draws from the generator's state as
    validate received it, numpy's quantiles): the MAE to 1e-9, the coverage to one sample in 10^3.
    The generator is shared by the whole command, so its state is taken where validate is called."""
    import json

    from adaptive_ies import cli
    from adaptive_ies.models import identification

    real, states = identification.validate, []

    def spy(*args, **kw):
        states.append(kw["rng"].bit_generator.state)
        return real(*args, **kw)

    monkeypatch.setattr(identification, "validate", spy)
    monkeypatch.setattr(cli, "COMMANDS", ("identify",))
    paths = [str(TEDS_DIR / "simulated_runs" / f"ghx_run{i}.csv") for i in range(10)]
    require_teds()
    out = tmp_path / "ident"
    n_band = 100
    assert cli.main(["identify", *paths, "--exogenous", *W, "--ensemble", "20", "--cv-ensemble", "20",
                     "--calibrate-folds", "2", "--refine-evals", "0", "--band-samples", str(n_band), "--start",
                     "measured", "--window-fraction", "1", "--no-figures", "--seed", "5", "--out", str(out)]) == 0
    doc = json.loads((out / "model.json").read_text())
    val = json.loads((out / "validation.json").read_text())
    cal = doc["uncertainty"]["calibration"]
    assert cal["inflation"] > 1.0  # the band is the calibrated one, not the ensemble's
    cov = cal["inflation"] ** 2 * np.array(cal["ensemble_covariance"])
    np.testing.assert_allclose(doc["uncertainty"]["covariance"], cov, rtol=1e-12)
    A, B, E, D = (np.array(doc[k], float) for k in "ABED")
    mean = np.concatenate([A.ravel(), B.ravel(), E.ravel(), D])
    np.testing.assert_allclose(doc["uncertainty"]["mean"], mean, rtol=1e-12)
    (state,) = states  # held-out runs only: no --experiment
    gen = np.random.default_rng()
    gen.bit_generator.state = state
    w, V = np.linalg.eigh(cov)
    draws = mean + (gen.standard_normal((n_band, mean.size)) * np.sqrt(np.clip(w, 0, None))) @ V.T
    dA, dB, dE, dD = np.split(draws, np.cumsum([4, 4, 4]), axis=1)
    held = val["held_out"]["cases"]
    assert len(held) == 2 and [c["source"] for c in held] == doc["data"]["held_out_runs"]
    for c in held:
        e = load_teds_csv(TEDS_DIR / "simulated_runs" / c["source"], exogenous=W)
        np.testing.assert_allclose(list(c["mae"].values()), np.abs(_zoh(A, B, E, D, e, e.x[0]) - e.x).mean(axis=0),
                                   rtol=1e-9)
        xs = _zoh_many(dA.reshape(-1, 2, 2), dB.reshape(-1, 2, 2), dE.reshape(-1, 2, 2), dD, e, e.x[0])
        band = np.quantile(xs, [0.025, 0.975], axis=0)
        inside = (e.x >= band[0]) & (e.x <= band[1])
        np.testing.assert_allclose(list(c["band_coverage"].values()), inside.mean(axis=0), atol=1e-3)
        np.testing.assert_allclose(c["band_coverage_all"], inside.mean(), atol=1e-3)
