"""The one-step law's compiled kernels on their fast paths (control/one_step.py).

Oracles, all written here: the least-squares update as its textbook formula in numpy (the covariance
symmetrised after it); the projection's quadratic programme by scipy's SLSQP, its solution point and
not only its cost; and the closed-form linear programme as a plain-Python enumeration of the same
vertices with the parallel-lines rule written with ``math.hypot`` (the compiled test skips the two
hypots away from the rule's threshold, so its decisions, and the bits of its answer, must be the
rule's).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from adaptive_ies.control.one_step import lp2_box, project_dominant, rls_update


def _rls_formula(theta, P, xi, y, lam, trace_max):
    Pxi = P @ xi
    den = lam + xi @ Pxi
    theta = theta + np.outer(y - theta @ xi, Pxi) / den
    P = (P - np.outer(Pxi, Pxi) / den) / lam
    P = 0.5 * (P + P.T)
    tr = np.trace(P)
    return theta, (P * (trace_max / tr) if tr > trace_max else P)


@pytest.mark.parametrize("lam", [1.0, 0.93])
@pytest.mark.parametrize("symmetric", [True, False])
def test_rls_update_matches_the_symmetrised_formula(lam, symmetric):
    """The pairwise update equals the full update then the symmetrisation, for a caller's asymmetric ``P``
    too (and exact zeros of either sign off the diagonal), and leaves ``P`` exactly symmetric."""
    rng = np.random.default_rng(41 + int(symmetric) + int(100 * lam))
    q, p = 6, 2
    for trial in range(40):
        L = rng.normal(size=(q, q))
        P = L @ L.T + 0.1 * np.eye(q)
        if not symmetric:
            P = P + 0.05 * rng.normal(size=(q, q))
        if trial % 4 == 0:  # zeros off the diagonal, one of them negative
            P[0, 1] = P[1, 0] = 0.0
            P[2, 3], P[3, 2] = -0.0, 0.0
        theta = rng.normal(size=(p, q))
        xi, y = rng.normal(size=q), rng.normal(size=p)
        trace_max = np.inf if trial % 3 else 0.5 * np.trace(P)
        want_t, want_P = _rls_formula(theta, P, xi, y, lam, trace_max)
        rls_update(theta, P, xi, y, lam, trace_max)
        np.testing.assert_allclose(theta, want_t, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(P, want_P, rtol=1e-11, atol=1e-12 * np.abs(want_P).max())
        assert np.array_equal(P, P.T)


def test_rls_symmetric_covariance_over_a_run():
    """Many updates (forgetting, the trace bound reached): ``P`` stays exactly symmetric and on the formula's path."""
    rng = np.random.default_rng(5)
    q = 7
    theta, P = np.zeros((2, q)), 100.0 * np.eye(q)
    want_t, want_P = theta.copy(), P.copy()
    for _ in range(400):
        xi = np.concatenate([rng.normal(size=q - 1) * 10.0 ** rng.uniform(-2, 1, size=q - 1), [1.0]])
        y = rng.normal(size=2)
        want_t, want_P = _rls_formula(want_t, want_P, xi, y, 0.98, 7e2)
        rls_update(theta, P, xi, y, 0.98, 7e2)
        assert np.array_equal(P, P.T)
    np.testing.assert_allclose(P, want_P, rtol=1e-9, atol=1e-12 * np.abs(want_P).max())
    np.testing.assert_allclose(theta, want_t, rtol=1e-9, atol=1e-9)


def _margin(t, j, iu, m):
    lam = np.eye(m)[j] + t[iu:iu + m]
    return lam[j] - np.sum(np.abs(np.delete(lam, j)))


