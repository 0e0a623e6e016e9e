"""The supervisor and the added laws, as the laws declare it (``Law.gives_input``, ``Law.rearm``):
a trip switches L1's input off (the input is the nominal law ``Theta_nominal xi`` with ``xi`` built
here from the design's ``K_r`` and the call's measurement) and freezes its states; ``rearm()``
switches it on again with the predictor restarted at the last good measurement (the input then
exceeds the nominal law by the filter's output, the law's definition ``u = Theta xi + u_ad``); a
restored tripped record keeps it off; ``law_states`` reads each law's declared outputs."""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_ies.control.concurrent import ConcurrentSettings
from adaptive_ies.control.l1 import L1Settings
from adaptive_ies.control.mrac import MRACSettings, l1_controller, mrac_controller
from adaptive_ies.models.basis import named_basis
from adaptive_ies.online.controller import OnlineController
from adaptive_ies.online.supervisor import AT_INPUTS, SupervisorSettings, supervisor_slots
from adaptive_ies.studies.study import StudyPreset, ghx_case

XR, UR = np.array([0.5, 20.0]), np.array([0.5, 0.7])


@pytest.fixture(scope="module")
def study():
    return ghx_case("matched_disturbance", 1.5, StudyPreset("paper"), controllers=("mrac",))


def _l1(study):
    return l1_controller(study.plants["mrac"], L1Settings(bandwidth=0.5, law="piecewise", sample_period=1.0,
                                                          theta_max=1.0, sigma_max=1.0), tracker=study.tracker)


def _nominal(ctl, law, x):
    """``Theta xi``, ``xi = [K_r x_ref + u_ref; sin(x); x; 1]`` (the L1 controller's default basis, no w)."""
    r = np.asarray(law.reference.K_r) @ XR + UR
    return ctl.theta @ np.concatenate([r, np.sin(x), x, [1.0]])


def test_a_trip_switches_l1_off_and_rearm_restarts_its_predictor(study):
    law = _l1(study)
    ctl = OnlineController(law, supervisor=SupervisorSettings(max_error=[0.3, 10.0]))
    assert law.l1 is not None and law.basis.names == ("sin(x0)", "sin(x1)")
    rng = np.random.default_rng(5)
    calm = XR + rng.normal(0.0, [0.01, 0.3], size=(12, 2))
    for t in range(5):  # inside the safe set: L1 acts
        ctl.step(float(t), calm[t], XR, UR)
    assert not ctl.supervisor.tripped and np.any(ctl.l1_states["filter"] != 0.0)
    outlier = XR + np.array([1.0, 0.0])
    u = ctl.step(5.0, outlier, XR, UR)
    assert ctl.supervisor.tripped
    np.testing.assert_allclose(u, _nominal(ctl, law, outlier), rtol=1e-12, atol=1e-12)
    frozen = ctl.l1_states
    for t in range(6, 9):  # the nominal controller alone; L1's states held
        u = ctl.step(float(t), calm[t], XR, UR)
        np.testing.assert_allclose(u, _nominal(ctl, law, calm[t]), rtol=1e-12, atol=1e-12)
    for name, value in ctl.l1_states.items():
        np.testing.assert_array_equal(value, frozen[name])
    ctl.rearm()
    assert not ctl.supervisor.tripped
    np.testing.assert_array_equal(ctl.l1_states["xhat"], calm[8])  # the last good measurement
    u = ctl.step(9.0, calm[9], XR, UR)
    assert not ctl.supervisor.tripped
    u_ad = ctl.l1_states["filter"]  # first-order filter: its state is u_ad
    assert np.any(u_ad != 0.0)
    np.testing.assert_allclose(u, _nominal(ctl, law, calm[9]) + u_ad, rtol=1e-12, atol=1e-12)


def test_a_restored_tripped_record_keeps_the_l1_input_off(study):
    law = _l1(study)
    ctl = OnlineController(law, supervisor=SupervisorSettings(max_error=[10.0, 1e3]))
    slots = supervisor_slots(ctl)
    assert ctl._J[slots[AT_INPUTS]] == 1  # the L1 flag, the one input law's
    ctl.restore_supervisor({"tripped": True, "events": [{"t": 0.0, "reason": "test"}]})
    assert ctl._J[slots[AT_INPUTS]] == 0
    x = XR + np.array([0.01, 0.5])
    for t in range(3):
        np.testing.assert_allclose(ctl.step(float(t), x, XR, UR), _nominal(ctl, law, x), rtol=1e-12, atol=1e-12)


def test_law_states_reads_each_declared_law(study):
    preset = StudyPreset("paper")
    cl = mrac_controller(study.plants["mrac"], MRACSettings(
        gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma, basis=named_basis("sin", 2),
        concurrent=ConcurrentSettings(stack_size=10, record_threshold=0.01, window=5)), tracker=study.tracker)
    c, l = OnlineController(cl), OnlineController(_l1(study))
    for t in range(8):
        x = XR + np.array([0.01 * t, 0.3 * t])
        c.step(float(t), x, XR, UR)
        l.step(float(t), x, XR, UR)
    assert c.law_states("l1") is None and l.law_states("cl") is None and c.law_states("hedging") is None
    assert c.law_states("cl") == c.stack and set(c.stack) == {"rank", "min_sv", "count"} and c.stack["count"] > 0
    assert set(l.law_states("l1")) == {"xhat", "theta", "sigma", "sigma_full", "filter"}
    assert l.law_states("l1")["theta"].shape == (2, 2)
    with pytest.raises(KeyError, match="no adaptive law"):
        l.law_states("nope")
