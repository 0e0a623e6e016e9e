"""L1 adaptive control: the design condition, the loop's one definition of the law (the leaves
``laws.l1.l1_rhs_at``, ``l1_input_at`` and ``l1_sample_at`` at the law's slots), and the example of Hovakimyan &
Cao (*L1 Adaptive Control Theory*, 2010, Section 2.1.5) against the independent oracle in
tests/oracle_laws.py, the text's properties read off the package's runs (``simulate``); its
trajectories at Gamma = 1e4 to 1e-6 are in tests/test_laws_in_loop.py.

What is compared with the book: its example (A_m = [[0, 1], [-1, -1.4]], b = [0, 1], c = [1, 0],
theta = [4, -4.6], Gamma = 10000, C(s) = 160 / (s + 160), step commands) and the properties its
text states for it: the L1 condition holds, y follows r (k_g = 1) with u -> (1 - theta_1) r, and the
distance to the closed-loop reference system shrinks as 1 / sqrt(Gamma) (its performance bound).
"""

import control as ct
import numpy as np
import pytest
import scipy.linalg as sla
from oracle_laws import L1_AM, L1_B, L1_THETA, _proj_oracle, l1_book_example
from scipy.integrate import solve_ivp

from adaptive_ies.control import l1
from adaptive_ies.control.mrac import ReferenceModel, l1_controller
from adaptive_ies.exceptions import DesignError, ValidationError
from adaptive_ies.laws.base import total
from adaptive_ies.laws.l1 import L1 as L1_LAW, l1_input_at, l1_rhs_at, l1_sample_at
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.simulation import equations as eq
from adaptive_ies.simulation.simulate import simulate

R = 25.0
#: L1's slots of the layout ``I`` (its declaration, through the registry); its compiled functions
#: take the first, ``SL.z``
SL = eq.LAW_SLOTS["l1"]


def _oracle_l1_norm(Am, b, omega):
    """||(sI - A_m)^-1 b (1 - C(s))||_L1 from python-control impulse responses on a fine grid."""
    s = ct.tf("s")
    H = ct.ss2tf(ct.ss(Am, b.reshape(-1, 1), np.eye(2), np.zeros((2, 1))))
    t = np.linspace(0.0, 40.0, 400001)
    rows = []
    for i in range(2):
        G = ct.tf(H.num[i][0], H.den[i][0]) * (1 - omega / (s + omega))
        resp = ct.impulse_response(G, T=t)
        rows.append(np.trapezoid(np.abs(np.squeeze(resp.outputs)), t))
    return max(rows)


def test_l1_condition_of_the_book_example_matches_an_impulse_response_integral():
    for omega in (160.0, 10.0):
        got = l1.check_l1_condition(L1_AM, L1_B.reshape(-1, 1), bandwidth=omega, lipschitz=20.0)
        assert got.norm == pytest.approx(_oracle_l1_norm(L1_AM, L1_B, omega), rel=1e-5)
        assert got.value == pytest.approx(20.0 * got.norm)
    ok = l1.check_l1_condition(L1_AM, L1_B.reshape(-1, 1), bandwidth=160.0, lipschitz=20.0)
    assert ok.passed and "holds" in ok.message and ok.value < 1
    bad = l1.check_l1_condition(L1_AM, L1_B.reshape(-1, 1), bandwidth=10.0, lipschitz=20.0)
    assert not bad.passed and "raise the filter bandwidth" in bad.message


def test_l1_norm_of_a_second_order_filter_loop_both_branches():
    """The modal branch (zeta < 1) and the defective branch (zeta = 1) agree at the seam."""
    a = l1.check_l1_condition(L1_AM, L1_B.reshape(-1, 1), bandwidth=50.0, order=2, zeta=1.0, lipschitz=1.0)
    b = l1.check_l1_condition(L1_AM, L1_B.reshape(-1, 1), bandwidth=50.0, order=2, zeta=0.999999, lipschitz=1.0)
    assert a.norm == pytest.approx(b.norm, rel=1e-4)