def _slsqp_projection(t0, P, j, iu, m, delta):
    """The projection by SLSQP on ``z`` with ``t = t0 + L z``, ``P = L L'`` (the metric made Euclidean:
    SLSQP on ``t`` itself stalls where ``P`` spans decades)."""
    L = np.linalg.cholesky(P)
    cons = []
    for mask in range(1 << (m - 1)):
        sgn = np.array([(-1.0 if (mask >> b) & 1 else 1.0) for b in range(m - 1)])
        row = np.insert(-sgn, j, 1.0)  # Lambda_jj - sum_i s_i Lambda_ji = row . (e_j + t_u)
        a = np.zeros(t0.size)
        a[iu:iu + m] = row
        cons.append({"type": "ineq", "fun": lambda z, a=a: a @ (t0 + L @ z) + 1.0 - delta,
                     "jac": lambda z, a=a: a @ L})
    res = minimize(lambda z: z @ z, np.zeros(t0.size), jac=lambda z: 2.0 * z, constraints=cons, method="SLSQP",
                   options={"ftol": 1e-13, "maxiter": 1000})
    assert res.success, res.message
    return t0 + L @ res.x


@pytest.mark.parametrize("m", [2, 3, 4])
def test_projection_point_matches_slsqp(m):
    """Rows outside the set move to SLSQP's solution (the point); rows inside, near the boundary or not,
    are left bit for bit; ``P`` spread over decades of eigenvalues as the run's becomes."""
    rng = np.random.default_rng(70 + m)
    q, iu, delta = m + 3, 1, 0.1
    moved = 0
    for trial in range(25):
        Q, _ = np.linalg.qr(rng.normal(size=(q, q)))
        P = Q @ np.diag(10.0 ** rng.uniform(-4, 2, size=q)) @ Q.T
        P = 0.5 * (P + P.T)
        theta = rng.normal(scale=0.6, size=(m, q))
        if trial % 5 == 0:  # row 0 just inside the set: margin delta + 1e-13
            theta[0, iu:iu + m] *= 0.0
            theta[0, iu] = delta + 1e-13 - 1.0
        before = theta.copy()
        n_moved = project_dominant(theta, P, iu, delta)
        Pinv = np.linalg.inv(P)
        outside = [j for j in range(m) if _margin(before[j], j, iu, m) < delta - 1e-15]
        assert n_moved == len(outside)
        for j in range(m):
            if j not in outside:
                assert np.array_equal(theta[j], before[j])
                continue
            moved += 1
            want = _slsqp_projection(before[j], P, j, iu, m, delta)
            assert _margin(theta[j], j, iu, m) >= delta - 1e-9
            f_ours = (theta[j] - before[j]) @ Pinv @ (theta[j] - before[j])
            f_want = (want - before[j]) @ Pinv @ (want - before[j])
            assert f_ours <= f_want * (1 + 1e-7) + 1e-12
            # the projection is unique: the points agree in the metric's scale
            d = theta[j] - want
            assert np.sqrt(d @ Pinv @ d) <= 1e-5 * (1.0 + np.sqrt(f_want))
    assert moved >= 10  # the regime the test is for: many rows start outside the set


def _lp_cost(G, h, w, band, up, eps, u0, u1):
    f = 0.0
    for i in range(G.shape[0]):
        f += w[i] * max(abs(G[i, 0] * u0 + G[i, 1] * u1 - h[i]) - band[i], 0.0)
    return f + eps[0] * abs(u0 - up[0]) + eps[1] * abs(u1 - up[1])


