"""Concurrent learning and L1 through the package's one loop (simulate), against independent
oracles (tests/oracle_laws.py, LSODA) and the published wing-rock targets of Chowdhary & Johnson."""

import re
from pathlib import Path

import numpy as np
import pytest
from oracle_cl import W_STAR
from oracle_laws import L1_AM, L1_B, L1_THETA, l1_book_example

from adaptive_ies.control.l1 import L1Settings
from adaptive_ies.control.mrac import (
    MRACSettings,
    ReferenceModel,
    l1_controller,
    mrac_controller,
)
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.simulation.integrate import SolverOptions
from adaptive_ies.simulation.simulate import simulate
from adaptive_ies.studies.scenario import load_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "wing_rock.toml"


@pytest.fixture(scope="module")
def wing_runs(tmp_path_factory):
    """The shipped scenario file, and the same file with its ``[controller.concurrent]`` table
    removed (the example's comment: "remove [controller.concurrent] and it is 0.94")."""
    text = EXAMPLE.read_text()
    start = text.index("\n[controller.concurrent]\n")
    without = tmp_path_factory.mktemp("wing") / "wing_rock_plain.toml"
    without.write_text(text[:start + 1] + text[text.index("\n[simulation]\n", start) + 1:])
    runs = {}
    for cl, path in ((True, EXAMPLE), (False, without)):
        sc = load_scenario(path)
        assert (sc.controller.concurrent is not None) == cl
        if cl:
            assert sc.controller.concurrent.sizes == (30, 11, 6)
        runs[cl] = simulate(sc.plant, sc.controller, sc.reference, x0=sc.x0, solver=sc.solver)
    return runs


@pytest.fixture(scope="module")
def wing_oracle():
    """The package's form of the wing rock, written again from the documented law (tests/oracle_cl.py)."""
    from oracle_cl import wing_rock_package_form

    return {cl: wing_rock_package_form(concurrent=cl) for cl in (True, False)}


def test_wing_rock_weights_converge_only_with_concurrent_learning(wing_runs):
    err = {k: np.linalg.norm(-r.theta[-1, 0, 1:7] - W_STAR) for k, r in wing_runs.items()}
    assert err[True] <= 0.01  # the target (Chowdhary & Johnson)
    assert err[False] >= 0.5
    cl = wing_runs[True].extra
    assert cl["stack_count"][-1] == 30 and cl["stack_rank"][-1] == 6  # full stack spanning the 6 weights
    assert np.all(np.diff(cl["stack_count"]) >= 0)
    # the reported minimum singular value is that of the recorded regressors: positive once they span
    assert cl["stack_min_sv"][np.argmax(cl["stack_rank"] == 6)] > 0.0
    assert "stack_rank" not in wing_runs[False].extra
    assert {"stack_rank", "stack_min_sv", "Theta[u0;phi:abs(x0)*x1]"} <= set(wing_runs[True].columns())


def test_wing_rock_trajectories_match_the_oracle_of_the_documented_law(wing_runs, wing_oracle):
    """``examples/wing_rock.toml`` through ``simulate`` (DOPRI5, rtol 1e-8, atol 1e-10, the scenario's
    solver) against tests/oracle_cl.py (LSODA, rtol 1e-11, its own history stack, Savitzky-Golay by
    ``np.polyfit``), sample by sample over the 4,001 samples: x and x_r to 1e-6, Theta to 2e-6
    (reached: 2.4e-7, 9.6e-8, 5.9e-7; about 5e-8 with the package at rtol 1e-11, so what is left is
    the package's integration error), the stack's size and rank equal at every sample, its minimum
    singular value to 1e-6. Without concurrent learning the same to the same tolerances. The docs
    state no tolerance for this trajectory; these are a few times what is reached."""
    for cl in (True, False):
        res, o = wing_runs[cl], wing_oracle[cl]
        np.testing.assert_array_equal(res.t, o["t"])
        np.testing.assert_allclose(res.x, o["x"], rtol=0, atol=1e-6, err_msg=f"x, concurrent={cl}")
        np.testing.assert_allclose(res.x_r, o["x_r"], rtol=0, atol=1e-6, err_msg=f"x_r, concurrent={cl}")
        np.testing.assert_allclose(res.theta, o["theta"], rtol=0, atol=2e-6, err_msg=f"Theta, concurrent={cl}")
    ex, o = wing_runs[True].extra, wing_oracle[True]
    np.testing.assert_array_equal(ex["stack_count"], o["count"])
    np.testing.assert_array_equal(ex["stack_rank"], o["rank"])
    np.testing.assert_allclose(ex["stack_min_sv"], o["min_sv"], rtol=0, atol=1e-6)
    # a stack that holds q points or more may still span less than the regressor space: the rank
    # test must still record a point in a new direction (it did here at 0.48 s: 7 points of rank 4)
    assert np.any((o["count"][:-1] >= 6) & (o["rank"][:-1] < 6) & (np.diff(o["rank"]) > 0))


def test_wing_rock_figures_in_the_readme_and_the_example_are_the_oracles(wing_runs, wing_oracle):
    """The README's ||W - W*|| at 40 s and the example's comment (with concurrent learning; without)
    are the oracle's figures to the digits they print, and the package's equal the oracle's to 1e-5."""
    err = {cl: np.linalg.norm(-o["theta"][-1, 0, 1:7] - W_STAR) for cl, o in wing_oracle.items()}
    for cl, res in wing_runs.items():
        assert np.linalg.norm(-res.theta[-1, 0, 1:7] - W_STAR) == pytest.approx(err[cl], abs=1e-5)
    readme = (EXAMPLE.parents[1] / "README.md").read_text()
    got = re.search(r"learns Chowdhary's wing-rock weights to\s+`\|\|W - W\*\|\| = ([0-9.e-]+)`", readme)
    assert got, "README: the wing-rock figure is gone"
    assert float(got[1]) == float(f"{err[True]:.1e}")
    got = re.search(r"at 40 s: ([0-9.e-]+) with concurrent learning; remove \[controller.concurrent\] and it is ([0-9]+\.[0-9]+)",
                    EXAMPLE.read_text())
    assert got, "examples/wing_rock.toml: the comment's figures are gone"
    assert float(got[1]) == float(f"{err[True]:.1e}") and float(got[2]) == round(err[False], 2)


