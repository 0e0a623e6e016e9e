"""Any policy as the nominal controller (adaptive_ies.online.policy): a linear policy equal to the LQR
is the MRAC around the LQR tracker; a saturated LQR policy is tracked better with the augmentation."""

import numpy as np
import pytest
import scipy.linalg

from adaptive_ies import LQRTracker, MRACSettings, Plant, ghx_model, mrac_controller, perturb
from adaptive_ies.exceptions import AdaptiveIESError
from adaptive_ies.models.data import ReferenceTrajectory, synthetic_experiment
from adaptive_ies.online.policy import policy_controller
from adaptive_ies.online.sampled import simulate_sampled

DT, T_END = 0.1, 1000.0  # 10 Hz: the sampled law at Gamma Q_lyap = 1e-4 needs it (docs/online.md)


@pytest.fixture(scope="module")
def setting():
    r0 = synthetic_experiment().reference()
    t = np.arange(0.0, T_END + 1e-9, DT)
    ref = ReferenceTrajectory(t, np.column_stack([np.interp(t, r0.t, c) for c in r0.x_ref.T]),
                              np.column_stack([np.interp(t, r0.t, c) for c in r0.u_ref.T]))
    nom = ghx_model()
    P = scipy.linalg.solve_continuous_are(nom.A, nom.B, 10.0 * np.eye(2), 1000.0 * np.eye(2))
    K = nom.B.T @ P / 1000.0  # scipy's Riccati solution, independent of the package's LQR
    return ref, nom, K


class Alone:
    """The policy by itself as a sampled controller."""

    def __init__(self, policy):
        self.policy = policy

    def step(self, t, x, x_ref, u_ref):
        return self.policy(np.concatenate([x, x_ref, u_ref]))


def _wmae(run, ref):
    return float(np.sum(np.mean(np.abs(run.x - ref.x_ref), axis=0) / np.ptp(ref.x_ref, axis=0)))


def test_a_linear_policy_equal_to_the_lqr_is_the_mrac_around_the_lqr(setting):
    ref, nom, K = setting
    plant = Plant(perturb(nom, 1.5), nom, theta_nl=np.eye(2))
    settings = MRACSettings(gamma=30.0, q_lyap=1e-6, explicit_d=True)
    tracker = LQRTracker(nom, 10.0, 1000.0)
    lqr_path = simulate_sampled([plant], [mrac_controller(plant, settings, tracker=tracker)], ref).runs[0]
    pc = policy_controller(plant, lambda o: -K @ (o[:2] - o[2:4]) + o[4:6], settings, tracker=tracker)
    res = simulate_sampled([plant], [pc], ref).runs[0]
    span_x, span_u = np.ptp(lqr_path.x, axis=0), np.ptp(lqr_path.u, axis=0)
    assert np.max(np.abs(res.x - lqr_path.x) / span_x) < 1e-9
    assert np.max(np.abs(res.u - lqr_path.u) / span_u) < 1e-9
    assert np.max(np.abs(pc.theta - lqr_path.theta[-1])) < 1e-9 * np.max(np.abs(lqr_path.theta))


def test_a_saturated_lqr_policy_is_tracked_better_with_the_augmentation(setting):
    ref, nom, K = setting
    s = np.array([0.3, 0.3])

    def saturated(o):  # the LQR's correction saturated smoothly at +-0.3 of each input
        return o[4:6] + s * np.tanh(-K @ (o[:2] - o[2:4]) / s)

    plant = Plant(perturb(nom, 1.5), nom)
    alone = simulate_sampled([plant], [Alone(saturated)], ref)
    pc = policy_controller(plant, saturated, MRACSettings(gamma=100.0, q_lyap=1e-6, explicit_d=True), K=K)
    aug = simulate_sampled([plant], [pc], ref)
    assert not aug.diverged[0] and not alone.diverged[0]
    run = aug.runs[0]
    assert np.max(np.abs(run.u)) < 5.0  # bounded input
    assert np.max(np.abs(run.x - ref.x_ref) / np.ptp(ref.x_ref, axis=0)) < 2.0  # bounded tracking error
    assert _wmae(run, ref) < 0.8 * _wmae(alone.runs[0], ref)


def test_bad_policies_and_gains_are_clear_errors(setting):
    ref, nom, K = setting
    plant = Plant(perturb(nom, 1.5), nom)
    with pytest.raises(AdaptiveIESError, match="callable"):
        policy_controller(plant, 3.0, K=K)
    with pytest.raises(AdaptiveIESError, match="K="):
        policy_controller(plant, lambda o: o[4:6])
    with pytest.raises(AdaptiveIESError, match="Hurwitz"):
        policy_controller(plant, lambda o: o[4:6], K=-100 * K)
    pc = policy_controller(plant, lambda o: np.array([np.nan, 0.0]), K=K)
    with pytest.raises(AdaptiveIESError, match="policy"):
        pc.step(0.0, ref.x_ref[0], ref.x_ref[0], ref.u_ref[0])
