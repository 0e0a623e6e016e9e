"""The ``noisy`` case of the deployment study and the long run (issue 22, item 4).

Oracles: an exact zero-order-hold loop written here (matrix exponential, a static feedback fed the
noisy measurement) for ``simulate_sampled(measurement_noise=...)``; the drift and the per-period MAE
recomputed here from the run's arrays; the projection ball of ``mrac_protected``'s settings as an
upper bound no bounded law can cross, and the unprotected MRAC as the negative control the drift
measure must tell apart.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.data import ReferenceTrajectory, synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.noise import estimate_noise
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.studies.deploy import ADAPTIVE_LAWS, ONE_STEP_ROWS, SUPERVISED, _case_controllers, protected_settings
from adaptive_ies.studies.noisy import KALMAN_SUFFIX, boundedness, law_parameters, long_run, repeated_reference
from adaptive_ies.studies.reproduce import study_reference
from adaptive_ies.studies.references import feasible_reference
from adaptive_ies.studies.study import ghx_case, load_preset


class _Feedback:
    """u = u_ref - K (y - x_ref), with y what the loop passes in."""

    def __init__(self, K):
        self.K, self.seen = np.asarray(K, float), []

    def step(self, t, x, x_ref, u_ref):
        self.seen.append(np.array(x))
        return u_ref - self.K @ (x - x_ref)


def _task(T=60):
    m = ghx_model()
    t = np.arange(T, dtype=float)
    xr = np.column_stack([0.4 + 0.05 * np.sin(t / 9), 100 + 10 * np.cos(t / 13)])
    ur = np.column_stack([0.5 + 0.1 * np.sin(t / 7), 0.5 + 0.05 * np.cos(t / 11)])
    return m, t, xr, ur


def test_measurement_noise_reaches_the_controller_only():
    m, t, xr, ur = _task()
    K = np.array([[0.5, 0.001], [0.2, 0.002]])
    noise = np.random.default_rng(0).normal(0, 1, (3, t.size, 2)) * [0.01, 2.0]
    ctrls = [_Feedback(K) for _ in range(3)]
    res = simulate_sampled([Plant.nominal_plant(m)] * 3, ctrls, ReferenceTrajectory(t, xr, ur),
                           measurement_noise=noise)
    # the exact ZOH loop: the plant integrates the true state, the controller sees x + noise
    n = 2
    M = expm(np.block([[m.A, np.column_stack([m.B, m.D])], [np.zeros((3, n + 3))]]))
    Ad, Bd, dd = M[:n, :n], M[:n, n:n + 2], M[:n, n + 2]
    for i in range(3):
        x = xr[0].copy()
        X, U = [], []
        for k in range(t.size):
            u = ur[k] - K @ (x + noise[i, k] - xr[k])
            X.append(x.copy())
            U.append(u)
            x = Ad @ x + Bd @ u + dd
        run = res.runs[i]
        np.testing.assert_allclose(run.x, X, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(run.u, U, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(np.array(ctrls[i].seen), np.array(X) + noise[i], rtol=1e-8, atol=1e-8)
        # metrics of the true state, not the measurement
        np.testing.assert_allclose(res.metrics[i].mae, np.abs(np.array(X) - xr).mean(axis=0), rtol=1e-9)


def test_one_noise_array_serves_every_run_and_zero_noise_changes_nothing():
    m, t, xr, ur = _task(30)
    ref = ReferenceTrajectory(t, xr, ur)
    K = np.array([[0.5, 0.001], [0.2, 0.002]])
    noise = np.random.default_rng(1).normal(0, 1, (t.size, 2)) * [0.01, 2.0]
    res = simulate_sampled([Plant.nominal_plant(m)] * 2, [_Feedback(K), _Feedback(K)], ref, measurement_noise=noise)
    np.testing.assert_array_equal(res.runs[0].x, res.runs[1].x)
    a = simulate_sampled([Plant.nominal_plant(m)], [_Feedback(K)], ref).runs[0]
    b = simulate_sampled([Plant.nominal_plant(m)], [_Feedback(K)], ref, measurement_noise=np.zeros((t.size, 2))).runs[0]
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, res.runs[0].x)


@pytest.mark.parametrize("noise, words", [(np.zeros((5, 2)), "expected shape"), (np.full((30, 2), np.nan), "non-finite")])
def test_bad_noise_is_refused(noise, words):
    m, t, xr, ur = _task(30)
    with pytest.raises(ValidationError, match=words):
        simulate_sampled([Plant.nominal_plant(m)], [_Feedback(np.zeros((2, 2)))], ReferenceTrajectory(t, xr, ur),
                         measurement_noise=noise)


def test_repeated_reference_and_boundedness_against_a_hand_computation():
    m, t, xr, ur = _task(50)
    rep = repeated_reference(ReferenceTrajectory(t, xr, ur), 4)
    assert rep.n_samples == 200 and np.allclose(np.diff(rep.t), 1.0)
    np.testing.assert_array_equal(rep.x_ref[150:], xr)
    rng = np.random.default_rng(2)
    x = rep.x_ref + rng.normal(0, 1, (200, 2)) * [0.01, 1.0]
    theta = np.cumsum(rng.normal(0, 1, (200, 3)), axis=0)
    span = np.array([0.1, 20.0])
    b = boundedness(rep.t, x, rep.x_ref, theta, 50, span, transient_s=10)
    assert b["drift"] == pytest.approx(np.sqrt(np.sum((theta[199] - theta[99]) ** 2)))
    first = np.mean(np.abs(x[10:50] - rep.x_ref[10:50]), axis=0)
    last = np.mean(np.abs(x[160:200] - rep.x_ref[160:200]), axis=0)
    np.testing.assert_allclose(b["mae_first"], first)
    np.testing.assert_allclose(b["mae_last"], last)
    assert b["wmae_ratio_last_first"] == pytest.approx(np.sum(last / span) / np.sum(first / span))
    second = np.mean(np.abs(x[60:100] - rep.x_ref[60:100]), axis=0)
    assert b["wmae_per_period"][1] == pytest.approx(np.sum(second / span))
    assert b["wmae_ratio_last_second"] == pytest.approx(np.sum(last / span) / np.sum(second / span))
    assert b["drift_per_period"][0] == 0 and b["drift_per_period"][3] == pytest.approx(
        np.linalg.norm(theta[199] - theta[49]))
    with pytest.raises(ValidationError, match="even number of periods"):
        boundedness(rep.t[:150], x[:150], rep.x_ref[:150], theta[:150], 50, span)


def _repeated_task(n_samples: int, repeats: int):
    exp = synthetic_experiment()
    act = ghx_actuators()
    ref = feasible_reference(study_reference(exp, n_samples), ghx_case().nominal, act)
    return exp, act, ref, repeated_reference(ref, repeats)


def test_protected_laws_stay_in_their_ball_where_an_unprotected_law_drifts():
    """600 s of the embedded data's feasible reference repeated 4 times, mu = 1.5, the measured noise,
    no supervisor (the laws' own protections alone). The bound is the projection ball of
    mrac_protected's settings (radius per block about the nominal gains): a law that respects it
    cannot move further than its diameter between any two samples. The unprotected MRAC (the
    study's ``mrac``: no projection, no leakage, no augmented error) is the negative control: the
    same measure must find it drifting far beyond that ball, and still growing from period to period."""
    exp, act, ref, rep = _repeated_task(600, 4)
    span = np.ptp(ref.x_ref, axis=0)
    noise = estimate_noise(exp).sample(rep.n_samples, np.random.default_rng(23))
    cc = _case_controllers("no_disturbance", 1.5, load_preset("tuned"), ["mrac", "mrac_protected", "mrac_cl"], act,
                           act.clip(ref.u_ref[0]), span)
    names = list(cc)
    res = simulate_sampled([cc[n][0] for n in names], [cc[n][1] for n in names], rep, actuators=act,
                           measurement_noise=noise)
    b = {n: boundedness(run.t, run.x, rep.x_ref, law_parameters(run), ref.n_samples, span, 150)
         for n, run in zip(names, res.runs)}
    assert not res.diverged.any()
    radii = [v for v in protected_settings().projection.values() if v]
    ball = 2 * np.sqrt(np.sum(np.square(radii)))
    for name in ("mrac_protected", "mrac_cl"):
        assert max(b[name]["drift_per_period"]) <= ball and b[name]["drift"] <= ball, (name, b[name])
    per = b["mrac"]["drift_per_period"]
    assert b["mrac"]["drift"] > 100 * ball and per[3] > per[2] > per[1] > 0


def test_long_run_rows_for_every_law_with_and_without_supervisor_and_a_noise_free_control():
    exp, act, ref, _ = _repeated_task(200, 2)
    out = long_run(ref, estimate_noise(exp), preset=load_preset("tuned"), actuators=act, multipliers=(1.2,),
                   repeats=2)
    assert out["samples"] == 400 and out["transient_s"] == 50.0  # a quarter of the short period
    got = {(r["controller"], r["supervised"]) for r in out["rows"]}
    want = {(n, s) for n in ADAPTIVE_LAWS for s in ((True, False) if n in SUPERVISED else (False,))}
    want |= {(n + suffix, False) for n, adapts in ONE_STEP_ROWS.items() if adapts for suffix in ("", KALMAN_SUFFIX)}
    assert got == want
    for r in out["rows"]:
        assert {"drift", "drift_noise_free", "wmae_first", "wmae_last", "wmae_last_noise_free", "mae_first"} <= set(r)
        assert len(r["drift_per_period"]) == 2 and not r["diverged"]
        if r["controller"].startswith("osa_"):  # the one-step rows' recorded estimate, not an empty one
            assert r["theta_norm_half"] > 0
