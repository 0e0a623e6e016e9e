"""Pseudo-control hedging (Johnson & Calise) against oracles written here.

The loop: a scalar plant ``dx/dt = a x + b u`` with ``u = clip(u_cmd, lower, upper)``, the direct
MRAC ``u_cmd = theta_r r + theta_x x`` with ``dtheta/dt = -G e [r, x]``, ``G = gamma b_r p``
(``p`` from ``2 a_m p = -q``), ``e = x - x_r``, and the hedged reference model
``dx_r/dt = a_m x_r + b_m r + b_r (u - u_cmd)``. The oracles below integrate it with scipy's LSODA
(continuous) and step it exactly (sampled), from the scenario's numbers, not the package's design.
"""

import tomllib

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from adaptive_ies.exceptions import ScenarioError
from adaptive_ies.online.controller import OnlineController
from adaptive_ies.simulation.simulate import simulate
from adaptive_ies.studies.scenario import parse_scenario

A, B, A_R, B_R, A_M, B_M = -1.0, 0.7, -1.0, 1.0, -2.0, 2.0
GAMMA, Q_LYAP, LOWER, UPPER = 10.0, 1.0, -1.0, 1.0
T_END, DT = 30.0, 0.01
COMMAND = "1.2*sin(0.4*t) + 0.3*sin(1.3*t)"


def _toml(hedging: bool, actuators: bool = True) -> str:
    return f"""
[nominal]
A = [[{A_R}]]
B = [[{B_R}]]
[plant]
A = [[{A}]]
B = [[{B}]]
basis = "none"
[reference]
kind = "model"
A_m = [[{A_M}]]
B_m = [[{B_M}]]
command = ["{COMMAND}"]
t_end = {T_END}
dt = {DT}
[controller]
kind = "mrac"
gamma = {GAMMA}
q_lyap = {Q_LYAP}
use_basis = false
basis = "none"
initial = "nominal"
hedging = {str(hedging).lower()}
""" + (f"[actuators]\nlower = {LOWER}\nupper = {UPPER}\n" if actuators else "")


def _scenario(hedging: bool):
    return parse_scenario(tomllib.loads(_toml(hedging)))


def _r(t):
    return 1.2 * np.sin(0.4 * t) + 0.3 * np.sin(1.3 * t)


G = GAMMA * B_R * (Q_LYAP / (-2.0 * A_M))  # p solves 2 a_m p = -q
THETA0 = (B_M / B_R, (A_M - A_R) / B_R)  # the nominal gains


def _oracle(t, hedge: bool):
    """LSODA over the hedged (or plain) loop, r linear between the grid's samples as the package takes it."""
    rs = _r(t)

    def rhs(tt, y):
        x, xr, th_r, th_x = y
        r = np.interp(tt, t, rs)
        u_cmd = th_r * r + th_x * x
        u = min(max(u_cmd, LOWER), UPPER)
        e = x - xr
        return [A * x + B * u, A_M * xr + B_M * r + (B_R * (u - u_cmd) if hedge else 0.0), -G * e * r, -G * e * x]

    sol = solve_ivp(rhs, (t[0], t[-1]), [0.0, 0.0, *THETA0], method="LSODA", t_eval=t, rtol=1e-11, atol=1e-12,
                    max_step=DT)
    assert sol.success
    return sol.y


@pytest.mark.parametrize("hedging", [True, False])
def test_continuous_loop_matches_lsoda(hedging):
    sc = _scenario(hedging)
    res = simulate(sc.plant, sc.controller, sc.reference, actuators=sc.actuators, x0=[0.0])
    t = np.asarray(res.t)
    x, xr, th_r, th_x = _oracle(t, hedging)
    assert np.max(np.abs(res.x[:, 0] - x)) < 1e-5  # DOPRI5 at rtol 1e-8 against LSODA at 1e-11
    assert np.max(np.abs(res.x_r[:, 0] - xr)) < 1e-5
    theta = np.asarray(res.theta).reshape(t.size, -1)
    assert np.max(np.abs(theta[:, 0] - th_r)) < 1e-5 and np.max(np.abs(theta[:, 1] - th_x)) < 1e-5


