"""Exogenous inputs w in identification, output-error refinement, the calibrated band, old files.

Oracles: runs simulated here with scipy's ``lsim`` (inputs held over each sample, or linearly
interpolated) from a known ``(A, B, E, D)``; scipy's own least squares; the definition of a
Gaussian's marginal.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.signal import lsim

from adaptive_ies.exceptions import DataError, ValidationError
from adaptive_ies.models.calibration import choose_inflation, cross_validate
from adaptive_ies.models.coefficients import CoefficientGaussian, coefficient_names, model_to_vector, vector_to_model
from adaptive_ies.models.data import Experiment
from adaptive_ies.models.identification import SINDyCOptions, fit_ensemble, fit_sindyc, validate
from adaptive_ies.models.linear import LinearModel, ghx_model
from adaptive_ies.models.output_error import OutputErrorOptions, refine_output_error
from adaptive_ies.models.prediction import simulate_open_loop
from adaptive_ies.studies.montecarlo import load_uncertainty

TRUTH = LinearModel(
    [[-1.0 / 150.0, 0.0], [0.004, -1.0 / 90.0]],
    [[0.02, 0.01], [0.5, -0.3]],
    [0.001, 0.2],
    E=[[0.0, 0.003], [0.02, -0.01]],
    exogenous=("Ta", "Tb"),
    name="truth",
)
W = ("Ta", "Tb")


def _signals(rng: np.random.Generator, t: np.ndarray, count: int) -> np.ndarray:
    """Sums of slow sinusoids with random periods and phases, with a step: exciting, independent."""
    periods = rng.uniform(200.0, 1500.0, size=(3, count))
    phases = rng.uniform(0.0, 2 * np.pi, size=(3, count))
    s = sum(np.sin(2 * np.pi * t[:, None] / periods[k] + phases[k]) for k in range(3)) / 3
    return s + (t[:, None] > rng.uniform(t[-1] / 4, t[-1] / 2, size=count))


def _lsim(model: LinearModel, t: np.ndarray, u: np.ndarray, w: np.ndarray, x0: np.ndarray, interp: bool) -> np.ndarray:
    v = np.column_stack([u, w, np.ones(t.size)])
    Bv = np.column_stack([model.B, model.E, model.D])
    _, _, x = lsim((model.A, Bv, np.eye(2), np.zeros((2, v.shape[1]))), v, t, X0=x0, interp=interp)
    return x


def _runs(n_runs: int, n_samples: int, seed: int, truth: LinearModel = TRUTH, bend: float = 0.0) -> list[Experiment]:
    """Noise-free runs of ``truth`` at 1 s with held inputs (scipy lsim); ``bend`` adds a term
    ``bend * x0^2`` to the second state's equation that no affine model has (model-form error)."""
    rng = np.random.default_rng(seed)
    t = np.arange(float(n_samples))
    runs = []
    for r in range(n_runs):
        u, w = _signals(rng, t, 2), 10.0 * _signals(rng, t, 2)
        x0 = rng.normal(size=2) * [0.5, 5.0]
        if bend == 0.0:
            x = _lsim(truth, t, u, w, x0, interp=False)
        else:
            from scipy.integrate import solve_ivp

            held = u @ truth.B.T + w @ truth.E.T + truth.D  # B u_k + E w_k + D, per held sample

            def rhs(tt, x):
                k = min(int(tt), n_samples - 1)
                dx = truth.A @ x + held[k]
                dx[1] += bend * x[0] ** 2
                return dx

            x = solve_ivp(rhs, (0, t[-1]), x0, t_eval=t, rtol=1e-9, atol=1e-11, max_step=1.0).y.T
        runs.append(Experiment(t, x, u, state_names=("x0", "x1"), input_names=("u0", "u1"), source=f"run{r}",
                               synthetic=True, w=w, exogenous_names=W))
    return runs


def test_prediction_with_w_matches_scipy_lsim_for_both_holds():
    rng = np.random.default_rng(3)
    t = np.arange(400.0)
    u, w = _signals(rng, t, 2), _signals(rng, t, 2)
    x0 = np.array([0.3, -2.0])
    for hold, interp in (("zoh", False), ("linear", True)):
        ours = simulate_open_loop(TRUTH, t, u, x0, w, hold=hold)
        np.testing.assert_allclose(ours, _lsim(TRUTH, t, u, w, x0, interp), rtol=1e-7, atol=1e-9)
    # the two holds really differ on these inputs
    assert np.abs(simulate_open_loop(TRUTH, t, u, x0, w) - simulate_open_loop(TRUTH, t, u, x0, w, hold="linear")).max() > 1e-3


