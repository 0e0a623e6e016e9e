"""The scalar reference governor (control/governor.py) and any controller wearing it.

Oracles, all written here: the zero-order-hold model from scipy's ``cont2discrete``; the predicted
loop simulated forward sample by sample with the held governed reference; ``kappa`` by a brute-force
search over a grid of ``kappa``; the governed loop's admissibility by a continuous forward
simulation with scipy's ``solve_ivp`` (inputs held over each sample); and the actuators' limits
themselves.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from oracle import lqr_gain

from adaptive_ies.control.governor import GovernorSettings, ReferenceGovernor, governor_settings
from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.control.mrac import lqr_controller
from adaptive_ies.exceptions import DesignError, ValidationError
from adaptive_ies.models.actuators import Actuators
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.governed import Governed
from adaptive_ies.online.sampled import simulate_sampled

A = np.array([[-0.2, 1.0], [0.0, -0.5]])
B = np.array([[0.0], [1.0]])
D = np.array([0.05, 0.1])
ACT = Actuators([-1.0], [1.0], rate=[0.4])
MODEL = LinearModel(A, B, D)
TRACKER = LQRTracker(MODEL, Q=1.0, R=3.0)
K = lqr_gain(A, B, 1.0, 3.0)  # scipy's Riccati solution: the oracles' loop does not take the package's design


def _zoh(dt: float = 1.0):
    """scipy's ZOH of [B, D] (D as an input held at 1)."""
    Ad, BD, *_ = cont2discrete((A, np.column_stack([B, D]), np.eye(2), np.zeros((2, 2))), dt, method="zoh")
    return Ad, BD[:, :1], BD[:, 1]


def _admissible(x, xv, uv, u_prev, steps: int, eps: float) -> np.ndarray:
    """Per row of ``xv`` (G, 2), ``uv`` (G, 1): the predicted loop ``u = -K (x - x_v) + u_v`` from ``x``,
    forward sample by sample, within the limits, and its steady state within them less the margin."""
    Ad, Bd, c = _zoh()
    xv, uv = np.atleast_2d(xv), np.atleast_2d(uv)
    X = np.tile(np.asarray(x, float), (xv.shape[0], 1))
    ok = np.ones(xv.shape[0], bool)
    up = None if u_prev is None else np.tile(u_prev, (xv.shape[0], 1))
    for _ in range(steps):
        U = -(X - xv) @ K.T + uv
        ok &= np.all((U <= 1.0 + 1e-9) & (U >= -1.0 - 1e-9), axis=1)
        if up is not None:
            ok &= np.all(np.abs(U - up) <= 0.4 + 1e-9, axis=1)
        X, up = X @ Ad.T + U @ Bd.T + c, U
    # the steady state: the fixed point of the loop
    X_ss = np.linalg.solve(np.eye(2) - Ad + Bd @ K, Bd @ (K @ xv.T + uv.T) + c[:, None]).T
    U_ss = -(X_ss - xv) @ K.T + uv
    return ok & np.all((U_ss <= 1.0 - 2 * eps + 1e-9) & (U_ss >= -1.0 + 2 * eps - 1e-9), axis=1)


def test_kappa_equals_a_brute_force_search():
    gov = ReferenceGovernor(MODEL, K, ACT, GovernorSettings(compensation=False, estimate_gain=0.0, decay=1e-6))
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(60):
        # a governed reference from which the loop is admissible, and a target anywhere
        xv_prev = rng.uniform(-1, 1, 2)
        uv_prev = rng.uniform(-0.3, 0.3, 1)
        x = xv_prev + rng.normal(0, 0.05, 2)
        u_prev = -K @ (x - xv_prev) + uv_prev
        if not _admissible(x, xv_prev, uv_prev, u_prev, 3 * gov.horizon, gov.settings.epsilon)[0]:
            continue
        xr, ur = rng.uniform(-6, 6, 2), rng.uniform(-2, 2, 1)
        Gw, h = gov.constraints(x, None, u_prev)
        w_prev, w_r = K @ xv_prev + uv_prev, K @ xr + ur
        kappa, ok = gov.largest_kappa(Gw @ w_prev - h, Gw @ (w_r - w_prev))
        assert ok
        grid = np.linspace(0.0, 1.0, 2001)
        # three times the governor's horizon: its steady-state margin must cover the tail it does not predict
        ok = _admissible(x, xv_prev + grid[:, None] * (xr - xv_prev), uv_prev + grid[:, None] * (ur - uv_prev), u_prev,
                         3 * gov.horizon, gov.settings.epsilon)
        best = grid[ok].max()  # kappa = 0 is admissible by construction
        assert best - 1e-9 <= kappa < best + grid[1] + 1e-9
        checked += 1
    assert checked >= 20


def _step_reference(T: int = 160) -> ReferenceTrajectory:
    """A step from one equilibrium to another whose transient the input cannot follow within +-1."""
    t = np.arange(T, dtype=float)
    def equilibrium(x1: float):
        # x1' = -0.2 x1 + x2 + 0.05 = 0, x2' = -0.5 x2 + u + 0.1 = 0
        x2 = 0.2 * x1 - 0.05
        return np.array([x1, x2]), np.array([0.5 * x2 - 0.1])
    x0, u0 = equilibrium(0.0)
    x1, u1 = equilibrium(2.5)  # u1 = 0.1: inside the range, reachable
    x_ref = np.where(t[:, None] < 10, x0, x1)
    u_ref = np.where(t[:, None] < 10, u0, u1)
    return ReferenceTrajectory(t, x_ref, u_ref)


