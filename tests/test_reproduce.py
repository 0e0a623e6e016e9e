"""The reproduce pipeline: metrics.json shape, files, an independent check of LQR on the perturbed
plant, the synthetic default, and bad --data handling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from adaptive_ies.cli import main
from adaptive_ies.models.data import load_teds_csv, synthetic_experiment
from adaptive_ies.studies.figures import plot_sweep
from oracle import oracle_metrics, oracle_run


def _teds_csv():
    """The real experiment (skips, or fails under CI=true, when ../shared is missing)."""
    from conftest import EXPERIMENT_CSV, require_teds

    require_teds()
    return EXPERIMENT_CSV


N_SHORT = 200  # samples of the shortened horizon [s at 1 s]
CTRLS = ("lqr_nominal", "lqr_perturbed", "mrac", "mrac_explicit_d")
CASES = ("no_disturbance", "matched_disturbance")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# The GHX model, written out from spec section 2 (independent of the package's copy).
A = np.array([[-1.27006037e-03, 0.0], [-1.67511974e00, -4.89615042e-03]])
B = np.array([[-0.00083076, 0.00462962], [0.51405729, 0.57604899]])
D = np.array([-0.0022987, 0.68611759])


def _floats(v, n=None):
    assert isinstance(v, list) and all(isinstance(x, float) for x in v), v
    if n is not None:
        assert len(v) == n


def _check_metrics_shape(doc: dict) -> None:
    assert set(doc) >= {"data", "preset", "hyperparameters", "cases", "sweep"}
    d = doc["data"]
    assert isinstance(d["source"], str) and isinstance(d["synthetic"], bool)
    assert isinstance(d["n_samples"], int) and isinstance(d["dt"], float)
    assert isinstance(doc["preset"], str) and isinstance(doc["hyperparameters"], dict)
    assert set(doc["cases"]) == set(CASES)
    for case in CASES:
        ctrls = doc["cases"][case]["controllers"]
        assert set(ctrls) == set(CTRLS)
        for m in ctrls.values():
            for key in ("mae", "itae", "nmae", "nitae"):
                _floats(m[key], 2)
            for key in ("ce_l1", "ce_l2", "nce", "cpu_s", "cpu_s_per_physical_s"):
                assert isinstance(m[key], float), key
    for r in doc["sweep"]:
        assert set(r) >= {"case", "multiplier", "controller", "nmae", "nce"}
        assert r["case"] in CASES and r["controller"] in CTRLS and isinstance(r["multiplier"], float)
        if not r.get("diverged"):
            _floats(r["nmae"], 2)
            assert isinstance(r["nce"], float)


@pytest.fixture(scope="module")
def real_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "out"
    rc = main(["reproduce", "--data", str(_teds_csv()), "--preset", "tuned", "--n-samples", str(N_SHORT),
               "--out", str(out), "--quiet"])
    assert rc == 0
    return out


def test_end_to_end_metrics_json_has_the_issue_shape(real_out):
    doc = json.loads((real_out / "metrics.json").read_text())
    _check_metrics_shape(doc)
    assert doc["data"]["synthetic"] is False and doc["data"]["n_samples"] == N_SHORT
    assert doc["data"]["source"] == "experiment_ghx_formatted.csv"
    assert doc["preset"] == "tuned"
    # the sweep: every case x multiplier x controller, mu from 1.0 to 2.0 in steps of 0.05
    mus = sorted({r["multiplier"] for r in doc["sweep"]})
    np.testing.assert_allclose(mus, np.linspace(1.0, 2.0, 21))
    assert len(doc["sweep"]) == 21 * 2 * 4


def test_lqr_nominal_normalised_metrics_are_exactly_one(real_out):
    doc = json.loads((real_out / "metrics.json").read_text())
    for case in CASES:
        m = doc["cases"][case]["controllers"]["lqr_nominal"]
        assert m["nmae"] == [1.0, 1.0] and m["nitae"] == [1.0, 1.0] and m["nce"] == 1.0
    for r in doc["sweep"]:
        if r["controller"] == "lqr_nominal":
            assert r["nmae"] == [1.0, 1.0] and r["nce"] == 1.0


def test_figures_tables_and_report_are_written(real_out):
    for name in ("fig2_open_loop", "fig3_trajectories", "fig4_sweep", "fig5_parameters", "fig6_inputs"):
        data = (real_out / f"{name}.png").read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name
    for name in ("table3", "table4"):
        assert (real_out / f"{name}.csv").stat().st_size > 0
        assert (real_out / f"{name}.md").read_text().startswith("| ")
    report = (real_out / "report.md").read_text()
    assert "experiment_ghx_formatted.csv" in report and "`tuned`" in report
    for name in ("fig2_open_loop.png", "fig4_sweep.png", "Table 3", "Table 4"):
        assert name in report
    # the paper's published value stands beside ours
    assert "3.033" in (real_out / "table3.md").read_text()
    assert not [p for p in real_out.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("case", CASES)
def test_lqr_perturbed_mae_matches_an_independent_solve_ivp(real_out, case):
    """LQR on the perturbed plant, rebuilt from the spec and integrated by scipy's LSODA."""
    doc = json.loads((real_out / "metrics.json").read_text())
    exp = load_teds_csv(_teds_csv())
    from scipy.signal import savgol_filter

    t = exp.t[:N_SHORT]
    x_ref = savgol_filter(exp.x, 501, 2, axis=0, mode="interp")[:N_SHORT]
    u_ref = exp.u[:N_SHORT]
    Q, R = 10.0 * np.eye(2), 1000.0 * np.eye(2)
    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    mu = 1.5
    Ap, Bp, Dp = A.copy(), B.copy(), D.copy()
    Ap[1, 0] /= mu
    Bp[1, 0] /= mu
    Bp[1, 1] /= mu
    Dp[1] *= mu
    theta_lr = np.eye(2) if case == "matched_disturbance" else np.zeros((2, 2))
    tt, x, _, u, _ = oracle_run(Ap, Bp, Dp, A, B, D, K, t, x_ref, u_ref, theta_lr=theta_lr)
    mae, itae, ce = oracle_metrics(tt, x, x_ref, u)
    got = doc["cases"][case]["controllers"]["lqr_perturbed"]
    np.testing.assert_allclose(got["mae"], mae, rtol=1e-5)
    np.testing.assert_allclose(got["itae"], itae, rtol=1e-5)
    np.testing.assert_allclose(got["ce_l1"], ce, rtol=1e-6)


