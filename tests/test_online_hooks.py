"""The added laws' online forms at the online controller's hook points (``laws.base.ONLINE_HOOK_POINTS``),
run interpreted (``adaptive_ies.online.interpreted``: the compiled step's own source and its hooks'
in the interpreter) against the compiled step, the oracle of the interpreted path: L1 (piecewise
law, and the projection law with a second-order filter)
and MRAC with concurrent learning, through missing, non-finite and out-of-range measurements,
repeated call times and irregular periods, must agree to rounding in the input and in the whole
controller state (the laws' blocks included)."""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_ies.control.concurrent import ConcurrentSettings
from adaptive_ies.control.l1 import L1Settings
from adaptive_ies.control.mrac import MRACSettings, l1_controller, mrac_controller
from adaptive_ies.models.basis import named_basis
from adaptive_ies.online.controller import FaultSettings, OnlineController
from adaptive_ies.studies.study import StudyPreset, ghx_case


@pytest.fixture(scope="module")
def study():
    return ghx_case("matched_disturbance", 1.5, StudyPreset("paper"), controllers=("mrac",))


def _law(study, name):
    plant, preset = study.plants["mrac"], StudyPreset("paper")
    if name == "mrac_cl":
        s = MRACSettings(gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma, basis=named_basis("sin", 2),
                         concurrent=ConcurrentSettings(stack_size=10, record_threshold=0.01, window=5))
        return mrac_controller(plant, s, tracker=study.tracker)
    if name == "l1_piecewise":
        s = L1Settings(bandwidth=0.1, law="piecewise", sample_period=1.0, theta_max=1.0, sigma_max=1.0)
    else:
        s = L1Settings(bandwidth=0.1, law="projection", filter_order=2, theta_max=1.0, sigma_max=1.0, gain=1.0)
    return l1_controller(plant, s, tracker=study.tracker)


@pytest.mark.parametrize("name", ["l1_piecewise", "l1_projection", "mrac_cl"])
def test_the_laws_online_hooks_run_interpreted_as_compiled(study, name):
    law = _law(study, name)
    faults = FaultSettings(fallback="nominal", rate_limit=0.05, upper=[5.0, 200.0])
    compiled = OnlineController(law, faults)
    interpreted = OnlineController(law, faults, engine="interpreted")
    rng = np.random.default_rng(3)
    t, xr, ur = 0.0, np.array([0.5, 20.0]), np.array([0.5, 0.7])
    stack_grew = False
    for k in range(24):
        t += (1.0, 1.0, 0.5, 0.0)[k % 4]
        x = xr + rng.normal(0.0, [0.02, 1.0])
        if k == 9:
            x = None
        elif k == 13:
            x = np.array([np.nan, 20.0])
        elif k == 17:
            x = np.array([9.0, 20.0])
        ua = np.array([0.45, 0.65]) if k % 3 == 0 else None
        a = compiled.step(t, x, xr, ur, u_applied=ua)
        b = interpreted.step(t, x, xr, ur, u_applied=ua)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(interpreted._S, compiled._S, rtol=1e-12, atol=1e-12)
        if name == "mrac_cl":
            stack_grew = stack_grew or compiled.stack["count"] > 0
    assert interpreted.faults == compiled.faults == {"missing": 1, "nonfinite": 1, "stale": 0, "out_of_range": 1}
    if name == "mrac_cl":
        assert stack_grew  # the stack recorded points: the hooks ran
    else:
        assert np.any(compiled.l1_states["filter"] != 0.0)  # the L1 states moved