class _Tracker:
    """A plain step controller: the LQR tracker written out (the package's step() interface)."""

    def step(self, t, x, x_ref, u_ref, *, w=None, u_applied=None):
        return -K @ (np.asarray(x) - x_ref) + u_ref


@pytest.mark.parametrize("kind", ["step", "controller"])
def test_the_governed_loop_never_commands_outside_the_limits(kind):
    ref = _step_reference()
    plant = Plant.nominal_plant(MODEL)

    def make():
        return _Tracker() if kind == "step" else lqr_controller(TRACKER)

    gov = ReferenceGovernor(MODEL, K, ACT)
    runs = simulate_sampled([plant, plant], [make(), Governed(make(), gov)], ref, actuators=ACT).runs
    free, governed = (r.extra["u_cmd"] for r in runs)
    assert np.max(np.abs(free)) > 1.2  # the step asks for more than the range ungoverned
    assert np.all(governed <= 1.0 + 1e-9) and np.all(governed >= -1.0 - 1e-9)
    assert np.all(np.abs(np.diff(governed, axis=0)) <= 0.4 + 1e-9)
    assert gov.counts["inadmissible"] == 0
    # the governed reference reaches the target: the loop ends on the reference
    assert np.max(np.abs(runs[1].x[-1] - ref.x_ref[-1])) < 0.05
    assert gov.kappas[0] == 1.0 and np.min(gov.kappas) < 1.0


def test_governed_references_are_admissible_in_continuous_time():
    """From the governed state and reference at a few samples, the loop with the reference held and the
    inputs held over each second, integrated by scipy, commands within the limits."""
    ref = _step_reference()
    gov = ReferenceGovernor(MODEL, K, ACT, GovernorSettings(compensation=False))
    ctl = Governed(_Tracker(), gov)
    plant = Plant.nominal_plant(MODEL)
    refs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    orig = gov.govern

    def spy(t, x, xr, ur, *, u_applied=None):
        out = orig(t, x, xr, ur, u_applied=u_applied)
        refs[int(round(t))] = out
        return out

    gov.govern = spy
    run = simulate_sampled([plant], [ctl], ref, actuators=ACT).runs[0]
    for k in (10, 11, 12, 15, 20, 40):
        xv, uv = refs[k]
        x, u_prev = run.x[k].copy(), run.u[k - 1]
        for _ in range(3 * gov.horizon):
            u = -K @ (x - xv) + uv
            assert np.all(np.abs(u) <= 1.0 + 1e-7) and np.all(np.abs(u - u_prev) <= 0.4 + 1e-7)
            sol = solve_ivp(lambda _t, z: A @ z + B @ u + D, (0.0, 1.0), x, method="LSODA", rtol=1e-10, atol=1e-12)
            x, u_prev = sol.y[:, -1], u


def test_the_estimate_is_the_matched_uncertainty_and_compensation_shifts_the_limits():
    """On a plant with a constant matched input offset, the estimate converges to it; the governor that
    assumes the controller cancels it keeps the nominal command within the limits shifted by it."""
    offset = 0.3
    true = LinearModel(A, B, D + B[:, 0] * offset)
    ref = _step_reference()
    gov = ReferenceGovernor(MODEL, K, ACT, GovernorSettings(estimate_gain=1.0))
    plant = Plant(true, MODEL)
    simulate_sampled([plant], [Governed(_Tracker(), gov)], ref, actuators=ACT)
    assert gov.sigma == pytest.approx([offset], abs=1e-8)
    Gw, h = gov.constraints(np.zeros(2), gov.sigma, None)
    Gw0, h0 = ReferenceGovernor(MODEL, K, ACT, GovernorSettings(estimate_gain=1.0)).constraints(np.zeros(2), [0.0])
    # the magnitude rows of the first command are -K x + w - sigma <= 1: sigma loosens the upper limit
    w_hi = np.min(h[:1] / Gw[:1, 0])
    w_hi0 = np.min(h0[:1] / Gw0[:1, 0])
    assert w_hi - w_hi0 == pytest.approx(offset, rel=1e-9)


def test_settings_refused_with_clear_errors():
    assert governor_settings({"horizon": 30, "compensation": False}) == GovernorSettings(horizon=30, compensation=False)
    bad = [({"horizn": 3}, "governor.horizn: unknown key; allowed keys: sample_time"),
           ({"horizon": 2.5}, "governor.horizon: expected a whole number"),
           ({"horizon": True}, "governor.horizon: expected a whole number"),
           ({"compensation": 1}, "governor.compensation: expected true or false"),
           ({"epsilon": 0.7}, "epsilon: the steady state's margin must lie in [0, 0.5)"),
           ({"estimate_gain": 2}, "estimate_gain: must lie in [0, 1]"),
           ({"decay": 1.0}, "decay: must lie in (0, 1)"),
           ({"sample_time": "1s"}, "governor.sample_time: expected a number")]
    for table, words in bad:
        with pytest.raises(ValidationError, match=None) as info:
            governor_settings(table)
        assert words in str(info.value), (table, str(info.value))
    with pytest.raises(ValidationError, match="expected a table"):
        governor_settings([("horizon", 3)])
    unstable = LinearModel(np.array([[0.1, 0.0], [0.0, 0.2]]), B, D)
    with pytest.raises(DesignError, match="not stable"):
        ReferenceGovernor(unstable, np.zeros((1, 2)), ACT)
    with pytest.raises(ValidationError, match="finite magnitude limits"):
        ReferenceGovernor(MODEL, K, Actuators([-np.inf], [1.0]))
    with pytest.raises(ValidationError, match="must be a Controller or have step"):
        Governed(object(), ReferenceGovernor(MODEL, K, ACT))