def test_sindyc_with_exogenous_inputs_names_and_fits_E():
    runs = _runs(3, 1500, 1)
    fit = fit_sindyc(runs, exogenous=W, options=SINDyCOptions(threshold=0.0, savgol_window=101))
    assert fit.model.exogenous == W and fit.model.E.shape == (2, 2)
    assert fit.feature_names == ("1", "x0", "x1", "u0", "u1", "Ta", "Tb")
    # derivatives of smoothed held inputs are not exact: within 5 % of the largest entry of each block
    for blk in ("A", "B", "E", "D"):
        got, want = getattr(fit.model, blk), getattr(TRUTH, blk)
        assert np.abs(got - want).max() <= 0.05 * np.abs(want).max() + 1e-12, blk
    ens = fit_ensemble(runs, 12, 0, exogenous=W, options=SINDyCOptions(threshold=0.0, savgol_window=101))
    assert ens.gaussian.names == tuple(coefficient_names(2, 2, 2))
    assert ens.mean_model().E.shape == (2, 2)


def test_output_error_refinement_recovers_the_truth_exactly():
    """Runs made by exact ZOH simulation (scipy): the simulation error vanishes at the truth only."""
    runs = _runs(3, 1200, 2)
    start = fit_sindyc(runs, exogenous=W, options=SINDyCOptions(threshold=0.0, savgol_window=101)).model
    fit = refine_output_error(start, runs, options=OutputErrorOptions(stride=2))
    assert fit.cost < 1e-6 * fit.cost_initial
    got, want = model_to_vector(fit.model), model_to_vector(TRUTH)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-7 * np.abs(want).max())
    assert fit.covariance.shape == (14, 14)


def test_missing_exogenous_column_is_a_clear_error():
    runs = _runs(1, 300, 4)
    with pytest.raises(DataError, match="no exogenous input 'Tc'"):
        fit_sindyc(runs, exogenous=("Tc",), options=SINDyCOptions(savgol_window=101))
    with pytest.raises(ValidationError, match="hold must be"):
        OutputErrorOptions(hold="cubic")
    with pytest.raises(ValidationError, match="give w"):
        simulate_open_loop(TRUTH, runs[0].t, runs[0].u, runs[0].x[0])


def test_calibrated_band_covers_85_to_99_percent_of_held_out_runs():
    """An affine model of a plant with an x^2 term: model-form error that the resampling spread
    misses; the inflation fitted on the other folds must bring held-out coverage near 95 %."""
    runs = _runs(8, 600, 7, bend=3e-2)
    opts = SINDyCOptions(threshold=0.0, savgol_window=101)
    cv = cross_validate(runs, 0, folds=4, n_models=30, exogenous=W, options=opts,
                        refine=OutputErrorOptions(stride=4, max_nfev=30), band_samples=40)
    assert 0.85 <= cv.mean_coverage <= 0.99, cv.mean_coverage
    assert cv.inflation > 1.0  # the raw ensemble band was too narrow
    assert cv.coverage[:, 0].mean() < 0.85  # ... on the folds taken together
    assert len(cv.runs) == 8 and {r.fold for r in cv.runs} == set(range(4))
    doc = cv.to_dict()
    assert doc["runs"][0]["mae"].keys() == {"x0", "x1"}


def test_choose_inflation_interpolates_in_log_and_caps_at_the_grid():
    grid = [1.0, 10.0, 100.0]
    assert choose_inflation(grid, np.array([0.5, 0.9, 1.0]), 0.95) == pytest.approx(10 ** 1.5)
    assert choose_inflation(grid, np.array([0.96, 0.97, 0.99]), 0.95) == 1.0
    assert choose_inflation(grid, np.array([0.1, 0.2, 0.3]), 0.95) == 100.0


def test_old_model_json_without_E_still_loads(tmp_path):
    old = {"name": "ghx", "A": ghx_model().A.tolist(), "B": ghx_model().B.tolist(), "D": ghx_model().D.tolist(),
           "uncertainty": {"kind": "gaussian", "coefficients": coefficient_names(2, 2),
                           "mean": model_to_vector(ghx_model()).tolist(), "covariance": np.eye(10).tolist()}}
    path = tmp_path / "model.json"
    path.write_text(json.dumps(old))
    model = LinearModel.from_json(path)
    assert model.n_exogenous == 0 and model.E.shape == (2, 0)
    g = CoefficientGaussian.from_json(path)
    drawn = g.models(np.random.default_rng(0), 2, model)
    assert drawn[0].E.shape == (2, 0)
    np.testing.assert_array_equal(vector_to_model(g.mean, model).A, ghx_model().A)
    assert coefficient_names(2, 2) == coefficient_names(2, 2, 0)