def _reference_lp2(G, h, w, band, up, eps, lo, hi):
    """The closed form's vertex enumeration (module docstring of control/one_step.py) in plain Python,
    two lines parallel when ``|det| <= 1e-13 hypot(a_k) hypot(a_l)``."""
    lines = []
    for i in range(G.shape[0]):
        if w[i] > 0.0 and (G[i, 0] != 0.0 or G[i, 1] != 0.0):
            if band[i] > 0.0:
                lines += [(G[i, 0], G[i, 1], h[i] + band[i]), (G[i, 0], G[i, 1], h[i] - band[i])]
            else:
                lines.append((G[i, 0], G[i, 1], h[i]))
    for j in range(2):
        if eps[j] > 0.0:
            lines.append((1.0 if j == 0 else 0.0, 1.0 if j == 1 else 0.0, up[j]))
    tol = [1e-12 * (1.0 + abs(lo[j]) + abs(hi[j])) for j in range(2)]
    best, arg = math.inf, (lo[0], lo[1])

    def consider(u0, u1):
        nonlocal best, arg
        f = _lp_cost(G, h, w, band, up, eps, u0, u1)
        if f < best:
            best, arg = f, (u0, u1)
    for c in range(4):
        consider(lo[0] if (c & 1) == 0 else hi[0], lo[1] if (c & 2) == 0 else hi[1])
    for a0, a1, b in lines:
        a = (a0, a1)
        for fixed in range(2):
            free = 1 - fixed
            if a[free] == 0.0:
                continue
            for v in (lo[fixed], hi[fixed]):
                uf = (b - a[fixed] * v) / a[free]
                if lo[free] - tol[free] <= uf <= hi[free] + tol[free]:
                    uf = min(max(uf, lo[free]), hi[free])
                    consider(*((v, uf) if fixed == 0 else (uf, v)))
    for k in range(len(lines)):
        for l in range(k + 1, len(lines)):
            (ak0, ak1, bk), (al0, al1, bl) = lines[k], lines[l]
            det = ak0 * al1 - ak1 * al0
            if abs(det) <= 1e-13 * (math.hypot(ak0, ak1) * math.hypot(al0, al1)):
                continue
            u0 = (bk * al1 - ak1 * bl) / det
            u1 = (ak0 * bl - bk * al0) / det
            if lo[0] - tol[0] <= u0 <= hi[0] + tol[0] and lo[1] - tol[1] <= u1 <= hi[1] + tol[1]:
                consider(min(max(u0, lo[0]), hi[0]), min(max(u1, lo[1]), hi[1]))
    return np.array(arg), best


def test_closed_form_lp_parallel_rule_is_the_hypot_rule():
    """Line pairs on both sides of the parallel threshold (and ordinary problems): the compiled programme
    returns the plain-Python enumeration's point and cost, bit for bit."""
    rng = np.random.default_rng(2299)
    parallel = 0
    for trial in range(400):
        n = 2 if trial % 2 == 0 else int(rng.integers(1, 5))
        G = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-3, 2, size=(n, 1))
        lo = rng.uniform(-2, 1, size=2)
        hi = lo + rng.uniform(0.0, 3.0, size=2)
        up = rng.uniform(lo, hi)
        h = G @ rng.uniform(lo - 1, hi + 1) + rng.normal(scale=0.1, size=n) * rng.integers(0, 2)
        w = rng.uniform(0.1, 10.0, size=n)
        band = rng.uniform(0, 0.2, size=n) * rng.integers(0, 2, size=n)
        eps = rng.uniform(0, 1e-3, size=2) * rng.integers(0, 2)
        if trial % 2 == 0:
            # row 1 is row 0 turned by a relative det of about 1e-13 (either side of the rule), both through
            # the origin inside the box, no tie-break: their crossing, exactly the origin at no cost, is
            # the optimum exactly when the rule does not call them parallel
            s = 1e-13 * (1.0 + rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-9, -1))
            c, d = G[0]
            G[1] = rng.uniform(0.1, 10.0) * np.array([c - s * d, d + s * c]) / math.sqrt(1.0 + s * s)
            lo, hi = rng.uniform(-2.0, -0.1, size=2), rng.uniform(0.1, 2.0, size=2)
            h, band, eps = np.zeros(2), np.zeros(2), np.zeros(2)
            det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
            parallel += abs(det) <= 1e-13 * (math.hypot(*G[0]) * math.hypot(*G[1]))
        out = np.empty(2)
        f = lp2_box(G, h, w, band, up, eps, lo, hi, out)
        want, f_want = _reference_lp2(G, h, w, band, up, eps, lo, hi)
        assert np.array_equal(out, want) and f == f_want, (trial, out, want, f, f_want)
    assert 50 <= parallel <= 150  # both sides of the rule


