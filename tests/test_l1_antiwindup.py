"""The L1 predictor on the applied input (``L1Settings.predictor_input = "applied"``): an anti-windup.

Held to an independent implementation of the sampled piecewise-constant law through saturating,
rate-limited actuators (``tests/oracle_l1_sampled.py``: numpy and scipy's matrix exponential, no
package code), for both predictor inputs; the behaviour the option is for (the command stays near
the actuators' range where the default winds up); and the law unchanged, bit for bit, where there
is no actuator model.
"""

from __future__ import annotations

import numpy as np
import pytest
from oracle_l1_sampled import l1_sampled_oracle
from scipy.linalg import solve_continuous_are

from adaptive_ies.control.l1 import L1Settings
from adaptive_ies.control.mrac import ReferenceModel, l1_controller
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.actuators import Actuators
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.simulation.simulate import simulate

# a two-state, two-input plant whose inputs act at 60 % and 70 % of the nominal model's, with a
# matched error in A: the adaptive share must make up 40 % of every input
A_R = np.array([[-0.5, 0.2], [0.1, -1.0]])
B_R = np.array([[1.0, 0.2], [0.0, 0.8]])
THETA = np.array([[0.1, -0.05], [0.0, 0.1]])
LAM = np.diag([0.6, 0.7])
A_TRUE, B_TRUE = A_R + B_R @ THETA, B_R @ LAM
# the first input's upper limit is below what the second stretch of the command asks for
LOWER, UPPER, RATE = np.array([-1.0, -1.0]), np.array([0.5, 1.0]), np.array([0.5, 0.5])
T_S, OMEGA = 0.5, 0.3


def _ramp(t, t0, t1, t2, t3):
    """0 before t0, up to 1 at t1, 1 until t2, down to 0 at t3."""
    return np.clip((t - t0) / (t1 - t0), 0, 1) * np.clip((t3 - t) / (t3 - t2), 0, 1)


def _case(n_samples=400):
    K = np.linalg.solve(np.eye(2), B_R.T @ solve_continuous_are(A_R, B_R, np.eye(2), np.eye(2)))
    A_m = A_R - B_R @ K
    t = np.arange(n_samples) * T_S
    # the command of the reference model: the first input saturates at its upper limit from about
    # 20 s to 130 s (the adaptive share makes up the inputs' 60-70 % gain)
    r = np.zeros((t.size, 2))
    r[:, 0] = 0.9 * _ramp(t, 10, 30, 120, 140)
    r[:, 1] = -0.5 * _ramp(t, 50, 70, 150, 170)
    ref = ReferenceTrajectory(t=t, x_ref=np.zeros((t.size, 2)), u_ref=r)
    plant = Plant(model=LinearModel(A=A_TRUE, B=B_TRUE), nominal=LinearModel(A=A_R, B=B_R))
    return K, A_m, ref, plant


def _controller(plant, A_m, predictor_input):
    settings = L1Settings(law="piecewise", sample_period=T_S, bandwidth=OMEGA, predictor_input=predictor_input)
    return l1_controller(plant, settings, reference=ReferenceModel.given(A_m, B_R))


@pytest.fixture(scope="module")
def runs():
    K, A_m, ref, plant = _case()
    act = Actuators(lower=LOWER, upper=UPPER, rate=RATE)
    ctls = [_controller(plant, A_m, p) for p in ("command", "applied")]
    res = simulate_sampled([plant, plant], ctls, ref, actuators=act, x0=[0.0, 0.0])
    oracles = [l1_sampled_oracle(A_TRUE, B_TRUE, np.zeros(2), A_R, B_R, A_m, OMEGA, ref.t, ref.u_ref, [0.0, 0.0],
                                 LOWER, UPPER, RATE, applied=p == "applied") for p in ("command", "applied")]
    return ref, res, oracles


