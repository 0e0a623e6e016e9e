"""Independent oracles of the two added adaptive laws, written from the papers with scipy's LSODA.

They share no code with ``adaptive_ies.control.concurrent`` or ``adaptive_ies.control.l1``: the
stack uses numpy's SVD, the filters and projections are written out again from the texts.

- :func:`wing_rock_cl`: concurrent-learning MRAC on the wing-rock roll dynamics of Chowdhary &
  Johnson (CDC 2010, "Concurrent learning for convergence in adaptive control without persistency
  of excitation"; ACC 2011, "A singular value maximizing data recording algorithm for concurrent
  learning"). The model error at a recorded point is computed from the *true* state derivative
  (so the oracle has no smoothing error).
- :func:`l1_book_example`: the L1 adaptive controller of Hovakimyan & Cao, *L1 Adaptive Control
  Theory* (SIAM 2010), Section 2.1.5 (state feedback, constant unknown parameters).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from numba import njit
from scipy.integrate import solve_ivp

# ------------------------------------------------------------------------------------------------
# Wing rock with concurrent learning
# ------------------------------------------------------------------------------------------------

W_STAR = np.array([0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214])


def wing_rock_basis(x):
    """Phi(x) = [1, phi, p, |phi| p, |p| p, phi^3]."""
    phi, p = x
    return np.array([1.0, phi, p, abs(phi) * p, abs(p) * p, phi ** 3])


def pulse_command(t):
    """+1 on [15, 17] s, -1 on [25, 27] s, 0 elsewhere."""
    if 15.0 <= t <= 17.0:
        return 1.0
    if 25.0 <= t <= 27.0:
        return -1.0
    return 0.0


def _min_sv(Z):
    return 0.0 if Z.shape[0] < Z.shape[1] else float(np.linalg.svd(Z, compute_uv=False)[-1])


def wing_rock_cl(*, concurrent=True, t_end=40.0, dt_record=0.01, stack_size=30, eps=0.05, gamma_w=1.0,
                 gamma_c=1.0, kp=1.5, kd=1.3, wn=1.0, zeta=0.5, x0=(1.2, 1.0), xrm0=None,
                 rtol=1e-9, atol=1e-11):
    """Simulate Chowdhary & Johnson's wing-rock case; return a dict of samples and the stack.

    Plant ``dphi/dt = p``, ``dp/dt = delta + Delta(x)``, ``Delta = W*^T Phi(x)``; approximate
    inversion ``delta = nu``; pseudo-control ``nu = nu_rm + nu_pd - nu_ad`` with
    ``nu_rm = d^2 phi_rm/dt^2``, ``nu_pd = [Kp, Kd] e``, ``e = x_rm - x``, ``nu_ad = W^T Phi(x)``;
    ``dW/dt = -Gamma_W Phi e^T P B - Gamma_c sum_j Phi_j (W^T Phi_j - Delta_j)``, ``P`` from
    ``A^T P + P A = -I``, ``A = [[0, 1], [-Kp, -Kd]]``, ``B = [0, 1]``. Data are offered to the
    stack every ``dt_record`` seconds (between offers LSODA integrates with the stack fixed).
    """
    A = np.array([[0.0, 1.0], [-kp, -kd]])
    Bv = np.array([0.0, 1.0])
    P = sla.solve_continuous_lyapunov(A.T, -np.eye(2))
    PB = P @ Bv
    x0 = np.asarray(x0, float)
    xrm0 = x0 if xrm0 is None else np.asarray(xrm0, float)
    Z = np.zeros((0, 6))
    D = np.zeros(0)
    last = None

    def controls(t, y):
        x, xrm, W = y[:2], y[2:4], y[4:]
        r = pulse_command(t)
        acc_rm = wn ** 2 * (r - xrm[0]) - 2 * zeta * wn * xrm[1]
        e = xrm - x
        ph = wing_rock_basis(x)
        nu = acc_rm + kp * e[0] + kd * e[1] - W @ ph
        return x, xrm, W, r, acc_rm, e, ph, nu

    def rhs(t, y, Z, D):
        x, xrm, W, _r, acc_rm, e, ph, nu = controls(t, y)
        dx = np.array([x[1], nu + W_STAR @ ph])
        dxrm = np.array([xrm[1], acc_rm])
        dW = -gamma_w * ph * (e @ PB)
        if concurrent and len(D):
            dW -= gamma_c * Z.T @ (Z @ W - D)
        return np.concatenate([dx, dxrm, dW])

    y = np.concatenate([x0, xrm0, np.zeros(6)])
    grid = np.arange(0.0, t_end + 0.5 * dt_record, dt_record)
    out_t, out_y, sv, rank = [0.0], [y.copy()], [0.0], [0]
    for k in range(len(grid) - 1):
        if concurrent:
            # offer the current point (true Delta from the true derivative: dp/dt - delta)
            *_, ph, nu = controls(grid[k], y)
            delta_true = rhs(grid[k], y, Z, D)[1] - nu
            nph = np.linalg.norm(ph)
            rank_gain = np.linalg.matrix_rank(np.vstack([Z, ph]), tol=1e-8 * max(1.0, nph)) > (
                np.linalg.matrix_rank(Z, tol=1e-8 * max(1.0, nph)) if len(Z) else 0)
            if last is None or np.sum((ph - last) ** 2) / nph >= eps or (len(Z) < 6 and rank_gain):
                if len(Z) < stack_size:
                    Z = np.vstack([Z, ph])
                    D = np.append(D, delta_true)
                    last = ph
                else:
                    old = _min_sv(Z)
                    trials = []
                    for j in range(stack_size):
                        Zj = Z.copy()
                        Zj[j] = ph
                        trials.append(_min_sv(Zj))
                    j = int(np.argmax(trials))
                    if trials[j] > old:
                        Z[j] = ph
                        D[j] = delta_true
                        last = ph
        sol = solve_ivp(rhs, (grid[k], grid[k + 1]), y, method="LSODA", args=(Z, D), rtol=rtol, atol=atol)
        assert sol.success, sol.message
        y = sol.y[:, -1]
        out_t.append(grid[k + 1])
        out_y.append(y.copy())
        sv.append(_min_sv(Z))
        rank.append(int(np.linalg.matrix_rank(Z)) if len(Z) else 0)
    Y = np.array(out_y)
    return {"t": np.array(out_t), "x": Y[:, :2], "x_rm": Y[:, 2:4], "W": Y[:, 4:], "Z": Z, "Delta": D,
            "min_sv": np.array(sv), "rank": np.array(rank)}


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
