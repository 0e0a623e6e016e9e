"""An independent oracle of the L1 law (concurrent learning: tests/oracle_cl.py), written from the papers with scipy's LSODA.

It shares no code with ``adaptive_ies.control.l1``: the filters and projections are written out
again from the text.

- :func:`l1_book_example`: the L1 adaptive controller of Hovakimyan & Cao, *L1 Adaptive Control
  Theory* (SIAM 2010), Section 2.1.5 (state feedback, constant unknown parameters).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from numba import njit
from scipy.integrate import solve_ivp

# ------------------------------------------------------------------------------------------------
# L1 adaptive control, Hovakimyan & Cao (2010), Section 2.1.5
# ------------------------------------------------------------------------------------------------

L1_AM = np.array([[0.0, 1.0], [-1.0, -1.4]])
L1_B = np.array([0.0, 1.0])
L1_C = np.array([1.0, 0.0])
L1_THETA = np.array([4.0, -4.6])


@njit(cache=True)
def _proj_oracle(theta, y, theta_max, eps):
    """Projection operator (Hovakimyan & Cao, Appendix B; Pomet & Praly) on the ball of theta_max."""
    f = ((eps + 1.0) * theta @ theta - theta_max ** 2) / (eps * theta_max ** 2)
    grad = 2.0 * (eps + 1.0) * theta / (eps * theta_max ** 2)
    if f > 0 and y @ grad > 0:
        return y - grad * (grad @ y) / (grad @ grad) * f
    return y


@njit(cache=True)
def _l1_book_rhs(y, sig, proj, Am, b, P, theta, kg, r, fc, gamma, omega, theta_max, eps):
    """The book example's closed loop and its reference system (compiled: LSODA calls it ~10^5 times)."""
    x, xh, th, chi, xr, chir = y[:2].copy(), y[2:4].copy(), y[4:6].copy(), y[6], y[7:9].copy(), y[9]
    u = chi + (1.0 - fc) * kg * r
    out = np.empty(10)
    out[:2] = Am @ x + b * (u + theta @ x)
    if proj:
        out[2:4] = Am @ xh + b * (u + th @ x)
        out[4:6] = gamma * _proj_oracle(th, -((xh - x) @ P @ b) * x, theta_max, eps)
        out[6] = omega * (fc * kg * r - th @ x - chi)
    else:
        out[2:4] = Am @ xh + b * u + sig
        out[4:6] = 0.0
        out[6] = omega * (fc * kg * r - b @ sig - chi)
    out[7:9] = Am @ xr + b * (chir + (1.0 - fc) * kg * r + theta @ xr)
    out[9] = omega * (fc * kg * r - theta @ xr - chir)
    return out


def l1_book_example(r, *, gamma=1e4, omega=160.0, theta=L1_THETA, theta_max=10.0, eps=0.1, t_end=10.0,
                    law="projection", Ts=1e-3, n_out=1001, rtol=1e-8, atol=1e-10, filter_command=True):
    """The book's state-feedback example: ``dx/dt = A_m x + b (u + theta^T x)``, ``y = c^T x``.

    Predictor ``dxhat/dt = A_m xhat + b (u + thetahat^T x)``; projection law
    ``dthetahat/dt = Gamma Proj(thetahat, -xtilde^T P b x)`` (``P``: ``A_m^T P + P A_m = -I``,
    ``xtilde = xhat - x``); control ``u = C(s) (k_g r - thetahat^T x)``, ``C(s) = omega/(s + omega)``,
    ``k_g = -1 / (c^T A_m^-1 b)``. With ``law="piecewise"`` the predictor is
    ``dxhat/dt = A_m xhat + b u + sigmahat`` with ``sigmahat`` held over ``[i Ts, (i+1) Ts)`` and
    set to ``-Phi(Ts)^-1 e^{A_m Ts} xtilde(i Ts)``; the control filters ``k_g r - b^T sigmahat``
    (b^+ = b^T here). Also integrates the closed-loop reference system (``thetahat = theta``
    known, ``u_ref = C(s)(k_g r - theta^T x_ref)``).
    With ``filter_command=False`` the command ``k_g r`` bypasses the filter (an L1 augmentation of a
    nominal controller ``u_nom = k_g r``): ``u = k_g r + C(s)(-thetahat^T x)``.
    Returns dict with t, x, xhat, thetahat, u, x_ref.
    """
    Am, b, c = L1_AM, L1_B, L1_C
    P = sla.solve_continuous_lyapunov(Am.T, -np.eye(2))
    kg = -1.0 / (c @ np.linalg.solve(Am, b))
    # Phi(Ts) = int_0^Ts e^{A tau} d tau from one exponential of the augmented matrix
    aug = sla.expm(np.block([[Am, np.eye(2)], [np.zeros((2, 4))]]) * Ts)
    eAT, Phi = aug[:2, :2], aug[:2, 2:]
    pwc = -np.linalg.solve(Phi, eAT)

    fc = 1.0 if filter_command else 0.0  # the command's share through the filter

    proj = law == "projection"
    consts = (proj, Am, b, P, np.asarray(theta, dtype=float), kg, float(r), fc, float(gamma), float(omega),
              float(theta_max), float(eps))

    no_sig = np.zeros(2)  # the projection law has no sigmahat

    def rhs(t, y, sig):
        return _l1_book_rhs(y, no_sig if sig is None else sig, *consts)

    y0 = np.zeros(10)
    t_out = np.linspace(0.0, t_end, n_out)
    if law == "projection":
        sol = solve_ivp(rhs, (0.0, t_end), y0, method="LSODA", t_eval=t_out, args=(None,), rtol=rtol, atol=atol)
        assert sol.success, sol.message
        Y = sol.y.T
    else:
        steps = round(t_end / Ts)
        ys, y = [y0], y0
        for i in range(steps):
            sig = pwc @ (y[2:4] - y[:2])
            sol = solve_ivp(rhs, (i * Ts, (i + 1) * Ts), y, method="LSODA", args=(sig,), rtol=rtol, atol=atol)
            assert sol.success, sol.message
            y = sol.y[:, -1]
            ys.append(y)
        grid = np.arange(steps + 1) * Ts
        Y = np.array([np.interp(t_out, grid, col) for col in np.array(ys).T]).T
    return {"t": t_out, "x": Y[:, :2], "xhat": Y[:, 2:4], "thetahat": Y[:, 4:6], "u": Y[:, 6] + (1.0 - fc) * kg * r,
            "x_ref": Y[:, 7:9], "P": P, "kg": kg, "pwc_gain": pwc}