def test_embedded_default_is_deterministic_and_marked_synthetic(tmp_path):
    a, b = synthetic_experiment(), synthetic_experiment()
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes() and a.t.tobytes() == b.t.tobytes()
    assert a.synthetic and "synthetic" in a.label()
    for k in (1, 2):
        assert main(["reproduce", "--n-samples", "120", "--no-sweep", "--preset", "paper", "--quiet",
                     "--out", str(tmp_path / f"o{k}")]) == 0
    docs = [json.loads((tmp_path / f"o{k}" / "metrics.json").read_text()) for k in (1, 2)]

    def strip_cpu(v):
        if isinstance(v, dict):
            return {k: strip_cpu(x) for k, x in v.items() if "cpu" not in k}
        return v

    assert strip_cpu(docs[0]) == strip_cpu(docs[1])
    assert (tmp_path / "o1" / "table3.md").read_bytes() == (tmp_path / "o2" / "table3.md").read_bytes()
    doc = docs[0]
    assert doc["data"]["synthetic"] is True and "synthetic" in doc["data"]["source"]
    report = (tmp_path / "o1" / "report.md").read_text()
    assert report.startswith("# Reproduction of the paper's GHX study (synthetic data)")
    assert "SYNTHETIC DATA" in report
    assert report.count("(synthetic data)*") == 5  # every figure caption says so


def test_a_diverged_sweep_point_is_drawn_as_such():
    sweep = [{"case": c, "multiplier": mu, "controller": name, "nmae": [1.0, 2.0], "nce": 1.5, "diverged": False}
             for c in CASES for mu in (1.0, 1.5) for name in CTRLS]
    sweep.append({"case": "no_disturbance", "multiplier": 2.0, "controller": "mrac", "nmae": None, "nce": None,
                  "diverged": True})
    axs = plot_sweep(sweep)
    labels = [line.get_label() for line in axs[0, 0].get_lines()]
    assert "MRAC diverged" in labels
    import matplotlib.pyplot as plt

    plt.close(axs[0, 0].figure)


BAD = {
    "missing_file": None,
    "no_columns": "a,b\n1,2\n2,3\n",
    "non_numeric": None,
    "nan_rows": None,
    "non_increasing_time": None,
}