@pytest.fixture(scope="module")
def book_runs():
    """The book's example through the package's loop (``simulate``, the projection law) at three
    adaptation gains, each with its LSODA oracle (the command unfiltered, as the package's L1
    augments the nominal controller: ``u = k_g r + C(s)(-thetahat^T x)``), whose closed-loop
    reference system (theta known) is the text's yardstick."""
    nom = LinearModel(A=L1_AM, B=L1_B[:, None])
    plant = Plant(model=LinearModel(A=L1_AM + np.outer(L1_B, L1_THETA), B=L1_B[:, None]), nominal=nom)
    t = np.linspace(0.0, 10.0, 10001)
    out = {}
    for g in (1e2, 1e3, 1e4):
        ctl = l1_controller(plant, l1.L1Settings(bandwidth=160.0, gain=g, theta_max=10.0, sigma_max=0.0, eps=0.1),
                            reference=ReferenceModel.given(L1_AM, L1_B[:, None]))
        res = simulate(plant, ctl, t=t, u_ref=np.full((t.size, 1), R), x0=[0.0, 0.0])
        out[g] = (ctl, res, l1_book_example(R, gamma=g, n_out=t.size, filter_command=False, rtol=1e-7, atol=1e-9))
    return out


def test_book_example_follows_the_text(book_runs):
    """Hovakimyan & Cao, Sec. 2.1.5, read off the package's runs: y follows r (at 10 s within 0.2 %),
    u -> (1 - theta_1) r = -3 r (within 1 %), the distance to the closed-loop reference system falls
    as 1 / sqrt(Gamma) (ratio sqrt(10) per decade within 10 %), projection keeps ||thetahat|| <= 10;
    each run equals its oracle to 1e-4 in x (reached: 2.3e-5)."""
    for ctl, res, o in book_runs.values():
        np.testing.assert_allclose(res.x, o["x"], rtol=0, atol=1e-4)
        assert ctl.theta0[0, 0] == pytest.approx(o["kg"])  # Theta_r = k_g = -1 / (c^T A_m^-1 b) = 1
    ctl, res, o = book_runs[1e4]
    assert res.x[-1, 0] == pytest.approx(R, rel=2e-3)
    assert res.u[-1, 0] == pytest.approx((1 - L1_THETA[0]) * R, rel=1e-2)
    dist = {g: np.abs(run.x - o_g["x_ref"]).max() for g, (_, run, o_g) in book_runs.items()}
    assert dist[1e2] / dist[1e3] == pytest.approx(np.sqrt(10), rel=0.1)
    assert dist[1e3] / dist[1e4] == pytest.approx(np.sqrt(10), rel=0.1)
    assert dist[1e4] < 0.002 * R
    for _, run, _ in book_runs.values():
        assert np.linalg.norm(run.extra["l1_theta"], axis=-1).max() <= 10.0 + 1e-9


def test_piecewise_constant_gain_matches_the_oracle():
    o = l1_book_example(R, law="piecewise", Ts=1e-3, t_end=2.0, n_out=201, rtol=1e-7, atol=1e-9)
    d = l1.l1_design(L1_AM, L1_B.reshape(-1, 1), l1.L1Settings(law="piecewise", sample_period=1e-3))
    np.testing.assert_allclose(d.pwc_gain, o["pwc_gain"], rtol=1e-9)
    assert np.abs(o["x"] - o["x_ref"]).max() < 0.01 * R


# --- the loop's one definition of the law, leaf by leaf ------------------------------------------

def _l1_run(design):
    """Layout ``I``, work vector ``W`` (the design's packed constants in L1's block) and a zero state
    ``z`` of one run with the L1 augmentation ``design`` (no basis, no exogenous input)."""
    n, m = design.B_m.shape
    order = design.settings.filter_order
    I = eq.layout(n, m, 0, 0, 0, laws={"l1": (order,)})
    packed = design.packed()
    o_ls = I[SL.const["scalars"]]
    assert I[eq.O_STORE] - o_ls == packed.size  # the packed constants fill the layout's L1 block
    W = np.zeros(I[eq.W_SIZE])
    W[o_ls:I[eq.O_STORE]] = packed
    z = np.zeros(I[SL.z] + total(L1_LAW.states, {"n": n, "m": m, "order": order}))
    # views of the L1 states [xhat, Thetahat, sigmahat, sigmahat_full, filter]
    views = dict(zip(("xhat", "theta", "sigma", "sigma_full", "chi"), np.split(z[I[SL.z]:], np.cumsum([n, m * n, m, n]))))
    return I, W, z, views


def _hurwitz(rng, n):
    M = rng.normal(size=(n, n))
    return M - (np.abs(np.linalg.eigvals(M).real).max() + 0.5) * np.eye(n)


