"""Monte Carlo at the plant's rate (``--rate 1s``): the same draws everywhere, wmae and the actuator
metrics against formulas written here, and the command line."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest

from adaptive_ies.cli import main
from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.control.mrac import MRACSettings, mrac_controller
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.basis import named_basis
from adaptive_ies.models.data import synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.studies.montecarlo import (ACTUATOR_METRICS, MC_CONTROLLERS, MonteCarloSettings, box_uncertainty,
                                             run_montecarlo)
from adaptive_ies.studies.study import StudyPreset

PRESET = StudyPreset("test", gamma=10.0, q_lyap=1e-6)


@pytest.fixture(scope="module")
def short_ref():
    return synthetic_experiment().reference().truncate(160)


def _same(a, b):
    for name in ("values", "nmae", "nce", "diverged", "out_of_bounds", "bound_excess", "wmae"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for key in ACTUATOR_METRICS:
        np.testing.assert_array_equal(a.actuator[key], b.actuator[key], err_msg=key)


def test_sampled_study_is_the_same_in_one_process_two_processes_and_on_dask(short_ref):
    unc = box_uncertainty(ghx_model())
    settings = MonteCarloSettings(samples=6, seed=4, preset=PRESET, chunk_size=2, rate="1s")
    one = run_montecarlo(short_ref, unc, settings, workers=1)
    two = run_montecarlo(short_ref, unc, settings, workers=2)
    _same(one, two)
    assert one.info["rate"] == "1s" and one.info["actuators"] == ghx_actuators().to_dict()
    if os.environ.get("CI", "").lower() != "true":
        pytest.importorskip("distributed", reason="the Dask scale-out needs pip install 'adaptive-ies[dask]'")
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, processes=False, threads_per_worker=1, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        on_dask = run_montecarlo(short_ref, unc, settings, scheduler=client)
    _same(one, on_dask)


def _hf_share(u, f_cut=0.05):
    """The share of the power above ``f_cut`` of a 1 s series: linear detrend, |rfft|^2, one-sided."""
    k = np.arange(u.size)
    resid = u - np.polyval(np.polyfit(k, u, 1), k)
    p = np.abs(np.fft.rfft(resid)) ** 2
    p[1:-1 if u.size % 2 == 0 else None] *= 2.0
    f = np.fft.rfftfreq(u.size, d=1.0)
    total = p[f > 0].sum()
    return 0.0 if total <= 1e-24 * max(np.max(np.abs(u)), 1e-300) ** 2 else p[f > f_cut].sum() / total


def test_wmae_and_actuator_metrics_of_a_draw_match_formulas_written_here(short_ref):
    nom = ghx_model()
    unc = box_uncertainty(nom)
    res = run_montecarlo(short_ref, unc, MonteCarloSettings(samples=3, seed=9, preset=PRESET, chunk_size=3, rate="1s"),
                         workers=1)
    draw, c = 1, MC_CONTROLLERS.index("mrac")
    # the draw's plant, written out: the paper's four coefficients A[1,0], B[1,0], B[1,1], D[1]
    a, b0, b1, d = res.values[draw]
    A, B, D = nom.A.copy(), nom.B.copy(), nom.D.copy()
    A[1, 0], B[1, 0], B[1, 1], D[1] = a, b0, b1, d
    basis = named_basis("sin", 2)
    plant = Plant(nom.with_matrices(A=A, B=B, D=D), nom, theta_nl=np.zeros((2, 2)), basis=basis)
    ctl = mrac_controller(plant, MRACSettings(gamma=PRESET.gamma, q_lyap=PRESET.q_lyap, sigma=PRESET.sigma, basis=basis),
                          tracker=LQRTracker(nom, PRESET.Q, PRESET.R))
    act = ghx_actuators()
    run = simulate_sampled([plant], [ctl], short_ref, actuators=act, engine="python").runs[0]
    mae = np.abs(run.x - short_ref.x_ref).mean(axis=0)
    span = short_ref.x_ref.max(axis=0) - short_ref.x_ref.min(axis=0)
    np.testing.assert_allclose(res.wmae[draw, c], np.sum(mae / span), rtol=1e-10)
    u = run.u
    at_limit = ((u <= act.lower + 1e-6 * (act.upper - act.lower)) | (u >= act.upper - 1e-6 * (act.upper - act.lower)))
    np.testing.assert_allclose(res.actuator["time_at_limit"][draw, c], at_limit.mean(axis=0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(res.actuator["travel"][draw, c], np.abs(np.diff(u, axis=0)).sum(axis=0), rtol=1e-10)
    np.testing.assert_allclose(res.actuator["peak_rate"][draw, c], np.abs(np.diff(u, axis=0)).max(axis=0), rtol=1e-10)
    np.testing.assert_allclose(res.actuator["hf_share"][draw, c], [_hf_share(u[:, i]) for i in range(2)], rtol=1e-8,
                               atol=1e-12)
    summary = res.summary()["mrac"]
    assert set(summary["wmae"]) == {"p5", "p50", "p95"}
    assert set(summary["actuators"]) == set(nom.input_names)
    assert set(summary["actuators"][nom.input_names[0]]) == set(ACTUATOR_METRICS)


def test_the_1s_rate_needs_a_reference_on_a_1_s_grid(short_ref):
    coarse = replace(short_ref, t=short_ref.t * 2.0)
    with pytest.raises(ValidationError, match="every 1 s"):
        run_montecarlo(coarse, box_uncertainty(ghx_model()), MonteCarloSettings(samples=2, preset=PRESET, rate="1s"),
                       workers=1)
    with pytest.raises(ValidationError, match="rate"):
        MonteCarloSettings(rate="2s")


def test_cli_rate_1s_reports_wmae_and_the_actuator_metrics(tmp_path, capsys):
    out = tmp_path / "mc"
    rc = main(["montecarlo", "--rate", "1s", "--samples", "2", "--horizon", "80", "--chunk-size", "1", "--workers", "1",
               "--seed", "3", "--out", str(out), "--no-progress"])
    assert rc == 0
    doc = json.loads((out / "montecarlo.json").read_text())
    assert doc["rate"] == "1s"
    for name in MC_CONTROLLERS:
        entry = doc["controllers"][name]
        assert set(entry["wmae"]) == {"p5", "p50", "p95"}
        for metrics in entry["actuators"].values():
            assert set(metrics) == set(ACTUATOR_METRICS)
    assert (out / "wmae_cdf.png").stat().st_size > 0
    assert "wmae" in capsys.readouterr().out
