"""L1 and concurrent learning in their sampled form (the online controller, simulate_sampled),
against the independent continuous-time oracles of tests/oracle_laws.py (LSODA), the oracle of the
sampled concurrent-learning law (tests/oracle_cl.py) and the published wing-rock target; and their
checkpoints, which resume bit for bit."""

import json
import re
from dataclasses import replace

import numpy as np
import pytest
from oracle_cl import W_STAR
from oracle_laws import L1_AM, L1_B, L1_THETA, l1_book_example
from test_laws_in_loop import EXAMPLE

from adaptive_ies.control.l1 import L1Settings
from adaptive_ies.control.mrac import ReferenceModel, l1_controller
from adaptive_ies.exceptions import CheckpointError, ValidationError
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.controller import OnlineController
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.studies.scenario import load_scenario


def _book_sampled(law, dt, t_end):
    """Hovakimyan & Cao's example (Sec. 2.1.5) as an L1 augmentation, sampled every ``dt``."""
    nom = LinearModel(A=L1_AM, B=L1_B[:, None])
    plant = Plant(model=LinearModel(A=L1_AM + np.outer(L1_B, L1_THETA), B=L1_B[:, None]), nominal=nom)
    ctl = l1_controller(plant, L1Settings(bandwidth=160.0, gain=1e4, theta_max=10.0, sigma_max=0.0, eps=0.1, law=law,
                                          sample_period=dt), reference=ReferenceModel.given(L1_AM, L1_B[:, None]))
    t = np.arange(round(t_end / dt) + 1) * dt
    ref = ReferenceTrajectory(t=t, x_ref=np.zeros((t.size, 2)), u_ref=np.ones((t.size, 1)))
    res = simulate_sampled([plant], [ctl], ref, x0=[0, 0]).runs[0]
    oracle = l1_book_example(1.0, law=law, Ts=dt, t_end=t_end, n_out=t.size, rtol=1e-9, atol=1e-11,
                             filter_command=False)
    return plant, ctl, ref, res, oracle


def test_sampled_piecewise_l1_follows_the_continuous_oracle():
    # the piecewise-constant law is the sampled law: at its own period it matches the
    # continuous-time oracle to the input's hold error
    _, _, _, res, o = _book_sampled("piecewise", 1e-3, 2.0)
    assert np.abs(res.x - o["x"]).max() <= 1e-4 * np.ptp(o["x"])
    np.testing.assert_allclose(res.extra["l1_xhat"], o["xhat"], atol=1e-4 * np.ptp(o["x"]))
    assert np.abs(res.u[:, 0] - o["u"]).max() <= 1e-2 * np.ptp(o["u"])
    assert res.extra["l1_filter"].shape == (res.t.size, 1)


def test_sampled_projection_l1_converges_to_the_oracle_at_first_order():
    errs = [np.abs(r.x - o["x"]).max() for _, _, _, r, o in (_book_sampled("projection", dt, 1.0)
                                                              for dt in (1e-3, 5e-4))]
    assert errs[1] <= 5e-3 * 0.73  # 0.5 % of the state's range at 0.5 ms
    assert 1.6 <= errs[0] / errs[1] <= 2.5  # halving the period halves the error


def test_sampled_piecewise_l1_refuses_another_sample_period():
    plant, ctl, ref, _, _ = _book_sampled("piecewise", 1e-3, 0.01)
    other = ReferenceTrajectory(t=ref.t * 2, x_ref=ref.x_ref, u_ref=ref.u_ref)
    with pytest.raises(ValidationError, match="sample_period"):
        simulate_sampled([plant], [ctl], other)


@pytest.fixture(scope="module")
def wing():
    """The shipped wing-rock scenario, sampled at its 0.01 s grid, with and without concurrent learning."""
    sc = load_scenario(EXAMPLE)
    runs = {True: simulate_sampled([sc.plant], [sc.controller], sc.reference, x0=sc.x0).runs[0]}
    runs[False] = simulate_sampled([sc.plant], [replace(sc.controller, concurrent=None)], sc.reference,
                                   x0=sc.x0).runs[0]
    return sc, runs


def test_sampled_concurrent_learning_meets_the_wing_rock_target(wing):
    _, runs = wing
    err = {k: np.linalg.norm(-r.theta[-1, 0, 1:7] - W_STAR) for k, r in runs.items()}
    assert err[True] <= 0.01  # Chowdhary & Johnson's convergence, as in the continuous loop
    assert err[False] >= 0.5
    ex = runs[True].extra
    assert ex["stack_count"][-1] == 30 and ex["stack_rank"][-1] == 6
    assert np.all(np.diff(ex["stack_count"]) >= 0)
    assert ex["stack_min_sv"][-1] > 0.0
    assert "stack_rank" not in runs[False].extra