@pytest.mark.parametrize("law", ["projection", "piecewise"])
def test_l1_rhs_is_the_predictor_and_gamma_times_the_book_projection(law):
    """Predictor, adaptation law and held estimates of ``l1_rhs_at`` at random states, against
    the formulas of Hovakimyan & Cao with the oracle's projection operator (Appendix B), row by row."""
    rng = np.random.default_rng(7)
    n, m, gamma, tmax, smax, eps = 3, 2, 50.0, 1.5, 0.7, 0.1
    Am, Bm = _hurwitz(rng, n), rng.normal(size=(n, m))
    d = l1.l1_design(Am, Bm, l1.L1Settings(bandwidth=[3.0, 4.0], gain=gamma, theta_max=tmax, sigma_max=smax, eps=eps,
                                           law=law))
    I, W, z, v = _l1_run(d)
    PB = sla.solve_continuous_lyapunov(Am.T, -np.eye(n)) @ Bm  # P of A_m^T P + P A_m = -Q, Q = I
    o_tc = I[SL.const["centres"]]
    out = np.zeros((1, z.size))
    for _ in range(100):
        x, xh = rng.normal(size=n), rng.normal(size=n)
        th, sg = rng.normal(size=(m, n)) * rng.uniform(0.2, 1.0), rng.normal(size=m) * 0.7
        tc, sc = rng.normal(size=(m, n)) * 0.1, rng.normal(size=m) * 0.1
        chi = rng.normal(size=m)
        sf = rng.normal(size=n) if law == "piecewise" else np.zeros(n)  # set by the piecewise law only
        f0, fs, dtk = rng.normal(size=n), rng.normal(size=n), rng.uniform(0.0, 0.1)
        z[:n], v["xhat"][:], v["theta"][:], v["sigma"][:], v["sigma_full"][:], v["chi"][:] = x, xh, th.ravel(), sg, sf, chi
        W[o_tc:o_tc + m * n + m] = np.concatenate([tc.ravel(), sc])
        W[I[eq.O_F0]:I[eq.O_F0] + n], W[I[eq.O_FS]:I[eq.O_FS] + n] = f0, fs
        l1_rhs_at(Am, z, I[SL.z], W, I, dtk, out, 0, SL.z)
        dz = dict(zip(v, np.split(out[0, I[SL.z]:], np.cumsum([n, m * n, m, n]))))
        f = f0 + dtk * fs  # the reference model's forcing, linear over the interval
        if law == "projection":
            np.testing.assert_allclose(dz["xhat"], Am @ xh + f + Bm @ (chi + th @ x + sg), rtol=1e-12, atol=1e-12)
            s = (xh - x) @ PB  # (xtilde^T P B_m)_j
            for j in range(m):
                ref = gamma * _proj_oracle(th[j] - tc[j], -s[j] * x, tmax, eps)
                np.testing.assert_allclose(dz["theta"][j * n:(j + 1) * n], ref, rtol=1e-9, atol=1e-10)
                ref_s = gamma * _proj_oracle(np.array([sg[j] - sc[j]]), np.array([-s[j]]), smax, eps)
                np.testing.assert_allclose(dz["sigma"][j], ref_s[0], rtol=1e-9, atol=1e-10)
        else:  # sigmahat_full enters the predictor; the estimates are held between samples
            np.testing.assert_allclose(dz["xhat"], Am @ xh + f + Bm @ chi + sf, rtol=1e-12, atol=1e-12)
            assert not dz["theta"].any() and not dz["sigma"].any()
        assert not dz["sigma_full"].any()


