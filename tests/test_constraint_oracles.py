"""The projection operator's textbook properties, against the oracle's formula (tests/oracle_constraints.py).

The scalar example of issue 11 (Karason & Annaswamy) is held to its oracle through the package's
loop in tests/test_law_modifications.py: protected, unprotected and from beyond the limit."""

import math

import numba
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from adaptive_ies.control.projection import check_projection_bounds, projection, projection_f, projection_range
from adaptive_ies.exceptions import ValidationError
from oracle_constraints import proj_oracle

PROJ = [pytest.param(projection, id="python"), pytest.param(numba.njit(projection), id="njit")]
PROJ_F = [pytest.param(projection_f, id="python"), pytest.param(numba.njit(projection_f), id="njit")]
PROJ_RANGE = [pytest.param(projection_range, id="python"), pytest.param(numba.njit(projection_range), id="njit")]


@pytest.mark.parametrize("proj", PROJ)
def test_projection_matches_the_papers_formula_and_is_identity_inside(proj):
    rng = np.random.default_rng(11)
    theta_max, eps = 2.0, 0.2
    out = np.empty(5)
    for _ in range(300):
        c = rng.normal(size=5)
        theta = c + rng.normal(size=5) * rng.uniform(0.1, 1.2)
        y = rng.normal(size=5) * 10
        proj(theta, y, c, theta_max, eps, out)
        np.testing.assert_allclose(out, proj_oracle(theta, y, c, theta_max, eps), rtol=1e-12, atol=1e-12)
        d = np.linalg.norm(theta - c)
        if d <= theta_max / math.sqrt(1 + eps):  # f <= 0: untouched
            assert np.array_equal(out, y)


@pytest.mark.parametrize("proj", PROJ)
def test_projection_removes_the_outward_part_on_the_outer_ball(proj):
    theta_max, eps = 1.5, 0.1
    c = np.array([0.3, -0.2, 0.1])
    direction = np.array([1.0, 2.0, -2.0]) / 3.0
    theta = c + theta_max * direction  # f = 1
    y = 4.0 * direction + np.array([2.0, -1.0, 0.0])  # outward plus a tangential part
    out = np.empty(3)
    proj(theta, y, c, theta_max, eps, out)
    assert out @ direction == pytest.approx(0.0, abs=1e-12)  # tangent to the boundary
    proj(theta, -y, c, theta_max, eps, out)
    assert np.array_equal(out, -y)  # pointing inward: untouched


@pytest.mark.parametrize("proj", PROJ)
def test_projection_inequality_for_ideal_gains_inside(proj):
    # (theta - theta*)^T (Proj(theta, y) - y) <= 0 whenever f(theta*) <= 0: what makes the Lyapunov proof go through
    rng = np.random.default_rng(5)
    theta_max, eps = 1.0, 0.5
    c = np.zeros(4)
    out = np.empty(4)
    worst = -np.inf
    for _ in range(2000):
        star = rng.normal(size=4)
        star *= rng.uniform(0, 1) * theta_max / math.sqrt(1 + eps) / np.linalg.norm(star)
        theta = rng.normal(size=4)
        theta *= rng.uniform(0.5, 1.0) * theta_max / np.linalg.norm(theta)  # often in the annulus 0 < f <= 1
        y = rng.normal(size=4) * 5
        proj(theta, y, c, theta_max, eps, out)
        worst = max(worst, (theta - star) @ (out - y))
    assert worst <= 1e-12


@pytest.mark.parametrize("proj_f", PROJ_F)
@pytest.mark.parametrize("proj", PROJ)
def test_estimate_never_leaves_the_outer_ball_when_driven_outward(proj, proj_f):
    theta_max, eps, gamma = 2.0, 0.3, 50.0
    c = np.array([1.0, -1.0, 0.5])

    def y_of(t, theta):  # hard outward push plus a rotating part
        d = theta - c
        return 20.0 * d / max(np.linalg.norm(d), 1e-9) + 15.0 * np.array([math.cos(t), math.sin(t), math.cos(2 * t)])

    def f(t, theta, use):
        y = y_of(t, theta)
        if not use:
            return gamma * y
        out = np.empty(3)
        proj(np.ascontiguousarray(theta), y, c, theta_max, eps, out)
        return gamma * out

    theta0 = c + np.array([0.1, 0.0, 0.0])
    sol = solve_ivp(f, (0, 20), theta0, args=(True,), method="LSODA", rtol=1e-9, atol=1e-11, max_step=0.01)
    fs = np.array([proj_f(np.ascontiguousarray(th), c, theta_max, eps) for th in sol.y.T])
    assert fs.max() <= 1 + 1e-6 and fs.max() > 0.9  # pressed to the boundary, never through it
    free = solve_ivp(f, (0, 1), theta0, args=(False,), method="LSODA", rtol=1e-9, atol=1e-11)
    assert proj_f(free.y[:, -1], c, theta_max, eps) > 100  # without projection it leaves at once


@pytest.mark.parametrize("proj_range", PROJ_RANGE)
def test_projection_on_a_block_of_a_packed_vector(proj_range):
    rng = np.random.default_rng(2)
    theta, y, c = rng.normal(size=9) * 3, rng.normal(size=9) * 3, np.zeros(9)
    out = np.full(9, np.nan)
    proj_range(theta, y, c, 2, 6, 1.0, 0.1, out)
    np.testing.assert_allclose(out[2:6], proj_oracle(theta[2:6], y[2:6], c[2:6], 1.0, 0.1), rtol=1e-12)
    assert np.isnan(out[:2]).all() and np.isnan(out[6:]).all()


def test_bad_bounds_are_refused():
    with pytest.raises(ValidationError, match="theta_max must be a finite number > 0"):
        check_projection_bounds(0.0, 0.1)
    with pytest.raises(ValidationError, match=r"eps must be in \(0, 1\]"):
        check_projection_bounds(1.0, 0.0)
    check_projection_bounds(1.0, 1.0)