def test_sampled_concurrent_learning_follows_the_oracle_of_the_sampled_law(wing):
    """The wing rock through ``simulate_sampled`` at its 0.01 s grid against tests/oracle_cl.py's
    ``wing_rock_sampled`` (the documented sampled law written again: x_r and the concurrent term's
    flow by matrix exponentials, the trapezoids, its own history stack and Savitzky-Golay slope, the
    plant by Runge-Kutta), sample by sample over the 4,001 samples, with and without the concurrent
    table: x, x_r and Theta to 2e-8, the stack's size and rank equal at every sample, its minimum
    singular value to 1e-8, ||W - W*|| at 40 s to 1e-8. Reached: 1.6e-9 in x, 2.7e-9 in Theta; the
    bound is twice the package's loosest integrator tolerance (the reference model's DOPRI5, rtol
    1e-8 per interval; the plant's is 1e-10, the oracle's exact or far tighter)."""
    from oracle_cl import wing_rock_sampled

    _, runs = wing
    for cl, res in runs.items():
        o = wing_rock_sampled(concurrent=cl)
        np.testing.assert_array_equal(res.t, o["t"])
        for name in ("x", "x_r", "theta"):
            np.testing.assert_allclose(getattr(res, name), o[name], rtol=0, atol=2e-8, err_msg=f"{name}, concurrent={cl}")
        err = [np.linalg.norm(-th[-1, 0, 1:7] - W_STAR) for th in (res.theta, o["theta"])]
        assert err[0] == pytest.approx(err[1], abs=1e-8)
        if cl:
            ex = res.extra
            np.testing.assert_array_equal(ex["stack_count"], o["count"])
            np.testing.assert_array_equal(ex["stack_rank"], o["rank"])
            np.testing.assert_allclose(ex["stack_min_sv"], o["min_sv"], rtol=0, atol=1e-8)
            assert err[1] <= 0.01 and o["count"][-1] == 30 and o["rank"][-1] == 6
            # docs/laws.md's figure for the sampled loop is the oracle's, to the digits it prints
            got = re.search(r"sampled at its 0.01 s grid: `\|\|W - W\*\|\|` = ([0-9.e-]+) at 40 s",
                            (EXAMPLE.parents[1] / "docs" / "laws.md").read_text())
            assert got and float(got[1]) == float(f"{err[1]:.1e}"), "docs/laws.md: the sampled wing-rock figure"
        else:
            assert err[1] >= 0.5


def _replay(ctl, ref, xs, ks, missing=()):
    """Outputs of ``ctl`` fed the measurements ``xs`` at samples ``ks`` (None at ``missing``)."""
    out = []
    for k in ks:
        x = None if k in missing else xs[k]
        out.append(ctl.step(float(ref.t[k]), x, ref.x_ref[k], ref.u_ref[k]))
    return np.array(out)


@pytest.mark.parametrize("law", ["concurrent", "l1"])
def test_added_laws_resume_from_a_checkpoint_bit_for_bit(wing, law, tmp_path):
    from adaptive_ies.online.checkpoint import load_checkpoint, save_checkpoint
    if law == "concurrent":
        sc, runs = wing
        controller, ref, xs = sc.controller, sc.reference, runs[True].x
        cut, end, missing = 1600, 2200, {1700, 1701, 1702}  # a fault after the cut restarts the window
    else:
        _, controller, ref, res, _ = _book_sampled("piecewise", 1e-3, 0.3)
        xs, cut, end, missing = res.x, 120, 300, {200}
    whole = OnlineController(controller)
    a = _replay(whole, ref, xs, range(end), missing)
    first = OnlineController(controller)
    _replay(first, ref, xs, range(cut))
    path = save_checkpoint(tmp_path / "c.json", first)
    resumed = load_checkpoint(path, controller)
    b = _replay(resumed, ref, xs, range(cut, end), missing)
    assert np.array_equal(a[cut:], b)  # bit for bit
    assert resumed.state_dict() == whole.state_dict()
    doc = json.loads(path.read_text())
    key = "stack" if law == "concurrent" else "l1"
    assert key in doc["sizes"]
    doc["sizes"][key] += 1
    with pytest.raises(CheckpointError, match="sizes"):
        OnlineController(controller).load_state_dict(doc)