def test_hedged_reference_stays_near_the_achievable_trajectory():
    """Saturated (b u at most 0.7 against the 1.4 the command asks), the plain reference model runs
    ahead of what the plant can do and the gains wind up; hedged, it moves with the plant."""
    t = np.arange(0.0, T_END + DT / 2, DT)
    xh, xrh, thh, _ = _oracle(t, True)
    xp, xrp, thp, _ = _oracle(t, False)
    assert np.max(np.abs(xp - xrp)) > 0.2  # the oracle's plain loop is saturated indeed
    sc = _scenario(True)
    res = simulate(sc.plant, sc.controller, sc.reference, actuators=sc.actuators, x0=[0.0])
    e = np.abs(res.x[:, 0] - res.x_r[:, 0])
    assert np.max(e) < 0.25 * np.max(np.abs(xp - xrp))
    assert np.max(np.abs(np.asarray(res.theta).reshape(t.size, -1)[:, 0] - THETA0[0])) < \
        0.5 * np.max(np.abs(thp - THETA0[0]))  # less wind-up of theta_r


def _sampled_oracle(t, hedge: bool):
    """The online law stepped exactly: the plant under a held input, x_r under r linear and
    ``du = u - u_cmd`` held over the interval, Theta by the trapezoid rule."""
    rs = _r(t)
    x, xr, th = 0.0, 0.0, np.array(THETA0)
    e_prev = xi_prev = None
    u_out = []
    u_cmd_prev = u_prev = None
    for k, tk in enumerate(t):
        if k:
            dt = tk - t[k - 1]
            du = (u_prev - u_cmd_prev) if hedge else 0.0
            # x_r' = a_m x_r + b_m (r0 + s tau) + b_r du: exact, by the augmented matrix exponential
            s = (rs[k] - rs[k - 1]) / dt
            # on [x_r, 1, tau]: the constant's row is zero, tau' = 1
            M = np.array([[A_M, B_M * rs[k - 1] + B_R * du, B_M * s], [0, 0, 0], [0, 1.0, 0]])
            xr = (expm(M * dt) @ [xr, 1.0, 0.0])[0]
            x = np.exp(A * dt) * x + (np.exp(A * dt) - 1) / A * B * u_prev
        xi = np.array([rs[k], x])
        e = x - xr
        if k:
            th = th - 0.5 * dt * G * (e_prev * xi_prev + e * xi)
        u_cmd = float(th @ xi)
        u = min(max(u_cmd, LOWER), UPPER)
        u_out.append(u_cmd)
        e_prev, xi_prev, u_cmd_prev, u_prev = e, xi, u_cmd, u
    return np.array(u_out)


@pytest.mark.parametrize("hedging", [True, False])
def test_online_controller_matches_the_exact_sampled_law(hedging):
    sc = _scenario(hedging)
    t = np.arange(0.0, 10.0 + DT / 2, DT)
    want = _sampled_oracle(t, hedging)
    ctl = OnlineController(sc.controller)
    x, u_prev, got = 0.0, None, []
    for k, tk in enumerate(t):
        if k:
            x = np.exp(A * DT) * x + (np.exp(A * DT) - 1) / A * B * u_prev
        u_cmd = float(ctl.step(float(tk), [x], [0.0], [float(_r(tk))],
                               u_applied=None if u_prev is None else [u_prev])[0])
        got.append(u_cmd)
        u_prev = min(max(u_cmd, LOWER), UPPER)
    assert np.max(np.abs(np.array(got) - want)) < 1e-9  # DOPRI5 at rtol 1e-8 over each interval


def test_checkpoint_resumes_bit_for_bit():
    sc = _scenario(True)
    a, b = OnlineController(sc.controller), None
    x, u = [0.3], None
    outs_a, outs_b = [], []
    for k in range(40):
        t = 0.05 * k
        if k == 20:
            b = OnlineController.from_state_dict(sc.controller, a.state_dict())
        ua = a.step(t, x, [0.0], [1.5], u_applied=u)
        outs_a.append(ua.copy())
        if b is not None:
            outs_b.append(b.step(t, x, [0.0], [1.5], u_applied=u).copy())
        u = [min(max(float(ua[0]), LOWER), UPPER)]
        x = [0.9 * x[0] + 0.05 * u[0]]
    assert [o.tolist() for o in outs_a[20:]] == [o.tolist() for o in outs_b]


def test_hedging_needs_actuator_limits():
    with pytest.raises(ScenarioError, match="actuator"):
        parse_scenario(tomllib.loads(_toml(True, actuators=False)))
