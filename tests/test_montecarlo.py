"""Monte Carlo robustness: sampling, independent metrics, determinism across workers and Dask, CLI."""

import json
import os

import numpy as np
import pytest
from oracle import lqr_gain, oracle_metrics, oracle_run

from adaptive_ies.cli import main
from adaptive_ies.models.data import synthetic_experiment
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.studies.montecarlo import (MC_CONTROLLERS, MonteCarloSettings, box_uncertainty, gaussian_uncertainty,
                                     load_uncertainty, run_montecarlo)
from adaptive_ies.studies.study import StudyPreset

PRESET = StudyPreset("test", gamma=10.0, q_lyap=1e-6)


@pytest.fixture(scope="module")
def short_ref():
    return synthetic_experiment().reference().truncate(200)


def _same(a, b):
    for name in ("values", "nmae", "nce", "diverged", "out_of_bounds", "bound_excess"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_box_draws_stay_in_the_box_and_fill_it():
    nom = ghx_model()
    unc = box_uncertainty(nom, ["A[1,0]", "D[1]"], 0.5)
    v = unc.sample(np.random.default_rng(1), 20000)
    lo = np.array([nom.A[1, 0], nom.D[1]]) - 0.5 * np.abs([nom.A[1, 0], nom.D[1]])
    hi = lo + np.abs([nom.A[1, 0], nom.D[1]])
    assert np.all(v >= lo) and np.all(v <= hi)
    np.testing.assert_allclose(v.mean(axis=0), (lo + hi) / 2, rtol=2e-2)


def test_gaussian_draws_have_the_given_mean_and_singular_covariance():
    nom = ghx_model()
    mean = [1.0, 2.0, 3.0]
    L = np.array([[1.0, 0.0], [0.5, 1.0], [1.5, 1.0]])  # rank 2: a singular 3x3 covariance
    cov = L @ L.T * 0.01
    unc = gaussian_uncertainty(nom, ["A[1,0]", "B[1,0]", "D[1]"], mean, cov)
    v = unc.sample(np.random.default_rng(3), 50000)
    np.testing.assert_allclose(v.mean(axis=0), mean, atol=5e-3)
    np.testing.assert_allclose(np.cov(v.T), cov, atol=1e-3)
    # the null direction of the covariance carries no spread
    null = np.linalg.svd(L.T)[2][-1]
    assert np.std(v @ null) < 1e-8
    with pytest.raises(ValidationError):
        gaussian_uncertainty(nom, ["A[1,0]", "D[1]"], [0, 0], [[1.0, 2.0], [2.0, 1.0]])  # not PSD
    with pytest.raises(ValidationError, match="coefficient"):
        box_uncertainty(nom, ["A[5,0]"])


def test_uncertainty_file_of_the_identification_format(tmp_path):
    nom = ghx_model()
    names = ["A[0,0]", "A[0,1]", "A[1,0]", "A[1,1]", "B[0,0]", "B[0,1]", "B[1,0]", "B[1,1]", "D[0]", "D[1]"]
    mean = np.concatenate([nom.A.ravel(), nom.B.ravel(), nom.D])
    cov = np.diag((0.1 * np.abs(mean)) ** 2)
    cov[1, 1] = 0.0  # a sparsity zero: never varies
    path = tmp_path / "model.json"
    path.write_text(json.dumps({"A": nom.A.tolist(), "uncertainty": {"kind": "gaussian", "coefficients": names,
                                                                     "mean": mean.tolist(), "covariance": cov.tolist()}}))
    unc = load_uncertainty(path, nom)
    v = unc.sample(np.random.default_rng(0), 4000)
    assert np.all(v[:, 1] == mean[1])
    np.testing.assert_allclose(v.std(axis=0), np.sqrt(np.diag(cov)), rtol=0.05)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValidationError):
        load_uncertainty(bad, nom)
    with pytest.raises(ValidationError, match="not found"):
        load_uncertainty(tmp_path / "missing.json", nom)


