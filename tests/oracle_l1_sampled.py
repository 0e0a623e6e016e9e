"""An independent implementation of the sampled piecewise-constant L1 law through saturating actuators.

Written from the documented law (Hovakimyan & Cao, Sec. 3.3; ``docs/laws.md``; the online controller's
docstring) with plain numpy and scipy's matrix exponential, sharing no code with the package. At
each sample ``t_k`` (period ``T``):

* the predictor error gives ``sigmahat_full = -Phi(T)^-1 e^{A_m T} (xhat_k - x_k)``,
  ``Phi(T) = A_m^-1 (e^{A_m T} - I)``, and ``sigmahat = B_m^+ sigmahat_full`` (at the first sample
  ``xhat = x``);
* the command ``u_cmd = B_r^+ B_m r_k + B_r^+ (A_m - A_r) x_k + chi_k`` (``chi`` the filter's state);
* the actuators: the first command clipped to ``[lower, upper]``, later ones moved from the last
  applied input by at most ``rate T`` and clipped; ``du_k = u_k - u_cmd_k``;
* over ``[t_k, t_k+1]``, with ``r`` linear between ``r_k`` and ``r_k+1``:
  ``dchi/dt = omega (-sigmahat - chi)`` and
  ``dxhat/dt = A_m xhat + B_m r + B_m (chi + a du_k) + sigmahat_full`` (``a = 1`` for the predictor on
  the applied input, 0 on the command), a linear system advanced exactly with the matrix exponential
  of the system augmented by the states ``1`` and ``s`` (time into the interval);
* the plant ``dx/dt = A x + B u_k + D`` advanced exactly with the input held.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def l1_sampled_oracle(A, B, D, A_r, B_r, A_m, omega, t, r, x0, lower, upper, rate, *, applied):
    """States, commands, applied inputs, predictor states and filter states at the samples ``t``.

    ``r`` (N, m) is the command of the reference model (``B_m = B_r``, ``d_m = 0``), ``omega`` (m,)
    the filter's bandwidths [rad/s]; ``applied`` selects the predictor's input (module docstring).
    """
    A, B, D, A_r, B_r, A_m = (np.asarray(v, float) for v in (A, B, D, A_r, B_r, A_m))
    n, m = B.shape
    T = float(t[1] - t[0])
    eAT = expm(A_m * T)
    Phi = np.linalg.solve(A_m, eAT - np.eye(n))
    gain = -np.linalg.solve(Phi, eAT)
    Bp = np.linalg.pinv(B_r)
    Th_r, Th_x = Bp @ B_r, Bp @ (A_m - A_r)
    W = np.diag(np.asarray(omega, float) * np.ones(m))
    # the plant with the input held: [x; u; 1]
    Mp = np.zeros((n + m + 1, n + m + 1))
    Mp[:n, :n], Mp[:n, n:n + m], Mp[:n, -1] = A, B, D
    Ep = expm(Mp * T)
    x = np.array(x0, float)
    xhat, chi = x.copy(), np.zeros(m)
    u_prev = None
    X, UC, U, XH, CH = [], [], [], [], []
    for k in range(len(t)):
        sf = gain @ (xhat - x)
        sg = Bp @ sf
        u_cmd = Th_r @ r[k] + Th_x @ x + chi
        if u_prev is None:
            u = np.clip(u_cmd, lower, upper)
        else:
            u = np.clip(u_prev + np.clip(u_cmd - u_prev, -rate * T, rate * T), lower, upper)
        X.append(x.copy()); UC.append(u_cmd); U.append(u.copy()); XH.append(xhat.copy()); CH.append(chi.copy())
        u_prev = u
        if k + 1 == len(t):
            break
        du = (u - u_cmd) if applied else np.zeros(m)
        slope = (r[k + 1] - r[k]) / T
        # y = [xhat (n); chi (m); 1; s]: dxhat = A_m xhat + B_r chi + (B_r (r_k + a du) + sf) + B_r slope s,
        # dchi = -W chi - W sg, d1 = 0, ds = 1
        size = n + m + 2
        M = np.zeros((size, size))
        M[:n, :n], M[:n, n:n + m] = A_m, B_r
        M[:n, n + m] = B_r @ (r[k] + du) + sf
        M[:n, n + m + 1] = B_r @ slope
        M[n:n + m, n:n + m] = -W
        M[n:n + m, n + m] = -W @ sg
        M[n + m + 1, n + m] = 1.0
        y = expm(M * T) @ np.concatenate([xhat, chi, [1.0, 0.0]])
        xhat, chi = y[:n], y[n:n + m]
        x = (Ep @ np.concatenate([x, u, [1.0]]))[:n]
    return {k: np.array(v) for k, v in (("x", X), ("u_cmd", UC), ("u", U), ("xhat", XH), ("chi", CH))}