def test_l1_sample_is_the_piecewise_constant_law():
    """``l1_sample_at``: sigmahat_full = -Phi(T_s)^-1 e^{A_m T_s} (xhat - x), sigmahat = B_m^+ sigmahat_full
    (Hovakimyan & Cao, Sec. 3.3), with Phi(T_s) = int_0^T_s e^{A_m tau} dtau from one exponential of an
    augmented matrix (not the design's A_m^-1 (e^{A_m T_s} - I)); the projection law is left alone."""
    rng = np.random.default_rng(3)
    n, m, Ts = 3, 2, 0.05
    Am, Bm = _hurwitz(rng, n), rng.normal(size=(n, m))
    aug = sla.expm(np.block([[Am, np.eye(n)], [np.zeros((n, 2 * n))]]) * Ts)
    gain = -np.linalg.solve(aug[:n, n:], aug[:n, :n])
    for law in ("piecewise", "projection"):
        I, W, z, v = _l1_run(l1.l1_design(Am, Bm, l1.L1Settings(law=law, sample_period=Ts)))
        x, xh = rng.normal(size=n), rng.normal(size=n)
        z[:n], v["xhat"][:] = x, xh
        before = z.copy()
        assert l1_sample_at(z, z, I[SL.z], I, W, SL.z) == (law == "piecewise")
        if law == "piecewise":
            np.testing.assert_allclose(v["sigma_full"], gain @ (xh - x), rtol=1e-8)
            np.testing.assert_allclose(v["sigma"], np.linalg.pinv(Bm) @ v["sigma_full"], rtol=1e-10)
        else:
            np.testing.assert_array_equal(z, before)


@pytest.mark.parametrize("order", [1, 2])
def test_l1_filter_step_response_and_dc_gain_match_python_control(order):
    """The filter of ``l1_rhs_at`` driven by v = -(Thetahat x + sigmahat) = 1, its output read
    by ``l1_input_at``, against python-control's step response of C(s) per input."""
    omega, zeta = np.array([20.0, 5.0]), 0.6
    d = l1.l1_design(L1_AM, np.eye(2), l1.L1Settings(bandwidth=omega, filter_order=order, zeta=zeta))
    I, W, z, v = _l1_run(d)
    v["theta"][:] = np.random.default_rng(1).normal(size=4)  # multiplies x = 0
    v["sigma"][:] = -1.0
    out = np.zeros((1, z.size))
    o_u = I[eq.O_U]
    t = np.linspace(0.0, 1.0, 201)

    def rhs(tt, chi):
        v["chi"][:] = chi
        l1_rhs_at(L1_AM, z, I[SL.z], W, I, 0.0, out, 0, SL.z)
        return out[0, -2 * order:].copy()

    def output(chi):
        v["chi"][:] = chi
        W[o_u:o_u + 2] = 0.0
        l1_input_at(z, W, I, SL.z)  # adds u_ad to the input
        return W[o_u:o_u + 2].copy()

    sol = solve_ivp(rhs, (0, 1), np.zeros(2 * order), t_eval=t, rtol=1e-10, atol=1e-12)
    y = np.array([output(c) for c in sol.y.T])
    for j, w in enumerate(omega):
        G = ct.tf([w], [1, w]) if order == 1 else ct.tf([w * w], [1, 2 * zeta * w, w * w])
        np.testing.assert_allclose(y[:, j], np.squeeze(ct.step_response(G, T=t).outputs), atol=1e-7)
    steady = np.ones(2) if order == 1 else np.array([1.0, 0.0, 1.0, 0.0])  # chi = v (and dchi/dt = 0)
    np.testing.assert_allclose(rhs(0.0, steady), 0.0, atol=1e-12)  # DC gain 1: the output rests at v
    np.testing.assert_allclose(output(steady), 1.0)


def test_bad_settings_and_designs_are_refused():
    with pytest.raises(ValidationError, match="bandwidth"):
        l1.L1Settings(bandwidth=-1.0)
    with pytest.raises(ValidationError, match="filter_order"):
        l1.L1Settings(filter_order=3)
    with pytest.raises(ValidationError, match="law"):
        l1.L1Settings(law="fast")
    with pytest.raises(ValidationError, match="sample_period"):
        l1.L1Settings(sample_period=0.0)
    with pytest.raises(ValidationError, match=r"l1.eps: .* \(0, 1\]"):
        l1.L1Settings(eps=2.0)
    with pytest.raises(DesignError, match="Hurwitz"):
        l1.l1_design(np.array([[1.0]]), np.array([[1.0]]))
    with pytest.raises(DesignError, match="bandwidth"):
        l1.l1_design(L1_AM, np.eye(2), l1.L1Settings(bandwidth=[1.0, 2.0, 3.0]))
    with pytest.raises(ValidationError, match="lipschitz"):
        l1.check_l1_condition(L1_AM, L1_B.reshape(-1, 1), bandwidth=10.0)
    res = l1.check_l1_condition(np.array([[0.5]]), np.array([[1.0]]), bandwidth=1.0, lipschitz=1.0)
    assert not res.passed and "not Hurwitz" in res.message