def _book(law, Ts, t_end, engine="auto", theta_max=10.0):
    nom = LinearModel(A=L1_AM, B=L1_B[:, None])
    plant = Plant(model=LinearModel(A=L1_AM + np.outer(L1_B, L1_THETA), B=L1_B[:, None]), nominal=nom)
    ctl = l1_controller(plant, L1Settings(bandwidth=160.0, gain=1e4, theta_max=theta_max, sigma_max=0.0, eps=0.1,
                                          law=law, sample_period=Ts),
                        reference=ReferenceModel.given(L1_AM, L1_B[:, None]))
    t = np.arange(round(t_end / Ts) + 1) * Ts
    return plant, ctl, t, simulate(plant, ctl, t=t, u_ref=np.ones((t.size, 1)), x0=[0, 0], engine=engine)


@pytest.mark.parametrize("law,t_end", [("projection", 10.0), ("piecewise", 2.0)])
def test_l1_book_example_through_the_loop_matches_the_oracle(law, t_end):
    _, _, t, res = _book(law, 1e-3, t_end)
    o = l1_book_example(1.0, law=law, Ts=1e-3, t_end=t_end, n_out=t.size, rtol=1e-8, atol=1e-10, filter_command=False)
    np.testing.assert_allclose(res.x, o["x"], atol=1e-6)
    np.testing.assert_allclose(res.u[:, 0], o["u"], atol=1e-5)
    np.testing.assert_allclose(res.extra["l1_xhat"], o["xhat"], atol=1e-6)
    if law == "projection":
        np.testing.assert_allclose(res.extra["l1_theta"][:, 0, :], o["thetahat"], atol=1e-4)
        assert np.linalg.norm(res.extra["l1_theta"][:, 0, :], axis=1).max() <= 10.0 + 1e-9


def test_l1_projection_keeps_the_ball_and_the_prediction_error_decays():
    """A ball of radius 5 around zero, smaller than ||theta|| = 6.10 of the book's example: the loop
    presses Thetahat into the projection's boundary layer (radius 5 / sqrt(1.1) to 5) and never
    through it; the predictor error xtilde = xhat - x dies out (constant theta: the Lyapunov
    argument of Hovakimyan & Cao, Sec. 2.1) and y still follows r."""
    _, _, t, res = _book("projection", 1e-3, 10.0, theta_max=5.0)
    radius = np.linalg.norm(res.extra["l1_theta"][:, 0, :], axis=1)
    assert radius.max() <= 5.0 * (1 + 1e-9)
    assert radius.max() > 5.0 / np.sqrt(1.1)
    xtilde = np.linalg.norm(res.extra["l1_xhat"] - res.x, axis=1)
    assert xtilde[t >= 9.0].max() < 1e-3 * xtilde.max()
    assert res.x[-1, 0] == pytest.approx(1.0, abs=5e-3)


def test_l1_interpreted_driver_equals_the_compiled_one():
    _, _, _, a = _book("piecewise", 1e-3, 0.5, "numba")
    _, _, _, b = _book("piecewise", 1e-3, 0.5, "python")
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-12)


def test_added_laws_refuse_what_they_cannot_do():
    plant, ctl, t, _ = _book("piecewise", 1e-3, 0.01)
    with pytest.raises(ValidationError, match="sample_period"):
        simulate(plant, ctl, t=np.arange(11) * 2e-3, u_ref=np.ones((11, 1)))
    with pytest.raises(ValidationError, match="dopri5"):
        simulate(plant, ctl, t=t, u_ref=np.ones((t.size, 1)), solver=SolverOptions(method="LSODA"))
    with pytest.raises(ValidationError, match="fixed_blocks"):
        mrac_controller(plant, MRACSettings(fixed_blocks=("bias",)), reference=ReferenceModel.given(L1_AM, L1_B[:, None]))


L1_EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "l1_book.toml"


def test_l1_book_scenario_matches_the_oracle_and_check_reports_the_design_condition(capsys):
    import json

    from adaptive_ies.cli import main

    sc = load_scenario(L1_EXAMPLE)
    res = simulate(sc.plant, sc.controller, sc.reference, x0=sc.x0, solver=sc.solver)
    o = l1_book_example(1.0, law="projection", t_end=10.0, n_out=res.t.size, rtol=1e-8, atol=1e-10,
                        filter_command=False)
    np.testing.assert_allclose(res.x, o["x"], atol=1e-6)
    np.testing.assert_allclose(res.extra["l1_theta"][:, 0, :], o["thetahat"], atol=1e-4)
    # y follows the reference model to r = 1 (the book's Fig. 2.2; at 10 s the model is within 2e-3 of 1)
    assert abs(res.x[-1, 0] - res.x_r[-1, 0]) <= 1e-3 and abs(res.x[-1, 0] - 1.0) <= 3e-3
    assert main(["check", str(L1_EXAMPLE), "--json", "--no-feasibility"]) == 0
    cond = json.loads(capsys.readouterr().out)[0]["l1_condition"]
    assert cond["passed"] and cond["lipschitz"] == 20.0
    assert cond["value"] == pytest.approx(0.295, abs=1e-3)  # ||G||_L1 L at 160 rad/s, L = 20
