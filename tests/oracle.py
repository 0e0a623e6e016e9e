"""An independent, straightforward implementation of the closed-loop equations (spec section 4).

Written from the spec with plain numpy and scipy's LSODA, sharing no code with the package's
simulator, so tests can compare the two. The right-hand side is compiled by numba (its own code,
not the package's kernels): LSODA at rtol 1e-10 calls it ~270,000 times on the real experiment,
which took ~30 s per run in CPython.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp
from scipy.linalg import expm, solve_continuous_are, solve_continuous_lyapunov


@njit(cache=True)
def _parts(tt, y, t, table, n, m, q, K_r, explicit_d, cosine):
    """``x``, ``x_m``, ``Theta``, ``r``, ``phi(x)``, ``xi`` and ``u = Theta xi`` at ``tt`` from
    ``y = [x; x_m; vec(Theta)]``; the references linear between the samples (clamped at the ends),
    the basis sin(x), or cos(x) when ``cosine``."""
    k = min(max(np.searchsorted(t, tt, side="right") - 1, 0), t.size - 2)
    w = min(max((tt - t[k]) / (t[k + 1] - t[k]), 0.0), 1.0)
    row = (1 - w) * table[k] + w * table[k + 1]
    xr, ur = row[:n].copy(), row[n:].copy()
    x, xm = y[:n].copy(), y[n:2 * n].copy()
    th = y[2 * n:].copy().reshape(m, q)
    r = K_r @ xr + ur
    phi = np.cos(x) if cosine else np.sin(x)
    xi = np.empty(q)
    xi[:m] = r
    xi[m:m + n] = phi
    xi[m + n:m + 2 * n] = x
    if explicit_d:
        xi[q - 1] = 1.0
    return x, xm, th, r, phi, xi, th @ xi


@njit(cache=True)
def _closed_loop_rhs(tt, y, t, table, n, m, q, A, B, D, Br, theta_lr, A_m, B_m, d_m, K_r, gamma, P_l, sigma,
                     explicit_d, cosine):
    """dy/dt of y = [x; x_m; vec(Theta)] (spec 4.1-4.4)."""
    x, xm, th, r, phi, xi, u = _parts(tt, y, t, table, n, m, q, K_r, explicit_d, cosine)
    out = np.empty(y.size)
    out[:n] = A @ x + B @ u + D + Br @ (theta_lr @ phi)
    out[n:2 * n] = A_m @ xm + B_m @ r + d_m
    if gamma != 0.0:
        dth = -gamma * np.outer(Br.T @ P_l @ (x - xm), xi) - sigma * th
        out[2 * n:] = dth.ravel()
    else:
        out[2 * n:] = 0.0
    return out


def oracle_run(A, B, D, Ar, Br, Dr, K, t, x_ref, u_ref, *, theta_lr=None, gamma=0.0, P_l=None,
               sigma=0.0, theta0=None, explicit_d=False, basis=np.sin, rtol=1e-10, atol=1e-12,
               A_m=None, B_m=None, d_m=None, K_r=None):
    """Simulate LQR (gamma=0) or LQR+MRAC with LSODA; returns t, x, x_r, u at the samples.

    ``basis`` is ``np.sin`` (the GHX's) or ``np.cos``.
    """
    if basis is not np.sin and basis is not np.cos:
        raise ValueError("oracle_run: basis must be np.sin or np.cos")
    n, m = B.shape
    theta_lr = np.zeros((m, n)) if theta_lr is None else np.asarray(theta_lr)
    A_m = A_m if A_m is not None else Ar - Br @ K
    B_m = B_m if B_m is not None else Br
    d_m = d_m if d_m is not None else Dr
    K_r = K_r if K_r is not None else K
    p = n
    q = m + p + n + (1 if explicit_d else 0)
    if theta0 is None:
        theta0 = np.hstack([np.eye(m), np.zeros((m, p)), -K] + ([np.zeros((m, 1))] if explicit_d else []))

    def c(v):
        return np.ascontiguousarray(v, dtype=float)

    signals = (c(t), c(np.hstack([x_ref, u_ref])), n, m, q)
    kinds = (bool(explicit_d), basis is np.cos)
    part_args = signals + (c(K_r),) + kinds
    rhs_args = signals + tuple(c(v) for v in (A, B, D, Br, theta_lr, A_m, B_m, d_m, K_r)) + (
        float(gamma), c(np.zeros((n, n)) if P_l is None else P_l), float(sigma)) + kinds

    def f(tt, y):
        return _closed_loop_rhs(tt, y, *rhs_args)

    y0 = np.concatenate([x_ref[0], x_ref[0], np.asarray(theta0).ravel()])
    sol = solve_ivp(f, (t[0], t[-1]), y0, method="LSODA", t_eval=t, rtol=rtol, atol=atol)
    assert sol.success, sol.message
    xs, xms, us = [], [], []
    for tt, y in zip(sol.t, np.ascontiguousarray(sol.y.T)):
        x, xm, _, _, _, _, u = _parts(tt, y, *part_args)
        xs.append(x)
        xms.append(xm)
        us.append(u)
    return sol.t, np.array(xs), np.array(xms), np.array(us), sol.y[2 * n:].T.reshape(-1, m, q)


# the GHX SINDyC model of spec section 2, written out rather than read from the package
GHX_A = np.array([[-1.27006037e-03, 0.0], [-1.67511974e00, -4.89615042e-03]])
GHX_B = np.array([[-0.00083076, 0.00462962], [0.51405729, 0.57604899]])
GHX_D = np.array([-0.0022987, 0.68611759])


def ghx_perturbed(mu):
    """The paper's perturbed plant (spec section 4): ``A[1,0] / mu``, ``B[1,:] / mu``, ``D[1] * mu``."""
    Ap, Bp, Dp = GHX_A.copy(), GHX_B.copy(), GHX_D.copy()
    Ap[1, 0] /= mu
    Bp[1, :] /= mu
    Dp[1] *= mu
    return Ap, Bp, Dp


def lqr_gain(A, B, q=10.0, r=1000.0):
    """``K = R^-1 B^T P`` with ``P`` from scipy's Riccati solver, ``Q = q I``, ``R = r I`` (spec 4.1)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    P = solve_continuous_are(A, B, q * np.eye(n), r * np.eye(m))
    return np.linalg.solve(r * np.eye(m), B.T @ P)


def lyapunov(A, q):
    """``P`` of ``A^T P + P A = -q I`` by scipy's Lyapunov solver."""
    A = np.asarray(A, float)
    return solve_continuous_lyapunov(A.T, -q * np.eye(A.shape[0]))


def paper_initial(Br, B, Dr, D, K, theta_lr, *, explicit_d, lam0=0.8, fraction=0.75):
    """Theta(0) by the paper's Table 2 over ``[r, phi, x (, bias)]``: ``Lambda_0 = 0.8 Lambda``
    (``Lambda = B_r^+ B``, ``B = B_r Lambda``), ``Theta_r = Lambda_0^-1``, ``Theta_phi = -Lambda_0^-1
    (0.75 theta_lr)``, ``Theta_x = -K``, ``theta_1 = -Lambda_0^-1 (0.75 B_r^+ (D - D_r))`` (the
    reference's ``d_m = D_r``)."""
    Br, B = np.asarray(Br, float), np.asarray(B, float)
    Bp = np.linalg.pinv(Br)
    inv0 = np.linalg.inv(lam0 * Bp @ B)
    blocks = [inv0, -inv0 @ (fraction * np.asarray(theta_lr, float)), -np.asarray(K, float)]
    if explicit_d:
        blocks.append(-inv0 @ (fraction * Bp @ (np.asarray(D, float) - np.asarray(Dr, float)))[:, None])
    return np.hstack(blocks)


def oracle_metrics(t, x, target, u):
    """MAE per state, ITAE per state and CE (L1), written out plainly."""
    e = np.abs(x - target)
    mae = e.mean(axis=0)
    itae = np.array([np.trapezoid(t * e[:, j], t) for j in range(e.shape[1])])
    ce = np.trapezoid(np.abs(u).sum(axis=1), t)
    return mae, itae, ce


def random_matched_case(rng, n=3, m=2, lam=None):
    """A random stable nominal model and a plant with matched A, B and D errors, plus test signals.

    Returns (A, B, D, Ar, Br, Dr, theta_nl); ``lam`` is Lambda (B = Br Lambda),
    a random symmetric matrix near 0.8 I if omitted. Signals are for n = 3, m = 2.
    """
    Ar = rng.normal(size=(n, n)) - 2.5 * np.eye(n)
    Br = rng.normal(size=(n, m))
    Dr = rng.normal(size=n) * 0.1
    if lam is None:
        L = rng.normal(size=(m, m)) * 0.1
        lam = np.eye(m) * 0.8 + 0.5 * (L + L.T)
    A = Ar + Br @ rng.normal(size=(m, n)) * 0.3
    B = Br @ lam
    D = Dr + Br @ rng.normal(size=m) * 0.2
    theta_nl = rng.normal(size=(m, n)) * 0.5
    return A, B, D, Ar, Br, Dr, theta_nl


def smooth_signals(t):
    """x_ref (3 states) and u_ref (2 inputs): a few sinusoids."""
    x_ref = np.column_stack([np.sin(0.3 * t), np.cos(0.2 * t), 0.5 * np.sin(0.7 * t + 1)])
    u_ref = np.column_stack([0.2 * np.cos(0.5 * t), 0.1 * np.sin(0.9 * t)])
    return x_ref, u_ref


def zoh_lqr_through_actuators(A, B, D, K, t, x_ref, u_ref, lower, upper, rate, noise=None):
    """A sampled LQR loop ``u_cmd = -K (x + noise_k - x_ref,k) + u_ref,k`` through hand-written
    actuators (the first command clipped, later ones rate-limited over the sample then clipped),
    the plant ``dx/dt = A x + B u + D`` advanced exactly over each sample by scipy's matrix
    exponential with the input held. Returns the states and applied inputs at the samples."""
    A, B, D = np.asarray(A, float), np.asarray(B, float), np.asarray(D, float)
    n, m = B.shape
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n], M[:n, n:n + m], M[:n, -1] = A, B, D
    noise = np.zeros((len(t), n)) if noise is None else np.asarray(noise, float)
    x, u_prev, xs, us = np.array(x_ref[0], float), None, [], []
    for k, tk in enumerate(t):
        u_cmd = -K @ (x + noise[k] - x_ref[k]) + u_ref[k]
        if u_prev is None:
            u = np.clip(u_cmd, lower, upper)
        else:
            dt = tk - t[k - 1]
            u = np.clip(u_prev + np.clip(u_cmd - u_prev, -rate * dt, rate * dt), lower, upper)
        xs.append(x)
        us.append(u)
        u_prev = u
        if k + 1 < len(t):
            x = (expm(M * (t[k + 1] - tk)) @ np.concatenate([x, u, [1.0]]))[:n]
    return np.array(xs), np.array(us)