def _bad_csv(kind: str, tmp_path: Path) -> Path:
    header = "time_sec,opening_PV006,mflow_pump_out,T_pump_in,T_heater_out,mflow_GHX_bypass,qghx_kW\n"
    rows = [f"{k},0,0.7,409,536,0.85,6.3\n" for k in range(10)]
    if kind == "missing_file":
        return tmp_path / "nope.csv"
    if kind == "no_columns":
        text = BAD[kind]
    elif kind == "non_numeric":
        rows[3] = "3,0,abc,409,536,0.85,6.3\n"
        text = header + "".join(rows)
    elif kind == "nan_rows":
        rows[4] = "4,0,0.7,409,536,nan,6.3\n"
        text = header + "".join(rows)
    else:
        rows[5] = "3,0,0.7,409,536,0.85,6.3\n"
        text = header + "".join(rows)
    p = tmp_path / f"{kind}.csv"
    p.write_text(text)
    return p


@pytest.mark.parametrize("kind", list(BAD))
def test_bad_data_is_one_error_line_and_nothing_written(kind, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["reproduce", "--data", str(_bad_csv(kind, tmp_path)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("adaptive-ies: error:")
    assert "Traceback" not in err
    assert not out.exists()
    # an existing output folder is left exactly as it was
    out.mkdir()
    (out / "keep.txt").write_text("old")
    assert main(["reproduce", "--data", str(_bad_csv(kind, tmp_path)), "--out", str(out), "--quiet"]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]



def test_embedded_default_tells_the_real_datas_story():
    """On the embedded default, as on the real TEDS test: LQR on the perturbed plant is at least
    2x worse than on the nominal one on both states, and MRAC recovers to within 1.3x."""
    from adaptive_ies.studies.reproduce import run_study
    from adaptive_ies.studies.study import load_preset

    res = run_study(synthetic_experiment(), load_preset("tuned"), multipliers=(), progress=False)
    for case in ("no_disturbance", "matched_disturbance"):
        ctrl = res.metrics["cases"][case]["controllers"]
        assert min(ctrl["lqr_perturbed"]["nmae"]) >= 2.0, (case, ctrl["lqr_perturbed"]["nmae"])
        assert max(ctrl["mrac"]["nmae"]) <= 1.3, (case, ctrl["mrac"]["nmae"])


def test_embedded_default_follows_its_documented_truth():
    """Regenerate the noise-free default from SYNTHETIC_TRUTH with an independently written
    right-hand side (scipy odeint) and compare: the residual is the documented noise."""
    from scipy.integrate import odeint

    from adaptive_ies.models.data import SYNTHETIC_TRUTH as T

    e = synthetic_experiment(1500)
    A, B, D = np.array(T["A"]), np.array(T["B"]), np.array(T["D"])
    dT = e.w[:, 1] - e.w[:, 0]

    def f(x, tt):
        k = min(int(tt), e.n_samples - 1)
        return A @ x + B @ e.u[k] + D + np.array([0.0, T["exogenous_gain"] * (dT[k] - dT[0])])

    x0 = -np.linalg.solve(A, B @ e.u[0] + D)
    x = odeint(f, x0, e.t, rtol=1e-10, atol=1e-10, hmax=1.0)
    resid = e.x - x
    np.testing.assert_allclose(resid.std(axis=0), T["noise_std"], rtol=0.1)
    assert np.all(np.abs(resid.mean(axis=0)) < 4 * np.array(T["noise_std"]) / np.sqrt(e.n_samples) + 1e-3 * np.array(T["noise_std"]))
    # the input profile of the TEDS test: PV006 opens at 316 s, the pump flow dips there
    assert e.u[315, 0] == 0.0 and e.u[316, 0] == 1.0 and e.u[316:400, 1].min() < e.u[:316, 1].min() - 0.2
    assert e.exogenous_names == ("T_pump_in", "T_heater_out")


def test_open_loop_response_matches_a_tight_solve_ivp_with_linear_inputs():
    """The exact first-order-hold response against DOP853 at rtol 1e-12 over the model written out above."""
    from scipy.integrate import solve_ivp

    from adaptive_ies.studies.reproduce import open_loop_response, study_reference

    e = synthetic_experiment()
    ref = study_reference(e, 400)
    got = open_loop_response(e, ref)
    t, u = ref.t, e.u[:ref.n_samples]

    def rhs(tt, x):
        return A @ x + B @ np.array([np.interp(tt, t, u[:, j]) for j in range(2)]) + D

    want = solve_ivp(rhs, (t[0], t[-1]), e.x[0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-12, max_step=1.0).y.T
    assert np.all(np.abs(got - want).max(axis=0) <= 1e-8 * np.abs(want).max(axis=0))


def test_envelope_keeps_every_bins_extremes_in_time_order():
    from adaptive_ies.simulation.results import envelope

    rng = np.random.default_rng(7)
    t = np.arange(10_007) * 0.5
    y = np.cumsum(rng.normal(size=t.size))
    td, yd = envelope(t, y, bins=100)
    assert td.size <= 2 * 100 + 2 and np.all(np.diff(td) > 0)
    assert (td[0], td[-1]) == (t[0], t[-1])
    # every bin of the full series keeps its min and max (bins of ceil(N / 100) samples)
    size = -(-t.size // 100)
    for b in range(100):
        seg = y[b * size:(b + 1) * size]
        kept = yd[(td >= t[b * size]) & (td <= t[min((b + 1) * size, t.size) - 1])]
        assert kept.min() == seg.min() and kept.max() == seg.max()
    short_t, short_y = envelope(t[:150], y[:150], bins=100)
    assert short_t.size == 150 and np.array_equal(short_y, y[:150])


def test_forked_figures_are_the_files_one_process_draws(tmp_path):
    from adaptive_ies.studies.figures import draw_open_loop, study_figures
    from adaptive_ies.studies.reproduce import run_study
    from adaptive_ies.studies.study import load_preset

    result = run_study(synthetic_experiment(), load_preset("tuned"), n_samples=60, multipliers=(1.0,), progress=False)
    one, two, early = tmp_path / "one", tmp_path / "two", tmp_path / "early"
    # Fig. 2 drawn before the simulation, as the command line does while the driver compiles
    drawn = draw_open_loop(result.experiment, result.reference, result.open_loop)
    assert study_figures(result, one, workers=1) == study_figures(result, two, workers=2) \
        == study_figures(result, early, workers=2, drawn=drawn)
    names = sorted(p.name for p in one.iterdir())
    assert len(names) == 5 and names == sorted(p.name for p in two.iterdir()) == sorted(p.name for p in early.iterdir())
    for name in names:
        assert (one / name).read_bytes() == (two / name).read_bytes() == (early / name).read_bytes()


def test_a_forked_warm_up_leaves_the_driver_in_the_disk_cache(tmp_path):
    """The child compiles the driver and exits; the parent then loads every compiled function it
    needs; with a warm cache, no child is started."""
    import os
    import subprocess
    import sys

    code = (
        "import numba.core.event as ev, json, sys\n"
        "from adaptive_ies.studies.reproduce import run_study, warm_up\n"
        "from adaptive_ies.studies.study import load_preset\n"
        "from adaptive_ies.models.data import synthetic_experiment\n"
        "preset = load_preset('tuned')\n"
        "warm = warm_up(preset, multipliers=(1.0,), fork=True)\n"
        "assert warm.pid is not None\n"
        "warm.join()  # compiles the metrics here, waits for the driver\n"
        "with ev.install_recorder('numba:compile') as rec:\n"
        "    run_study(synthetic_experiment(), preset, n_samples=40, multipliers=(1.0,), progress=False)\n"
        "again = warm_up(preset, multipliers=(1.0,), fork=True)  # the cache holds it all now\n"
        "assert again.pid is None and not again.compiling\n"
        "print(json.dumps(sorted({str(e.data['dispatcher']) for _, e in rec.buffer if e.is_start})))\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True,
                         timeout=900)
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert compiled == [], f"compiled in the parent: {compiled}"


def test_a_tracker_of_another_model_is_refused():
    from adaptive_ies.control.lqr import LQRTracker
    from adaptive_ies.exceptions import ValidationError
    from adaptive_ies.models.linear import ghx_model
    from adaptive_ies.studies.study import ghx_case

    with pytest.raises(ValidationError, match="another model"):
        ghx_case("no_disturbance", 1.5, nominal=ghx_model(), tracker=LQRTracker(ghx_model()))


def test_without_fork_the_warm_up_is_a_thread_and_the_study_is_the_same():
    from adaptive_ies.studies.reproduce import run_study, warm_up
    from adaptive_ies.studies.study import load_preset

    preset = load_preset("tuned")
    plain = run_study(synthetic_experiment(), preset, n_samples=40, multipliers=(1.0,), progress=False)
    warm = warm_up(preset, multipliers=(1.0,), fork=False)
    assert warm.pid is None and warm.thread is not None
    warmed = run_study(synthetic_experiment(), preset, n_samples=40, multipliers=(1.0,), progress=False,
                       ready=lambda reference, open_loop: warm.join())
    assert not warm.compiling

    def strip_cpu(v):
        if isinstance(v, dict):
            return {k: strip_cpu(x) for k, x in v.items() if "cpu" not in k}
        return v

    assert strip_cpu(plain.metrics) == strip_cpu(warmed.metrics)