def _lp2_against_highs_and_enumeration(trial, G, h, w, band, up, eps, lo, hi):
    """The compiled programme's point and cost, checked: the cost is HiGHS's minimum (its own
    formulation) and the point the plain enumeration's."""
    from adaptive_ies.control.one_step import lp_box_linprog

    out = np.empty(2)
    f = lp2_box(G, h, w, band, up, eps, lo, hi, out)
    want, f_want = _reference_lp2(G, h, w, band, up, eps, lo, hi)
    _, f_highs = lp_box_linprog(G, h, w, band, up, eps, lo, hi)
    assert abs(f - f_highs) <= 1e-9 * (1.0 + abs(f_highs)), (trial, f, f_highs)
    assert np.allclose(out, want, rtol=0, atol=1e-12) and abs(f - f_want) <= 1e-12 * (1.0 + f_want), \
        (trial, out, want, f, f_want)
    return out, f


def test_closed_form_lp_where_the_error_dominates_the_tie_break():
    """Two states, no dead band and a tie-break far below the error's slopes (the study's programme):
    the compiled step takes the states' crossing when it lies inside the box and skips the inside
    crossings when it does not. Both answers are HiGHS's minimum (its own formulation) and the plain
    enumeration's point; a tie-break large enough to move the optimum off the crossing still gets
    the enumeration's answer."""
    rng = np.random.default_rng(4127)
    inside = large = 0
    for trial in range(300):
        G = rng.normal(size=(2, 2)) * 10.0 ** rng.uniform(-2, 1, size=(2, 1))
        lo = rng.uniform(-2, 1, size=2)
        hi = lo + rng.uniform(0.05, 3.0, size=2)
        up = rng.uniform(lo, hi)
        u_star = rng.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo))  # inside the box or not
        h = G @ u_star
        w = rng.uniform(0.1, 10.0, size=2)
        band = np.zeros(2)
        big = trial % 5 == 0  # a tie-break that outweighs an error slope: the crossing is not the minimum
        eps = rng.uniform(1.0, 50.0, size=2) if big else rng.uniform(0, 1e-6, size=2)
        out, f = _lp2_against_highs_and_enumeration(trial, G, h, w, band, up, eps, lo, hi)
        if not big and np.all((lo < u_star) & (u_star < hi)):
            inside += 1
            np.testing.assert_allclose(out, u_star, rtol=1e-9, atol=1e-12)
        large += big
    assert 60 <= inside <= 200 and large == 60  # both branches and the fallback were taken


def test_closed_form_lp_holds_the_input_inside_the_dead_band():
    """Where the held input keeps every predicted error within its dead band (and the tie-break
    weighs both moves) the programme does not move: it returns the held input itself, at cost 0,
    HiGHS's minimum (its own formulation) and the plain enumeration's point. Held inputs past a band,
    or a tie-break weight of 0, get the enumeration's answer. (A shortcut that tested for this first
    was measured and dropped: about 10 % slower on the rows without a band, no faster with one.)"""
    rng = np.random.default_rng(8123)
    held = 0
    for trial in range(300):
        n = int(rng.integers(1, 4))
        G = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-2, 1, size=(n, 1))
        lo = rng.uniform(-2, 1, size=2)
        hi = lo + rng.uniform(0.05, 3.0, size=2)
        up = rng.uniform(lo, hi)
        w = rng.uniform(0.1, 10.0, size=n)
        band = rng.uniform(0.01, 0.3, size=n)
        # the held input's errors: within the bands (a share up to 1), or past one of them
        share = rng.uniform(-1, 1, size=n) * (1.0 if trial % 3 else rng.uniform(1.05, 3.0))
        h = G @ up - share * band
        eps = rng.uniform(1e-7, 1e-3, size=2) * (rng.integers(0, 2, size=2) if trial % 7 == 0 else 1)
        out, f = _lp2_against_highs_and_enumeration(trial, G, h, w, band, up, eps, lo, hi)
        if np.all(np.abs(share) <= 1.0) and np.all(eps > 0):
            held += 1
            assert np.array_equal(out, up) and f == 0.0, (trial, out, up, f)
    assert 100 <= held <= 250
