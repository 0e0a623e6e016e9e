"""The MRAC law's modifications (issue 11): each against an independent LSODA oracle written from its
textbook form (tests/oracle_constraints.py) and against the textbook behaviour it is for.

Continuous loop (compiled, and interpreted where cheap) and the sampled online law (at 1 s and
finer), from the same settings.
"""

from __future__ import annotations

import numpy as np
import pytest
from oracle_constraints import karason_scalar, mrac_modified_oracle, mrac_saturated_oracle
from scipy.linalg import solve_continuous_lyapunov

from adaptive_ies import LinearModel, MRACSettings, Plant, mrac_controller, simulate
from adaptive_ies.control.mrac import ReferenceModel
from adaptive_ies.exceptions import DesignError, ValidationError
from adaptive_ies.models.actuators import Actuators
from adaptive_ies.models.basis import named_basis
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.simulation.integrate import SolverOptions
from adaptive_ies.simulation.simulate import simulate_batch

TIGHT = SolverOptions(rtol=1e-11, atol=1e-12)


def _scalar(a_p=1.0, b_p=1.0, settings=None, theta=(1.1, -2.2)):
    """The scalar example of issue 11: plant a_p, b_p; model a_m = -1, b_m = 1; u = k r + theta x."""
    nominal = LinearModel([[1.0]], [[1.0]], [0.0])
    truth = LinearModel([[a_p]], [[b_p]], [0.0])
    plant = Plant(truth, nominal, basis=named_basis("none", 1))
    base = dict(gamma=0.1, q_lyap=2.0, use_basis=False, basis=named_basis("none", 1),
                initial={"r": [[theta[0]]], "x": [[theta[1]]]})
    base.update(settings or {})
    return plant, mrac_controller(plant, MRACSettings(**base), reference=ReferenceModel.given([[-1.0]], [[1.0]]))