def test_normalised_metrics_of_a_draw_match_an_independent_lsoda_run(short_ref):
    nom = ghx_model()
    unc = box_uncertainty(nom, ["A[1,0]", "B[1,1]", "D[1]"], 0.3)
    res = run_montecarlo(short_ref, unc, MonteCarloSettings(samples=3, seed=5, preset=PRESET, chunk_size=2), workers=1)
    K = lqr_gain(nom.A, nom.B, PRESET.Q, PRESET.R)  # scipy's Riccati solver, not the package's tracker
    ref = short_ref
    _, x0, _, u0, _ = oracle_run(nom.A, nom.B, nom.D, nom.A, nom.B, nom.D, K, ref.t, ref.x_ref, ref.u_ref)
    mae0, _, ce0 = oracle_metrics(ref.t, x0, ref.x_ref, u0)
    for i in range(3):
        A, B, D = nom.A.copy(), nom.B.copy(), nom.D.copy()
        A[1, 0], B[1, 1], D[1] = res.values[i]
        _, x, _, u, _ = oracle_run(A, B, D, nom.A, nom.B, nom.D, K, ref.t, ref.x_ref, ref.u_ref)
        mae, _, ce = oracle_metrics(ref.t, x, ref.x_ref, u)
        c = MC_CONTROLLERS.index("lqr")
        np.testing.assert_allclose(res.nmae[i, c], mae / mae0, rtol=1e-6)
        assert res.nce[i, c] == pytest.approx(ce / ce0, rel=1e-6)
    s = res.summary()
    assert set(s) == set(MC_CONTROLLERS)
    assert s["lqr"]["nmae"][nom.state_names[0]]["p50"] == pytest.approx(np.percentile(res.nmae[:, 0, 0], 50))


def test_same_seed_same_results_whatever_the_number_of_processes(short_ref):
    unc = box_uncertainty(ghx_model())
    settings = MonteCarloSettings(samples=8, seed=11, preset=PRESET, chunk_size=3)
    one = run_montecarlo(short_ref, unc, settings, workers=1)
    two = run_montecarlo(short_ref, unc, settings, workers=2)
    _same(one, two)
    other = run_montecarlo(short_ref, unc, MonteCarloSettings(samples=8, seed=12, preset=PRESET, chunk_size=3),
                           workers=1)
    assert not np.array_equal(one.values, other.values)


def test_dask_local_cluster_gives_identical_results(short_ref):
    if os.environ.get("CI", "").lower() != "true":
        pytest.importorskip("distributed", reason="the Dask scale-out needs pip install 'adaptive-ies[dask]'")
    from distributed import Client, LocalCluster

    unc = gaussian_uncertainty(ghx_model())
    settings = MonteCarloSettings(samples=6, seed=21, preset=PRESET, chunk_size=2)
    local = run_montecarlo(short_ref, unc, settings, workers=1)
    with LocalCluster(n_workers=2, processes=False, threads_per_worker=1, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        on_dask = run_montecarlo(short_ref, unc, settings, scheduler=client)
        by_address = run_montecarlo(short_ref, unc, settings, scheduler=cluster.scheduler_address)
    _same(local, on_dask)
    _same(local, by_address)


def test_cli_writes_summary_table_and_figures(tmp_path, capsys):
    out = tmp_path / "mc"
    rc = main(["montecarlo", "--samples", "4", "--horizon", "120", "--chunk-size", "2", "--workers", "1",
               "--seed", "3", "--preset", "paper", "--out", str(out), "--no-progress"])
    assert rc == 0
    doc = json.loads((out / "montecarlo.json").read_text())
    for name in MC_CONTROLLERS:
        entry = doc["controllers"][name]
        assert 0.0 <= entry["divergent_fraction"] <= 1.0
        assert set(entry["nce"]) == {"p5", "p50", "p95"}
    assert "synthetic" in doc["data"]
    assert (out / "mae_cdf.png").stat().st_size > 0 and (out / "mae_vs_ce.png").stat().st_size > 0
    table = out / "draws.parquet" if (out / "draws.parquet").exists() else out / "draws.csv"
    assert table.exists()
    if table.suffix == ".csv":
        lines = table.read_text().splitlines()
        assert len(lines) == 1 + 4 * len(MC_CONTROLLERS)


def test_cli_bad_uncertainty_file_is_one_line_and_exit_2(tmp_path, capsys):
    rc = main(["montecarlo", "--samples", "2", "--uncertainty", str(tmp_path / "nope.json"), "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "nope.json" in err
    assert not (tmp_path / "montecarlo.json").exists()
