"""SINDyC / MvG-SINDyC identification: a known truth, the shared TEDS runs, errors, determinism."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lsim, savgol_filter

import adaptive_ies.cli as cli
from adaptive_ies.models.coefficients import CoefficientGaussian, coefficient_names, model_to_vector
from adaptive_ies.models.data import Experiment, load_teds_csv
from adaptive_ies.exceptions import DataError
from adaptive_ies.models.identification import (
    IdentificationError,
    RankDeficientError,
    SINDyCOptions,
    fit_ensemble,
    fit_sindyc,
    paper_agreement,
    simulate_open_loop,
)
from adaptive_ies.models.linear import LinearModel, ghx_model

TEDS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds"

TRUTH = LinearModel(
    [[-1.0 / 150.0, 0.0], [0.004, -1.0 / 90.0]],
    [[0.02, 0.01], [0.5, -0.3]],
    [0.001, 0.2],
    name="truth",
)
WINDOW = 101  # Savitzky–Golay window of the truth tests [samples]


def _teds() -> Path:
    if not (TEDS / "simulated_runs").is_dir():
        msg = (
            f"TEDS data not found at {TEDS}: it comes from aims-umich/TEDS_DT_AL (see shared/data/teds/README.md) "
            "and is expected in ../shared/data/teds next to the repository"
        )
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return TEDS


def _runs(k: int) -> list[Path]:
    return [_teds() / "simulated_runs" / f"ghx_run{i}.csv" for i in range(k)]


def _inputs(rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
    """Sums of slow sinusoids (periods 300-1500 s) with random phases: smooth, exciting, independent."""
    periods = rng.uniform(300.0, 1500.0, size=(3, 2))
    phases = rng.uniform(0.0, 2 * np.pi, size=(3, 2))
    return sum(np.sin(2 * np.pi * t[:, None] / periods[k] + phases[k]) for k in range(3)) / 3


def _truth_runs(noise: tuple[float, float], n_runs: int = 4, n_samples: int = 2000, seed: int = 5) -> list[Experiment]:
    """Runs of TRUTH sampled at 1 s (simulated at 0.1 s so the held input is nearly continuous)."""
    rng = np.random.default_rng(seed)
    fine = np.arange(10 * (n_samples - 1) + 1) * 0.1
    runs = []
    for r in range(n_runs):
        u = _inputs(rng, fine)
        x0 = rng.normal(size=2) * [0.5, 5.0]
        x = simulate_open_loop(TRUTH, fine, u, x0)[::10] + rng.normal(size=(n_samples, 2)) * noise
        runs.append(Experiment(fine[::10], x, u[::10], state_names=("x0", "x1"), input_names=("u0", "u1"),
                               source=f"truth{r}", synthetic=True))
    return runs


def _noise_std_of_estimate(runs: list[Experiment], noise: tuple[float, float]) -> np.ndarray:
    """Standard deviation of each coefficient caused by the state noise, by linear propagation.

    The estimate is ``(T^T T)^-1 T^T H x`` with ``H`` = finite differences of the Savitzky–Golay
    filter, so white noise of std sigma on a state gives std ``sigma * ||row of (T^T T)^-1 T^T H||``
    on that state's coefficients (the noise in ``T`` itself is second order after smoothing).
    """
    N = runs[0].n_samples
    S = savgol_filter(np.eye(N), WINDOW, 2, axis=0, mode="interp")
    H = np.gradient(S, axis=0, edge_order=2)
    thetas = [np.column_stack([np.ones(N), savgol_filter(e.x, WINDOW, 2, axis=0), e.u]) for e in runs]
    G_inv = np.linalg.inv(sum(th.T @ th for th in thetas))
    var = sum(((G_inv @ th.T @ H) ** 2).sum(axis=1) for th in thetas)  # (p,) per unit noise variance
    std_row = np.sqrt(var)  # features [1, x0, x1, u0, u1]
    std = np.zeros(10)
    names = coefficient_names(2, 2)
    for i in range(2):
        s = noise[i] * std_row
        std[names.index(f"D[{i}]")] = s[0]
        for j in range(2):
            std[names.index(f"A[{i},{j}]")] = s[1 + j]
            std[names.index(f"B[{i},{j}]")] = s[3 + j]
    return std


def test_noiseless_truth_is_recovered():
    fit = fit_sindyc(_truth_runs((0.0, 0.0)), options=SINDyCOptions(threshold=0.0, savgol_window=WINDOW))
    truth = model_to_vector(TRUTH)
    scale = np.abs(truth) + 1e-3 * np.abs(truth).max()
    assert np.all(np.abs(model_to_vector(fit.model) - truth) < 1e-2 * scale), (model_to_vector(fit.model) - truth) / scale


def test_noisy_truth_is_recovered_within_the_noise_derived_tolerance():
    noise = (0.01, 0.2)
    opts = SINDyCOptions(threshold=0.0, savgol_window=WINDOW)
    clean = model_to_vector(fit_sindyc(_truth_runs((0.0, 0.0)), options=opts).model)
    runs = _truth_runs(noise)
    est = model_to_vector(fit_sindyc(runs, options=opts).model)
    std = _noise_std_of_estimate(runs, noise)
    truth = model_to_vector(TRUTH)
    bias = np.abs(clean - truth)
    assert np.all(np.abs(est - truth) <= 5 * std + bias + 1e-12), (est - truth) / std
    # and the noise really moved the estimate, by the predicted order of magnitude
    assert 0.05 < np.sqrt(np.mean(((est - clean) / std) ** 2)) < 3


def test_fit_matches_an_independent_least_squares():
    runs = _truth_runs((0.005, 0.1), n_runs=2)
    fit = fit_sindyc(runs, options=SINDyCOptions(threshold=0.0, savgol_window=WINDOW))
    rows, ys = [], []
    for e in runs:
        xs = savgol_filter(e.x, WINDOW, 2, axis=0, mode="interp")
        rows.append(np.column_stack([np.ones(e.n_samples), xs, e.u]))
        ys.append(np.gradient(xs, e.t, axis=0, edge_order=2))
    coef = np.linalg.lstsq(np.vstack(rows), np.vstack(ys), rcond=None)[0].T
    np.testing.assert_allclose(fit.coefficients, coef, rtol=1e-6, atol=1e-12)


def test_threshold_zeroes_the_absent_term():
    fit = fit_sindyc(_truth_runs((0.0, 0.0)), options=SINDyCOptions(threshold=1e-4, savgol_window=WINDOW))
    assert fit.model.A[0, 1] == 0.0
    assert np.all(fit.model.B != 0.0)


def test_ensemble_gaussian_centres_on_the_truth_and_is_deterministic():
    runs = _truth_runs((0.01, 0.2))
    opts = SINDyCOptions(threshold=0.0, savgol_window=WINDOW)
    a = fit_ensemble(runs, 60, 11, options=opts, window_fraction=0.6)
    b = fit_ensemble(runs, 60, np.random.default_rng(11), options=opts, window_fraction=0.6)
    c = fit_ensemble(runs, 60, 12, options=opts, window_fraction=0.6)
    np.testing.assert_array_equal(a.coefficients, b.coefficients)
    assert not np.array_equal(a.coefficients, c.coefficients)
    g = a.gaussian
    np.testing.assert_allclose(g.mean, a.coefficients.mean(axis=0))
    np.testing.assert_allclose(g.covariance, np.cov(a.coefficients, rowvar=False))
    truth = model_to_vector(TRUTH)
    assert np.all(np.abs(g.mean - truth) <= 5 * g.std + 0.05 * np.abs(truth) + 1e-9)
    cvs = [r.cv for r in a.ranking]
    assert cvs == sorted(cvs, reverse=True)
    assert {r.coefficient for r in a.ranking} == set(coefficient_names(2, 2))


def test_ensemble_members_equal_pysindy_on_the_full_rows():
    """With one run and whole-run windows every resample is the run itself: the square-root
    form fed to STLSQ must give exactly what pysindy.SINDy gives on all the rows."""
    run = _truth_runs((0.01, 0.2), n_runs=1)
    opts = SINDyCOptions(threshold=2e-3, savgol_window=WINDOW)
    single = fit_sindyc(run, options=opts)
    assert np.count_nonzero(single.coefficients == 0.0) >= 1  # the threshold did act
    ens = fit_ensemble(run, 3, 0, options=opts, window_fraction=1.0)
    for row in ens.coefficients:
        np.testing.assert_allclose(row, model_to_vector(single.model), rtol=1e-7, atol=1e-12)
    assert np.all(ens.gaussian.covariance == 0.0) or np.abs(ens.gaussian.covariance).max() < 1e-20


def test_open_loop_prediction_matches_scipy_lsim():
    rng = np.random.default_rng(2)
    t = np.arange(500.0)
    e = Experiment(t, rng.normal(size=(500, 2)), _inputs(rng, t), source="lsim check")
    ours = simulate_open_loop(TRUTH, e.t, e.u, e.x[0])
    ua = np.column_stack([e.u, np.ones(e.n_samples)])
    B_aug = np.column_stack([TRUTH.B, TRUTH.D])
    _, _, ref = lsim((TRUTH.A, B_aug, np.eye(2), np.zeros((2, 3))), ua, e.t, X0=e.x[0], interp=False)
    np.testing.assert_allclose(ours, ref, rtol=1e-8, atol=1e-10)


# ---------------------------------------------------------------- errors


def test_runs_of_different_lengths_are_refused():
    runs = _truth_runs((0.0, 0.0), n_runs=2)
    short = Experiment(runs[1].t[:1500], runs[1].x[:1500], runs[1].u[:1500], ("x0", "x1"), ("u0", "u1"), "short")
    with pytest.raises(DataError, match="different lengths"):
        fit_ensemble([runs[0], short], 5, 0, options=SINDyCOptions(savgol_window=WINDOW))


def test_too_few_samples_for_the_window_is_refused():
    runs = _truth_runs((0.0, 0.0), n_runs=1, n_samples=80)
    with pytest.raises(DataError, match="fewer than the Savitzky"):
        fit_sindyc(runs, options=SINDyCOptions(savgol_window=WINDOW))
    runs = _truth_runs((0.0, 0.0), n_runs=1, n_samples=200)
    with pytest.raises(DataError, match="too short"):
        fit_ensemble(runs, 5, 0, options=SINDyCOptions(savgol_window=WINDOW), window_fraction=0.002)


def test_rank_deficient_regressions_are_refused():
    e = _truth_runs((0.0, 0.0), n_runs=1)[0]
    const = Experiment(e.t, e.x, np.column_stack([e.u[:, 0], np.full(e.n_samples, 0.7)]), e.state_names,
                       e.input_names, "constant pump")
    with pytest.raises(RankDeficientError, match="u1 is constant"):
        fit_sindyc(const, options=SINDyCOptions(savgol_window=WINDOW))
    twin = Experiment(e.t, e.x, np.column_stack([e.u[:, 0], 2.0 * e.u[:, 0] + 1.0]), e.state_names,
                      e.input_names, "collinear inputs")
    with pytest.raises(RankDeficientError, match="linearly dependent"):
        fit_ensemble(twin, 5, 0, options=SINDyCOptions(savgol_window=WINDOW))


def test_missing_pysindy_gives_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "pysindy", None)
    with pytest.raises(IdentificationError, match=r"pip install adaptive-ies\[identify\]"):
        fit_sindyc(_truth_runs((0.0, 0.0), n_runs=1), options=SINDyCOptions(savgol_window=WINDOW))


def test_paper_agreement_in_plain_words():
    from adaptive_ies.models.identification import CoefficientSpread

    same = [CoefficientSpread(c, 1.0, 1.0, 1.0) for c in ("D[1]", "A[1,0]", "B[1,1]", "B[1,0]", "A[0,0]")]
    assert "They agree:" in paper_agreement(same)
    other = [CoefficientSpread(c, 1.0, 1.0, 1.0) for c in ("A[0,0]", "A[0,1]", "B[0,0]", "D[0]", "D[1]")]
    assert "do not agree" in paper_agreement(other)


# ---------------------------------------------------------------- shared TEDS runs, end to end


@pytest.fixture
def one_command(monkeypatch):
    """The CLI with only this sub-command registered (the others live in other modules)."""
    monkeypatch.setattr(cli, "COMMANDS", ("identify",))
    return cli.main


def test_cli_end_to_end_on_shared_runs(tmp_path, one_command, capsys):
    out = tmp_path / "ident"
    argv = ["identify", *map(str, _runs(5)), "--experiment", str(_teds() / "experiment_ghx_formatted.csv"),
            "--ensemble", "30", "--band-samples", "20", "--seed", "3", "--calibrate-folds", "0", "--refine-evals", "0",
            "--out", str(out)]
    assert one_command(argv) == 0
    plant = LinearModel.from_json(out / "model.json")
    assert (plant.n_states, plant.n_inputs) == (2, 2)
    assert plant.state_names == ("m_dot_bypass", "Q_ghx")
    doc = json.loads((out / "model.json").read_text())
    assert doc["uncertainty"]["coefficients"] == coefficient_names(2, 2)
    g = CoefficientGaussian.from_json(out / "model.json")
    np.testing.assert_array_equal(g.covariance, g.covariance.T)
    assert np.linalg.eigvalsh(g.covariance).min() >= -1e-12 * np.abs(g.covariance).max()
    np.testing.assert_allclose(model_to_vector(plant), g.mean)
    assert [r["coefficient"] for r in doc["ranking"]][:1] and len(doc["ranking"]) == 10
    assert doc["data"]["n_runs"] == 4 and doc["data"]["ensemble_size"] == 30 and doc["data"]["seed"] == 3
    assert doc["data"]["held_out_runs"] and doc["data"]["savgol_window"] == 501
    val = json.loads((out / "validation.json").read_text())
    case = val["experiment"]["cases"][0]
    # the paper model's MAE on the experiment, recomputed independently with scipy's lsim
    e = load_teds_csv(_teds() / "experiment_ghx_formatted.csv")
    p = ghx_model()
    x0 = savgol_filter(e.x, 501, 2, axis=0, mode="interp")[0]
    _, _, xr = lsim((p.A, np.column_stack([p.B, p.D]), np.eye(2), np.zeros((2, 3))),
                    np.column_stack([e.u, np.ones(e.n_samples)]), e.t, X0=x0, interp=False)
    np.testing.assert_allclose(list(case["mae_reference"].values()), np.abs(xr - e.x).mean(axis=0), rtol=1e-6)
    # and the identified model's MAE on the experiment and on every held-out run, recomputed from the
    # matrices model.json holds with scipy's lsim (inputs held over each sample, from the smoothed x(0))
    A, B, D = (np.array(doc[k], dtype=float) for k in ("A", "B", "D"))
    held = val["held_out"]["cases"]
    assert [c["source"] for c in held] == doc["data"]["held_out_runs"]
    for c in [case, *held]:
        run = e if c is case else load_teds_csv(_teds() / "simulated_runs" / c["source"])
        x0 = savgol_filter(run.x, 501, 2, axis=0, mode="interp")[0]
        _, _, xm = lsim((A, np.column_stack([B, D]), np.eye(2), np.zeros((2, 3))),
                        np.column_stack([run.u, np.ones(run.n_samples)]), run.t, X0=x0, interp=False)
        np.testing.assert_allclose(list(c["mae"].values()), np.abs(xm - run.x).mean(axis=0), rtol=1e-6)
        assert 0.0 <= c["band_coverage_all"] <= 1.0  # the band's figure itself: tests/test_identification_claims.py
    report = (out / "report.md").read_text()
    assert "MvG-SINDyC study's are A[1,0], B[1,0], B[1,1], D[1]" in report
    for fig in ("coefficients.png", "prediction_experiment_0.png", "prediction_held_out_0.png"):
        assert (out / fig).stat().st_size > 1000


def test_cli_is_deterministic_for_a_seed(tmp_path, one_command):
    runs = list(map(str, _runs(2)))
    for name in ("a", "b"):
        assert one_command(["identify", *runs, "--ensemble", "4", "--holdout", "0", "--no-figures", "--window-fraction", "1",
                            "--refine-evals", "20", "--cv-ensemble", "4", "--calibrate-folds", "2",
                            "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / "a" / "model.json").read_bytes() == (tmp_path / "b" / "model.json").read_bytes()


def test_cli_errors_are_one_line_and_exit_2(tmp_path, one_command, capsys):
    src = _runs(1)[0].read_text().splitlines()
    short = tmp_path / "short.csv"
    short.write_text("\n".join(src[:3000]) + "\n")
    assert one_command(["identify", str(_runs(1)[0]), str(short), "--ensemble", "5", "--holdout", "0",
                        "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "different lengths" in err
    assert one_command(["identify", str(_runs(1)[0]), "--states", "nope", "qghx_kW", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing column(s) nope" in err
    assert not (tmp_path / "o" / "model.json").exists()


def test_cli_with_exogenous_inputs_refines_and_calibrates(tmp_path, one_command):
    out = tmp_path / "ident_w"
    argv = ["identify", *map(str, _runs(10)), "--holdout", "0", "--exogenous", "T_pump_in", "T_heater_out", "--ensemble", "20",
            "--cv-ensemble", "20", "--calibrate-folds", "2", "--refine-evals", "40", "--band-samples", "20",
            "--start", "measured", "--window-fraction", "1", "--no-figures", "--seed", "1", "--out", str(out)]
    assert one_command(argv) == 0
    plant = LinearModel.from_json(out / "model.json")
    assert plant.exogenous == ("T_pump_in", "T_heater_out") and plant.E.shape == (2, 2)
    doc = json.loads((out / "model.json").read_text())
    assert doc["uncertainty"]["coefficients"] == coefficient_names(2, 2, 2)
    cal = doc["uncertainty"]["calibration"]
    g = CoefficientGaussian.from_json(out / "model.json")
    np.testing.assert_allclose(g.covariance, cal["inflation"] ** 2 * np.array(cal["ensemble_covariance"]))
    np.testing.assert_allclose(model_to_vector(plant), g.mean)
    # on average over the held-out runs, the refined model predicts better than the SINDyC mean
    val = json.loads((out / "validation.json").read_text())
    assert val["hold"] == "zoh" and len(val["cross_validation"]["runs"]) == 10
    cvr = val["cross_validation"]["runs"]
    for s in ("m_dot_bypass", "Q_ghx"):
        assert np.mean([r["mae"][s] for r in cvr]) < np.mean([r["mae_sindyc"][s] for r in cvr])
    report = (out / "report.md").read_text()
    assert "zero-order hold" in report and "covariance inflation" in report
