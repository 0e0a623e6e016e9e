"""The README's headline table, held to an independent computation on the whole real experiment.

The table of normalised MAE and CE against the paper (README, "Reproducing the paper") is
recomputed here from the spec alone: the GHX matrices of spec section 2, the LQR by scipy's
Riccati solver, ``P_l`` by scipy's Lyapunov solver, the paper's initial estimates (Table 2) and the
closed loop integrated by LSODA (``tests/oracle.py``), over all 5,251 samples. The package's
``reproduce`` must give the same metrics, and the README must print them. The paper's column must
be the paper's published numbers (spec section 4).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov
from scipy.signal import savgol_filter

from adaptive_ies.cli import main
from conftest import EXPERIMENT_CSV, REPO, require_teds
from oracle import GHX_A, GHX_B, GHX_D, ghx_perturbed, oracle_metrics, oracle_run

A, B, D = GHX_A, GHX_B, GHX_D
MU = 1.5
# the shipped tuned preset, as the README states it (Gamma = 100, Q_lyap = 3.16e-6, sigma = 0)
GAMMA, Q_LYAP = 100.0, 3.16e-6
# the paper's published normalised MAE (spec section 4): case -> controller -> (m_dot_bypass, Q_ghx)
PAPER = {"no disturbance": {"LQR + MRAC": (1.208, 4.239), "+ explicit D": (1.134, 2.915)},
         "with disturbance": {"LQR + MRAC": (1.311, 4.525), "+ explicit D": (1.194, 3.0178)}}
CASES = {"no disturbance": ("no_disturbance", 0.0), "with disturbance": ("matched_disturbance", 1.0)}
CONTROLLERS = {"LQR + MRAC": ("mrac", False), "+ explicit D": ("mrac_explicit_d", True)}


def _readme_table():
    """``(case, controller) -> (nmae pair, nce)`` from the README's table of ours against the paper."""
    rows = {}
    for line in (REPO / "README.md").read_text().splitlines():
        m = re.match(r"\| (no disturbance|with disturbance) \| (LQR \+ MRAC|\+ explicit D) \| \(([\d.]+), ([\d.]+)\) "
                     r"\| \(([\d.]+), ([\d.]+)\) \| ([\d.]+) \|", line)
        if m:
            rows[(m[1], m[2])] = ((m[3], m[4]), (m[5], m[6]), m[7])
    return rows


@pytest.fixture(scope="module")
def oracle():
    """The oracle's raw metrics for LQR on the nominal model and both MRAC variants in both cases."""
    require_teds()
    raw = np.genfromtxt(EXPERIMENT_CSV, delimiter=",", names=True)
    t = raw["time_sec"]
    x_ref = savgol_filter(np.column_stack([raw["mflow_GHX_bypass"], raw["qghx_kW"]]), 501, 2, axis=0, mode="interp")
    u_ref = np.column_stack([raw["opening_PV006"], raw["mflow_pump_out"]])
    Q, R = 10.0 * np.eye(2), 1000.0 * np.eye(2)
    K = np.linalg.solve(R, B.T @ solve_continuous_are(A, B, Q, R))
    A_h = A - B @ K
    P_l = solve_continuous_lyapunov(A_h.T, -Q_LYAP * np.eye(2))
    Ap, Bp, Dp = ghx_perturbed(MU)
    lam0_inv = np.linalg.inv(0.8 * np.linalg.solve(B, Bp))  # Table 2: Lambda_0 = 0.8 Lambda
    out = {"lqr_nominal": oracle_metrics(*_xu(oracle_run(A, B, D, A, B, D, K, t, x_ref, u_ref), x_ref))}
    for label, (case, lr) in CASES.items():
        theta_lr = lr * np.eye(2)
        for name, (ctl, explicit) in CONTROLLERS.items():
            blocks = [lam0_inv, -lam0_inv @ (0.75 * theta_lr), -K]
            if explicit:
                blocks.append(-lam0_inv @ (0.75 * np.linalg.solve(B, Dp - D))[:, None])
            run = oracle_run(Ap, Bp, Dp, A, B, D, K, t, x_ref, u_ref, theta_lr=theta_lr, gamma=GAMMA, P_l=P_l,
                             theta0=np.hstack(blocks), explicit_d=explicit)
            out[(case, ctl)] = oracle_metrics(*_xu(run, x_ref))
    return out


def _xu(run, x_ref):
    t, x, _, u, _ = run
    return t, x, x_ref, u


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    require_teds()
    out = tmp_path_factory.mktemp("headline") / "out"
    assert main(["reproduce", "--data", str(EXPERIMENT_CSV), "--preset", "tuned", "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("case", [c for c, _ in CASES.values()])
@pytest.mark.parametrize("ctl", [c for c, _ in CONTROLLERS.values()])
def test_reproduce_mrac_on_the_whole_experiment_matches_the_lsoda_oracle(study, oracle, case, ctl):
    got = study["cases"][case]["controllers"][ctl]
    mae, itae, ce = oracle[(case, ctl)]
    assert study["data"]["n_samples"] == 5251
    np.testing.assert_allclose(got["mae"], mae, rtol=1e-4)
    np.testing.assert_allclose(got["itae"], itae, rtol=1e-4)
    np.testing.assert_allclose(got["ce_l1"], ce, rtol=1e-5)


def test_the_readme_table_prints_what_the_oracle_computes_and_what_the_paper_published(oracle):
    rows = _readme_table()
    assert set(rows) == {(c, k) for c in CASES for k in CONTROLLERS}, "README table rows missing"
    base_mae, _, base_ce = oracle["lqr_nominal"]
    for (label, name), (ours, paper, nce) in rows.items():
        case, _ = CASES[label]
        mae, _, ce = oracle[(case, CONTROLLERS[name][0])]
        # the README prints 3 decimals of the normalised MAE and 2 of the normalised CE
        np.testing.assert_allclose([float(v) for v in ours], mae / base_mae, atol=0.0005 + 1e-9, err_msg=f"{label}, {name}")
        assert abs(float(nce) - ce / base_ce) <= 0.005 + 1e-9, (label, name, nce, ce / base_ce)
        assert tuple(float(v) for v in paper) == PAPER[label][name]