# ------------------------------------------------------------------------------------ augmented error
def test_augmented_error_matches_the_oracle_and_the_published_scalar_figures():
    plant, ctl = _scalar(settings=dict(augmented_error=True, gamma_d=1.0))
    t = np.linspace(0.0, 40.0, 4001)
    r = 5.0 * np.sin(0.5 * t)
    act = Actuators(lower=[-10.0], upper=[10.0], rate=[np.inf], tau=[0.0])
    res = simulate(plant, ctl, t=t, u_ref=r[:, None], x0=[-9.99], xm0=[-9.9], actuators=act, solver=TIGHT)
    want = mrac_saturated_oracle([[1.0]], [[1.0]], [0.0], [[1.0]], [[-1.0]], [[1.0]], [0.0], [[1.0]], t,
                                 lambda tt: [np.interp(tt, t, r)], [-9.99], [-9.9], [[1.1, -2.2]], lower=-10.0,
                                 upper=10.0, gamma=0.1, gamma_d=1.0, protected=True)
    np.testing.assert_allclose(res.x, want["x"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(res.theta[:, 0, :2], want["theta"][:, 0, :2], rtol=1e-5, atol=1e-5)
    # the published behaviour (issue 11): bounded command, estimates near the truth, small error
    u_cmd = res.extra["u_cmd"][:, 0]
    assert np.max(np.abs(u_cmd)) <= 28.0
    assert np.max(np.abs(res.u)) <= 10.0 and np.any(np.abs(res.u) == 10.0)
    k_end, theta_end = res.theta[-1, 0, 0], res.theta[-1, 0, 1]
    assert theta_end == pytest.approx(-2.03, abs=0.01) and k_end == pytest.approx(1.01, abs=0.01)
    e = np.abs(res.x[:, 0] - res.x_r[:, 0])
    assert e[(t >= 10) & (t <= 20)].max() <= 0.24 and e[(t >= 30) & (t <= 40)].max() <= 0.08
    # and the scalar oracle of Karason & Annaswamy's equations (continuous r = 5 sin(0.5 t); the loop's
    # is linear between the 0.01 s samples, hence 3e-5 rather than 1e-5)
    want = karason_scalar(True, n_out=t.size)
    np.testing.assert_allclose(res.x[:, 0], want["x_p"], rtol=0, atol=3e-5)
    np.testing.assert_allclose(res.x_r[:, 0], want["x_m"], rtol=0, atol=3e-5)
    np.testing.assert_allclose(res.theta[:, 0, :2], np.column_stack([want["k"], want["theta"]]), rtol=0, atol=2e-6)
    np.testing.assert_allclose(u_cmd, want["u_cmd"], rtol=0, atol=1e-4)


def test_unprotected_law_winds_up_as_the_oracle_and_the_published_scalar_figures():
    """Without the augmented error the same loop winds up on the saturated input as the scalar oracle
    does (|u_cmd| 520, 1e-4 of it here), with issue 11's figures read off the package's run: |u_cmd|
    peaks near 520, theta winds up to about -57 at 40 s, |e| stays at 2.2-2.7 from 10 to 40 s."""
    _, bare = _scalar()
    plant, _ = _scalar()
    t = np.linspace(0.0, 40.0, 4001)
    r = 5.0 * np.sin(0.5 * t)
    act = Actuators(lower=[-10.0], upper=[10.0], rate=[np.inf], tau=[0.0])
    wound = simulate(plant, bare, t=t, u_ref=r[:, None], x0=[-9.99], xm0=[-9.9], actuators=act, solver=TIGHT)
    want = karason_scalar(False, n_out=t.size)
    np.testing.assert_allclose(wound.x[:, 0], want["x_p"], rtol=0, atol=3e-5)
    np.testing.assert_allclose(wound.x_r[:, 0], want["x_m"], rtol=0, atol=3e-5)
    np.testing.assert_allclose(wound.theta[:, 0, :2], np.column_stack([want["k"], want["theta"]]), rtol=0, atol=2e-4)
    u_cmd = wound.extra["u_cmd"][:, 0]
    np.testing.assert_allclose(u_cmd, want["u_cmd"], rtol=0, atol=2e-3)
    assert np.abs(u_cmd).max() == pytest.approx(520, abs=5)
    assert wound.theta[-1, 0, 1] == pytest.approx(-57, abs=1)
    e = np.abs(wound.x[:, 0] - wound.x_r[:, 0])
    for lo in (10, 20, 30):  # its peak in every 10 s window
        assert 2.2 <= e[(t >= lo) & (t <= lo + 10)].max() <= 2.7


def test_beyond_the_limit_the_run_is_flagged_with_saturation_as_the_cause():
    """From x_p(0) = -10.5 even u = +u_max gives dx_p/dt = -0.5 < 0: x_p runs away whatever the law
    does. The package's run follows the scalar oracle (to 1e-9 of x_p while the oracle runs, |x_p|
    up to 1e3), holds u at the limit and is flagged with the saturation as the cause."""
    plant, ctl = _scalar(settings=dict(augmented_error=True))
    t = np.linspace(0.0, 40.0, 401)
    act = Actuators(lower=[-10.0], upper=[10.0], rate=[np.inf], tau=[0.0])
    res = simulate_batch([plant], [ctl], t=t, u_ref=(5.0 * np.sin(0.5 * t))[:, None], x0=[-10.5], xm0=[-9.9],
                         actuators=act)
    assert res.diverged[0]
    assert "actuator limit" in res.causes[0]
    want = karason_scalar(True, x_p0=-10.5, blow_up=1e3, n_out=t.size)
    assert want["diverged"] and want["t"][-1] < res.divergence_time[0]
    n = want["t"].size
    np.testing.assert_allclose(res.runs[0].x[:n, 0], want["x_p"], rtol=1e-9)
    assert np.all(res.runs[0].u[(t > 1) & (t < res.divergence_time[0]), 0] == 10.0)


def test_sampled_augmented_error_at_fine_sampling_protects_as_the_continuous_law():
    plant, ctl = _scalar(settings=dict(augmented_error=True, gamma_d=1.0))
    t = np.arange(0.0, 40.0 + 1e-9, 0.01)
    r = 5.0 * np.sin(0.5 * t)
    ref = ReferenceTrajectory(t=t, x_ref=np.zeros((t.size, 1)), u_ref=r[:, None])
    act = Actuators(lower=[-10.0], upper=[10.0], rate=[np.inf], tau=[0.0])
    # the reference model starts at -9.9, as in the oracle
    run = simulate_sampled([plant], [ctl], ref, x0=[-9.99], actuators=act, xm0=[-9.9]).runs[0]
    want = karason_scalar(True)
    assert run.theta[-1, 0, 1] == pytest.approx(want["theta"][-1], abs=0.03)
    assert run.theta[-1, 0, 0] == pytest.approx(want["k"][-1], abs=0.03)
    assert np.max(np.abs(run.extra["u_cmd"])) <= 30.0
    # without the applied input the same law is blind to the saturation and winds up
    _, bare = _scalar()
    wound = simulate_sampled([plant], [bare], ref, x0=[-9.99], actuators=act, xm0=[-9.9]).runs[0]
    assert wound.theta[-1, 0, 1] < -20


# ------------------------------------------------------------------ leakage, e-modification, dead-zone
def _mimo():
    """A 2x2 plant with a 30 % input-gain error and a slower pole; reference model from the nominal."""
    A = np.array([[-1.0, 0.3], [0.2, -0.8]])
    B = np.array([[1.0, 0.2], [0.1, 0.8]])
    A_m = np.array([[-2.0, 0.0], [0.0, -1.5]])
    nominal = LinearModel(A, B, [0.0, 0.0])
    truth = LinearModel(A + np.array([[0.4, 0.0], [0.0, 0.3]]), 0.7 * B, [0.0, 0.0])
    plant = Plant(truth, nominal, basis=named_basis("none", 2))
    return plant, nominal, A_m, B


def _nominal_gains(A_r, B_r, A_m, B_m):
    """The nominal gains over ``[r, x, bias]`` by the matching conditions: ``B_r Theta_r = B_m``,
    ``A_r + B_r Theta_x = A_m`` (the leakage and projection centre, written out here)."""
    Bp = np.linalg.inv(np.asarray(B_r, float))
    return np.hstack([Bp @ B_m, Bp @ (np.asarray(A_m, float) - A_r), np.zeros((Bp.shape[0], 1))])


def _mimo_run(settings, *, t_end=30.0, N=1501, engine="auto"):
    plant, nominal, A_m, B = _mimo()
    rm = ReferenceModel.given(A_m, B)
    base = dict(gamma=2.0, q_lyap=1.0, use_basis=False, basis=named_basis("none", 2), initial="nominal")
    base.update(settings)
    ctl = mrac_controller(plant, MRACSettings(**base), reference=rm)
    t = np.linspace(0.0, t_end, N)
    r = np.column_stack([np.sin(0.4 * t) + 0.5, np.cos(0.25 * t)])
    x0 = np.array([0.3, -0.2])
    res = simulate(plant, ctl, t=t, u_ref=r, x0=x0, solver=TIGHT, engine=engine)
    m, n = 2, 2
    cols = np.r_[0:m, m:m + n]  # [r, x] blocks: no basis, no bias, no w
    # the law's constants from the settings' numbers, not from the package's design: the nominal
    # gains by the matching conditions (B_r Theta_r = B_m, A_r + B_r Theta_x = A_m), P_l by scipy
    theta_nom = _nominal_gains(nominal.A, nominal.B, A_m, B)[:, cols]
    L = settings.get("crm", 0.0) * np.eye(n)
    P_l = solve_continuous_lyapunov((A_m + L).T, -np.eye(n))
    kw = dict(gamma=2.0, sigma=settings.get("sigma", 0.0), mu=settings.get("e_modification", 0.0),
              theta_c=theta_nom if settings.get("leak_to", "zero") in ("nominal", "initial") else np.zeros((m, m + n)),
              L=L if "crm" in settings else None, theta_p=theta_nom)
    if "dead_zone" in settings:
        kw["e0"] = np.broadcast_to(np.asarray(settings["dead_zone"], float), (n,))
    if "projection" in settings:
        radii = settings["projection"]
        radii = radii if isinstance(radii, dict) else {"r": radii, "x": radii}
        kw["radius"] = [(c, radii[b]) for b, c in (("r", slice(0, m)), ("x", slice(m, m + n))) if b in radii]
        kw["eps"] = settings.get("projection_eps", 0.1)
    want = mrac_modified_oracle(plant.model.A, plant.model.B, nominal.B, A_m, B, P_l, t,
                                lambda tt: [np.interp(tt, t, r[:, 0]), np.interp(tt, t, r[:, 1])], x0, x0, theta_nom,
                                **kw)
    return ctl, res, want, cols


@pytest.mark.parametrize("settings", [
    dict(sigma=0.2, leak_to="nominal"),
    dict(e_modification=0.5, leak_to="initial"),
    dict(dead_zone=[0.02, 0.03]),
    dict(projection={"x": 0.15, "r": 0.2}, projection_eps=0.2),
    dict(crm=-3.0),
    dict(crm=-1.0, sigma=0.05, leak_to="nominal", e_modification=0.2, projection=0.5),
], ids=["sigma-to-nominal", "e-mod-to-initial", "dead-zone", "projection", "crm", "combined"])
def test_each_modification_matches_its_textbook_oracle(settings):
    ctl, res, want, cols = _mimo_run(settings)
    np.testing.assert_allclose(res.x, want["x"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(res.x_r, want["x_m"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(res.theta[:, :, cols], want["theta"], rtol=1e-6, atol=1e-7)


def test_the_interpreted_driver_runs_the_same_modified_law():
    settings = dict(crm=-1.0, sigma=0.05, leak_to="nominal", e_modification=0.2, projection=0.5, dead_zone=0.01)
    _, res, _, _ = _mimo_run(settings, t_end=5.0, N=251)
    _, py, _, _ = _mimo_run(settings, t_end=5.0, N=251, engine="python")
    np.testing.assert_allclose(py.x, res.x, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(py.theta, res.theta, rtol=1e-8, atol=1e-10)


def test_projection_keeps_every_block_in_its_ball_where_the_bare_law_leaves_it():
    ctl, res, _, cols = _mimo_run(dict(projection={"x": 0.08, "r": 0.08}))
    _, nominal, A_m, B = _mimo()
    c = _nominal_gains(nominal.A, nominal.B, A_m, B)
    sl = ctl.block_slices
    for block, radius in (("x", 0.08), ("r", 0.08)):
        dist = np.linalg.norm((res.theta[:, :, sl[block]] - c[:, sl[block]]).reshape(res.t.size, -1), axis=1)
        assert dist.max() <= radius * (1 + 1e-9)
    _, bare, _, _ = _mimo_run({})
    dist = np.linalg.norm((bare.theta[:, :, sl["x"]] - c[:, sl["x"]]).reshape(bare.t.size, -1), axis=1)
    assert dist.max() > 0.1  # the radius binds


def test_leakage_to_the_nominal_gains_decays_to_them_without_error():
    # the plant is the nominal model and the loop starts on the reference: e = 0 for all time, so
    # sigma-modification leaves only dTheta/dt = -sigma (Theta - Theta_nominal): an exact exponential
    A = np.array([[-1.0, 0.3], [0.2, -0.8]])
    B = np.array([[1.0, 0.2], [0.1, 0.8]])
    nominal = LinearModel(A, B, [0.0, 0.0])
    plant = Plant(nominal, nominal, basis=named_basis("none", 2))
    rm = ReferenceModel.given(np.diag([-2.0, -1.5]), B)
    start = {"x": [[0.5, 0.1], [0.0, 0.4]]}
    t = np.linspace(0.0, 10.0, 101)
    r = np.zeros((t.size, 2))
    for leak_to, centre in (("nominal", None), ("zero", 0.0)):
        ctl = mrac_controller(plant, MRACSettings(gamma=1.0, q_lyap=1.0, use_basis=False, basis=named_basis("none", 2),
                                                  initial=start, sigma=0.3, leak_to=leak_to), reference=rm)
        res = simulate(plant, ctl, t=t, u_ref=r, x0=[0.0, 0.0], solver=TIGHT)
        sl = ctl.block_slices["x"]
        c = _nominal_gains(A, B, np.diag([-2.0, -1.5]), B)[:, sl] if centre is None else 0.0
        want = c + np.exp(-0.3 * t)[:, None, None] * (np.array(start["x"]) - c)
        np.testing.assert_allclose(res.theta[:, :, sl], want, rtol=1e-7, atol=1e-9)
        # and the sampled law at 1 s: exact leakage factor per sample
        ref = ReferenceTrajectory(t=t, x_ref=np.zeros((t.size, 2)), u_ref=r)
        run = simulate_sampled([plant], [ctl], ref, x0=[0.0, 0.0]).runs[0]
        np.testing.assert_allclose(run.theta[:, :, sl], want, rtol=1e-10, atol=1e-12)


def test_e_modification_and_the_dead_zone_leave_the_estimates_alone_without_error():
    # unlike sigma-modification, e-modification leaks in proportion to the error; a dead-zone stops
    # adaptation while the error is small: with e = 0 both keep Theta(0)
    A = np.array([[-1.0, 0.3], [0.2, -0.8]])
    B = np.array([[1.0, 0.2], [0.1, 0.8]])
    nominal = LinearModel(A, B, [0.0, 0.0])
    plant = Plant(nominal, nominal, basis=named_basis("none", 2))
    rm = ReferenceModel.given(np.diag([-2.0, -1.5]), B)
    t = np.linspace(0.0, 10.0, 101)
    r = np.zeros((t.size, 2))
    for extra in (dict(e_modification=5.0), dict(dead_zone=0.1, sigma=0.3)):
        ctl = mrac_controller(plant, MRACSettings(gamma=1.0, q_lyap=1.0, use_basis=False, basis=named_basis("none", 2),
                                                  initial={"x": [[0.5, 0.1], [0.0, 0.4]]}, **extra), reference=rm)
        res = simulate(plant, ctl, t=t, u_ref=r, x0=[0.0, 0.0], solver=TIGHT)
        theta0 = np.hstack([np.linalg.solve(B, B), [[0.5, 0.1], [0.0, 0.4]], np.zeros((2, 1))])  # r nominal, x given
        np.testing.assert_allclose(res.theta, np.broadcast_to(theta0, res.theta.shape), atol=1e-12)


def test_sampled_law_with_projection_never_leaves_the_ball_at_one_second():
    plant, _, A_m, B = _mimo()
    rm = ReferenceModel.given(A_m, B)
    ctl = mrac_controller(plant, MRACSettings(gamma=20.0, q_lyap=1.0, use_basis=False, basis=named_basis("none", 2),
                                              initial="nominal", projection=0.3), reference=rm)
    t = np.arange(0.0, 60.0 + 1e-9, 1.0)
    r = np.column_stack([np.sin(0.4 * t) + 0.5, np.cos(0.25 * t)])
    ref = ReferenceTrajectory(t=t, x_ref=np.zeros((t.size, 2)), u_ref=r)
    run = simulate_sampled([plant], [ctl], ref, x0=[0.3, -0.2]).runs[0]
    c = _nominal_gains(plant.nominal.A, plant.nominal.B, A_m, B)
    for block in ("r", "x"):
        sl = ctl.block_slices[block]
        dist = np.linalg.norm((run.theta[:, :, sl] - c[:, sl]).reshape(t.size, -1), axis=1)
        assert dist.max() <= 0.3 * (1 + 1e-12)


# ------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("settings, error, match", [
    (dict(crm=2.0), DesignError, "A_m \\+ L"),
    (dict(leak_to="centre"), ValidationError, "leak_to"),
    (dict(dead_zone=[0.1, 0.0]), ValidationError, "dead_zone"),
    (dict(projection={"y": 1.0}), ValidationError, "unknown block"),
    (dict(projection=-1.0), ValidationError, "radius"),
    (dict(projection={"x": 1e-3}), ValidationError, "outside the radius"),
    (dict(e_modification=-1.0), ValidationError, "e_modification"),
])
def test_bad_modifications_are_refused_with_a_clear_message(settings, error, match):
    plant, _, A_m, B = _mimo()
    rm = ReferenceModel.given(A_m, B)
    base = dict(gamma=2.0, q_lyap=1.0, use_basis=False, basis=named_basis("none", 2), initial={"x": [[0.5, 0.0], [0.0, 0.5]]})
    with pytest.raises(error, match=match):
        mrac_controller(plant, MRACSettings(**base, **settings), reference=rm)


# ------------------------------------------------------------------------------------------ supervisor
def test_supervisor_hands_a_diverging_sampled_loop_to_the_nominal_controller():
    from scipy.linalg import expm

    from adaptive_ies.online.supervisor import SupervisorSettings

    plant, _, A_m, B = _mimo()
    rm = ReferenceModel.given(A_m, B)
    ctl = mrac_controller(plant, MRACSettings(gamma=400.0, q_lyap=1.0, use_basis=False, basis=named_basis("none", 2),
                                              initial="nominal"), reference=rm)
    t = np.arange(0.0, 120.0 + 1e-9, 1.0)
    r = np.column_stack([np.sin(0.4 * t) + 0.5, np.cos(0.25 * t)])
    ref = ReferenceTrajectory(t=t, x_ref=np.zeros((t.size, 2)), u_ref=r)
    bare = simulate_sampled([plant], [ctl], ref, x0=[0.3, -0.2], divergence_bound=1e3)
    assert bare.diverged[0]  # far too fast an adaptation for a 1 s sample
    res = simulate_sampled([plant], [ctl], ref, x0=[0.3, -0.2], divergence_bound=1e3,
                           supervisor=SupervisorSettings(max_error=1.0))
    assert not res.diverged[0]
    run = res.runs[0]
    record = run.extra["supervisor"]
    assert record["tripped"] and len(record["events"]) == 1 and "tracking error" in record["events"][0]["reason"]
    k = int(np.searchsorted(t, record["events"][0]["t"]))
    theta_nom = _nominal_gains(plant.nominal.A, plant.nominal.B, A_m, B)
    np.testing.assert_allclose(run.theta[k:], np.broadcast_to(theta_nom, run.theta[k:].shape))  # frozen, nominal
    # from the trip on, the loop is the nominal controller held over each second: x+ = Phi x + Gam u
    A, Bt = plant.model.A, plant.model.B
    M = expm(np.block([[A, Bt], [np.zeros((2, 4))]]))
    Phi, Gam = M[:2, :2], M[:2, 2:]
    x = run.x[k].copy()
    for j in range(k, t.size - 1):
        xi = np.concatenate([r[j], x, [1.0]])
        u = theta_nom @ xi
        np.testing.assert_allclose(run.u[j], u, rtol=1e-9, atol=1e-9)
        x = Phi @ x + Gam @ u
        np.testing.assert_allclose(run.x[j + 1], x, rtol=1e-6, atol=1e-8)


def test_scenario_keys_reach_the_law(tmp_path):
    from pathlib import Path

    from adaptive_ies import load_scenario
    from adaptive_ies.exceptions import ScenarioError

    text = (Path(__file__).parents[1] / "examples" / "scalar_mrac.toml").read_text()
    extra = ('leak_to = "nominal"\nsigma = 0.1\ne_modification = 0.5\ndead_zone = 0.01\nprojection = { x = 3.0 }\n'
             'crm = -2.0\naugmented_error = true\ngamma_d = 2.0\n')
    doc = text.replace('initial = "nominal"\n', 'initial = "nominal"\n' + extra) + "xm0 = [0.5]\n"
    path = tmp_path / "s.toml"
    path.write_text(doc)
    sc = load_scenario(path)
    md = sc.controller.mods
    assert md.has_e_mod and md.has_dead_zone and md.augmented and md.gamma_d[0, 0] == 2.0
    assert md.crm[0, 0] == -2.0 and md.proj_radius.tolist() == [0.0, 0.0, 3.0, 0.0, 0.0]
    assert sc.xm0.tolist() == [0.5]
    # P_l is solved from A_m + L: (-4 - 2) P + P (-4 - 2) = -1
    assert sc.controller.P_l[0, 0] == pytest.approx(1.0 / 12.0)
    path.write_text(text.replace('initial = "nominal"\n', 'initial = "nominal"\nprojection = "big"\n'))
    with pytest.raises(ScenarioError, match="controller.projection"):
        load_scenario(path)


# ------------------------------------------------------------------------------- lagged actuators
def test_lagged_rate_limited_actuators_match_a_hand_written_loop():
    # a stable scalar plant (a_p = -0.5) with the augmented error and u through a lag tau = 0.5 s,
    # rate 2 /s, |u| <= 3: the actuator is a state du/dt = clamp((u_cmd - u)/tau, -rate, rate), held
    # in the limits; the oracle is written out by hand (DOP853: explicit steps take the kinks)
    from scipy.integrate import solve_ivp

    plant, ctl = _scalar(a_p=-0.5, settings=dict(augmented_error=True, gamma_d=1.0), theta=(1.0, 0.0))
    t = np.linspace(0.0, 30.0, 3001)
    r = 5.0 * np.sin(0.5 * t)
    act = Actuators(lower=[-3.0], upper=[3.0], rate=[2.0], tau=[0.5])

    def rhs(tt, y):
        x, xm, k, th, ed, kd, u = y
        rr = np.interp(tt, t, r)
        u_cmd = k * rr + th * x
        du = u - u_cmd
        e_u = (x - xm) - ed
        d = min(max((u_cmd - u) / 0.5, -2.0), 2.0)
        if (u >= 3.0 and d > 0) or (u <= -3.0 and d < 0):
            d = 0.0
        return [-0.5 * x + u, -xm + rr, -0.1 * e_u * rr, -0.1 * e_u * x, -ed + kd * du, du * e_u, d]

    sol = solve_ivp(rhs, (0.0, 30.0), [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], method="DOP853", t_eval=t, rtol=1e-10,
                    atol=1e-12)
    res = simulate(plant, ctl, t=t, u_ref=r[:, None], x0=[0.0], actuators=act, solver=TIGHT)
    np.testing.assert_allclose(res.u[:, 0], sol.y[6], atol=2e-6)
    np.testing.assert_allclose(res.x[:, 0], sol.y[0], atol=2e-6)
    np.testing.assert_allclose(res.theta[:, 0, 0], sol.y[2], atol=2e-6)
    np.testing.assert_allclose(res.extra["u_cmd"][:, 0], sol.y[2] * r + sol.y[3] * sol.y[0], atol=2e-5)
    rate = np.abs(np.diff(res.u[:, 0]) / np.diff(t))
    assert rate.max() <= 2.0 * (1 + 1e-6) and np.max(np.abs(res.u)) <= 3.0 + 1e-6
    assert rate.max() > 1.99 and np.max(np.abs(res.extra["u_cmd"])) > 4.0  # rate and magnitude limits active
    # a rate limit without a lag has no continuous-time meaning here: refused, with the way out
    with pytest.raises(ValidationError, match="rate limit without a lag"):
        simulate(plant, ctl, t=t, u_ref=r[:, None], actuators=Actuators(lower=[-10.0], upper=[10.0], rate=[4.0]))
