"""The sampled loops' exact step of a linear plant against independent oracles (scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from scipy.signal import cont2discrete

from adaptive_ies.models.linear import LinearModel
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.sampled import PlantStepper
from adaptive_ies.simulation.kernel import ZOH_HEAD, expm_taylor, zoh_coefficients, zoh_size


def _random_plant(rng: np.random.Generator, n: int, m: int, k: int) -> LinearModel:
    A = rng.normal(size=(n, n)) - 2.0 * np.eye(n)
    return LinearModel(A=A, B=rng.normal(size=(n, m)), D=rng.normal(size=n), E=rng.normal(size=(n, k)),
                       state_names=[f"x{i}" for i in range(n)], input_names=[f"u{a}" for a in range(m)])


@pytest.mark.parametrize("scale", [1e-3, 0.3, 2.0, 40.0])
def test_expm_taylor_matches_scipy(scale: float) -> None:
    rng = np.random.default_rng(3)
    M = scale * rng.normal(size=(6, 6)) - scale * np.eye(6)
    want = expm(M)
    assert np.allclose(expm_taylor(M), want, rtol=1e-12, atol=1e-13 * np.abs(want).max())


def test_zoh_coefficients_match_cont2discrete() -> None:
    rng = np.random.default_rng(5)
    n, m, h = 3, 2, 0.7
    A, B, D = rng.normal(size=(n, n)) - np.eye(n), rng.normal(size=(n, m)), rng.normal(size=n)
    E = np.zeros((n, 0))
    Z = np.full(zoh_size(n, m, 0), np.nan)
    zoh_coefficients(A, B, E, D, h, Z)
    # the input held and a constant drift D: D is a held input of its own
    Ad, Bd, *_ = cont2discrete((A, np.column_stack([B, D]), np.eye(n), np.zeros((n, m + 1))), h, method="zoh")
    Phi = Z[ZOH_HEAD:ZOH_HEAD + n * n].reshape(n, n)
    G0B = Z[ZOH_HEAD + n * n:ZOH_HEAD + n * n + n * m].reshape(n, m)
    G0D = Z[ZOH_HEAD + n * n + n * m:]
    assert Z[0] == h
    assert np.allclose(Phi, Ad, rtol=1e-12, atol=1e-14)
    assert np.allclose(G0B, Bd[:, :m], rtol=1e-12, atol=1e-14)
    assert np.allclose(G0D, Bd[:, m], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("k", [0, 2])
def test_plant_stepper_linear_step_matches_a_stiff_solver(k: int) -> None:
    """``w`` a ramp over the interval, ``u`` held: the stepper's state against Radau at tight tolerances."""
    rng = np.random.default_rng(11 + k)
    n, m = 3, 2
    model = _random_plant(rng, n, m, k)
    stepper = PlantStepper([Plant(model, model)])
    x0, u = rng.normal(size=n), rng.normal(size=m)
    w0, w1 = rng.normal(size=k), rng.normal(size=k)
    t0, t1 = 2.0, 3.25

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        w = w0 + (t - t0) / (t1 - t0) * (w1 - w0)
        return model.A @ x + model.B @ u + model.E @ w + model.D

    sol = solve_ivp(rhs, (t0, t1), x0, method="Radau", rtol=1e-13, atol=1e-14)
    got = stepper.advance(t0, t1, x0[None], u[None], w0 if k else None, w1 if k else None)[0]
    assert np.allclose(got, sol.y[:, -1], rtol=1e-10, atol=1e-12)
    # a second interval of another length recomputes the step; the same length again reuses it
    again = stepper.advance(t0, t1, x0[None], u[None], w0 if k else None, w1 if k else None)[0]
    assert np.array_equal(again, got)
    other = stepper.advance(t0, t0 + 0.5, x0[None], u[None], w0 if k else None,
                            (w0 + 0.4 * (w1 - w0)) if k else None)[0]
    sol2 = solve_ivp(rhs, (t0, t0 + 0.5), x0, method="Radau", rtol=1e-13, atol=1e-14)
    assert np.allclose(other, sol2.y[:, -1], rtol=1e-10, atol=1e-12)


def test_nonlinear_plant_still_integrated() -> None:
    """A matched nonlinearity B_r theta sin(x): the stepper's DOPRI5 against LSODA."""
    rng = np.random.default_rng(2)
    n = m = 2
    model = _random_plant(rng, n, m, 0)
    theta = np.eye(m, n)
    plant = Plant(model, model, theta_nl=theta)
    stepper = PlantStepper([plant])
    x0, u = rng.normal(size=n), rng.normal(size=m)
    sol = solve_ivp(lambda t, x: model.A @ x + model.B @ u + model.D + model.B @ theta @ np.sin(x), (0.0, 1.0), x0,
                    method="LSODA", rtol=1e-12, atol=1e-13)
    got = stepper.advance(0.0, 1.0, x0[None], u[None])[0]
    assert np.allclose(got, sol.y[:, -1], rtol=1e-8, atol=1e-10)