@pytest.mark.parametrize("which", [0, 1], ids=["command", "applied"])
def test_sampled_l1_through_saturating_actuators_matches_the_oracle(runs, which):
    """Both predictor inputs, sample by sample, to 1e-6 of each signal's range (the package integrates
    the predictor and the plant by DOPRI5 at its tolerances, the oracle exactly)."""
    _, res, oracles = runs
    run, o = res.runs[which], oracles[which]
    assert not res.diverged[which]
    for got, want in ((run.x, o["x"]), (run.extra["u_cmd"], o["u_cmd"]), (run.u, o["u"]),
                      (run.extra["l1_xhat"], o["xhat"]), (run.extra["l1_filter"], o["chi"])):
        scale = np.maximum(np.ptp(want, axis=0), 1e-3)
        assert np.all(np.abs(got - want) <= 1e-6 * scale), np.abs(got - want).max(axis=0) / scale


def test_predictor_on_the_applied_input_keeps_the_command_near_the_range(runs):
    """The default predictor integrates the shortfall into ``sigmahat`` and the command winds up past
    the range widened by a quarter of its span; on the applied input it stays within that band."""
    _, res, _ = runs
    lo, hi = LOWER - 0.25 * (UPPER - LOWER), UPPER + 0.25 * (UPPER - LOWER)
    default, aw = res.runs[0].extra["u_cmd"], res.runs[1].extra["u_cmd"]
    assert np.any(default < lo) or np.any(default > hi)
    assert np.all(aw >= lo) and np.all(aw <= hi), (aw.min(axis=0), aw.max(axis=0))


def test_without_an_actuator_model_both_predictor_inputs_are_the_same_law_bit_for_bit():
    """Continuous loop without limits (``u = u_cmd``) and the sampled loop without actuators."""
    K, A_m, ref, plant = _case(120)
    a, b = (_controller(plant, A_m, p) for p in ("command", "applied"))
    ca, cb = simulate(plant, a, ref, x0=[0.0, 0.0]), simulate(plant, b, ref, x0=[0.0, 0.0])
    for name in ("x", "u", "x_r"):
        assert np.array_equal(getattr(ca, name), getattr(cb, name))
    assert np.array_equal(ca.extra["l1_xhat"], cb.extra["l1_xhat"])
    sa = simulate_sampled([plant, plant], [a, b], ref, x0=[0.0, 0.0])
    assert np.array_equal(sa.runs[0].x, sa.runs[1].x) and np.array_equal(sa.runs[0].u, sa.runs[1].u)


def test_bad_predictor_input_is_refused():
    with pytest.raises(ValidationError, match=r"l1.predictor_input: expected one of 'command', 'applied'"):
        L1Settings(predictor_input="applyed")
    with pytest.raises(ValidationError, match="l1.predictor_input"):
        L1Settings(predictor_input=1)


def _l1_toml(predictor_input: str) -> str:
    return f"""
[nominal]
A = [[-1.0]]
B = [[1.0]]
[plant]
A = [[-1.2]]
B = [[0.7]]
basis = "none"
[reference]
kind = "model"
A_m = [[-2.0]]
B_m = [[1.0]]
command = ["1.0"]
t_end = 2.0
dt = 0.5
[controller]
kind = "l1"
law = "piecewise"
sample_period = 0.5
basis = "none"
predictor_input = "{predictor_input}"
[actuators]
lower = -0.5
upper = 0.5
"""


def test_scenario_key_predictor_input():
    import tomllib

    from adaptive_ies.studies.scenario import parse_scenario

    sc = parse_scenario(tomllib.loads(_l1_toml("applied")))
    assert sc.controller.l1.settings.predictor_input == "applied"
    with pytest.raises(ValidationError, match="predictor_input"):
        parse_scenario(tomllib.loads(_l1_toml("measured")))


def test_fmu_export_takes_the_default_predictor_only():
    from adaptive_ies.fmu.law import sampled_law

    _, A_m, _, plant = _case(10)
    law = sampled_law(_controller(plant, A_m, "command"))
    assert law.l1 is not None and law.l1_order == 1
    with pytest.raises(ValidationError, match="predictor_input"):
        sampled_law(_controller(plant, A_m, "applied"))