def test_monte_carlo_marginalises_E_for_a_nominal_without_w(tmp_path):
    rng = np.random.default_rng(1)
    names = coefficient_names(2, 2, 2)
    L = rng.normal(size=(14, 14))
    cov, mean = L @ L.T, rng.normal(size=14)
    path = tmp_path / "model.json"
    path.write_text(json.dumps({"uncertainty": {"kind": "gaussian", "coefficients": names, "mean": mean.tolist(),
                                                "covariance": cov.tolist()}}))
    unc = load_uncertainty(path, ghx_model())
    keep = [i for i, n in enumerate(names) if not n.startswith("E")]
    assert unc.coefficients == tuple(names[i] for i in keep)
    np.testing.assert_array_equal(unc.mean, mean[keep])
    np.testing.assert_array_equal(unc.covariance, cov[np.ix_(keep, keep)])
    # with a nominal that has E the E entries are kept
    with_e = ghx_model().with_matrices(E=np.zeros((2, 2)), exogenous=("a", "b"))
    assert len(load_uncertainty(path, with_e).coefficients) == 14


def test_validate_reports_the_hold_and_uses_w():
    runs = _runs(2, 600, 9)
    val = validate(TRUTH, runs, start="measured")
    assert val.to_dict()["hold"] == "zoh"
    assert max(c.mae.max() for c in val.cases) < 1e-6  # the truth predicts its own ZOH runs exactly
    lin = validate(TRUTH, runs, start="measured", hold="linear")
    assert lin.to_dict()["hold"] == "linear" and max(c.mae.max() for c in lin.cases) > 1e-4


def _bilinear_truth():
    from adaptive_ies.models.bilinear import BilinearModel

    Aw = np.zeros((2, 2, 2))
    Aw[1, 1, 0] = -0.002  # the heat rate's dependence on the bypass flow grows with Tb
    Fw = np.zeros((2, 2, 2))
    Fw[1, 1, 1] = 0.004  # and on the second input
    return BilinearModel(TRUTH, Aw, Fw, [0.0, 5.0])


def _held_rhs(b, run):
    """dx/dt of the bilinear truth ``b`` with ``u`` and ``w`` held over each second of ``run``: the
    model at each sample's ``w`` is formed once (``A_k x + B_k u_k + c_k``, ``c_k = E w_k + D``)."""
    models = [b.at(w) for w in run.w]
    A = [mk.A for mk in models]
    Bu = [mk.B @ u for mk, u in zip(models, run.u)]
    c = [mk.E @ w + mk.D for mk, w in zip(models, run.w)]

    def rhs(tt, x):
        k = min(int(tt), run.n_samples - 1)
        return A[k] @ x + Bu[k] + c[k]
    return rhs


def test_bilinear_prediction_matches_lsoda():
    from scipy.integrate import solve_ivp

    from adaptive_ies.models.bilinear import simulate_bilinear

    b = _bilinear_truth()
    run = _runs(1, 800, 11)[0]
    ours = simulate_bilinear(b, [run])[0]

    ref = solve_ivp(_held_rhs(b, run), (0, run.t[-1]), run.x[0], t_eval=run.t, method="LSODA", rtol=1e-10, atol=1e-12,
                    max_step=1.0).y.T
    np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())


def test_bilinear_refinement_recovers_a_known_bilinear_plant():
    """Runs of a bilinear truth (scipy LSODA): the affine fit cannot match them, the bilinear one does."""
    from scipy.integrate import solve_ivp

    from adaptive_ies.models.bilinear import refine_bilinear

    b = _bilinear_truth()
    runs = _runs(3, 900, 12)
    for i, run in enumerate(runs):
        x = solve_ivp(_held_rhs(b, run), (0, run.t[-1]), run.x[0], t_eval=run.t, method="LSODA", rtol=1e-10, atol=1e-12,
                      max_step=1.0).y.T
        runs[i] = Experiment(run.t, x, run.u, state_names=run.state_names, input_names=run.input_names,
                             source=run.source, synthetic=True, w=run.w, exogenous_names=W)
    opts = OutputErrorOptions(stride=2, loss="linear")
    affine = refine_output_error(TRUTH, runs, options=opts)
    fit = refine_bilinear(affine.model, runs, options=opts)
    assert fit.cost < 1e-6 * affine.cost
    # the truth's own operating point differs from the fit's w_ref: compare the models at one w
    w = np.array([0.3, 8.0])
    for blk in ("A", "B"):
        np.testing.assert_allclose(getattr(fit.model.at(w), blk), getattr(b.at(w), blk), rtol=1e-3,
                                   atol=1e-5 * np.abs(getattr(b.at(w), blk)).max())
