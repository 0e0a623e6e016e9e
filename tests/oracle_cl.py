"""An independent oracle of the package's concurrent-learning MRAC loop, for the wing rock.

Written from the law as the package documents it (``docs/laws.md``, the docstrings of
``adaptive_ies.control.concurrent`` and ``adaptive_ies.simulation.laws``), with numpy, scipy's
LSODA and numpy's polyfit/SVD only; it imports nothing from ``adaptive_ies``. It is the package's
form of Chowdhary & Johnson's case (``examples/wing_rock.toml``: a closed-loop reference model
whose error dynamics are their PD loop, the model error from smoothed samples), so that the two
loops' trajectories can be compared sample by sample:

* plant ``dx/dt = A_r x + B_r u + B_r W*^T Phi(x)`` (the nominal model plus the matched
  nonlinearity), ``u = Theta xi``, ``xi = [r; Phi(x); x; 1]``;
* closed-loop reference model ``dx_r/dt = A_m x_r + B_m r - L (x - x_r)``, ``r`` linear between the
  samples of the command;
* adaptation of the basis block only: ``dTheta_phi/dt = -Gamma B_r^T P_l e Phi^T - Gamma_c sum_j
  (Theta_phi xi_j - y_j) xi_j^T``, ``e = x - x_r``, ``(A_m + L)^T P_l + P_l (A_m + L) = -Q``;
* ``s`` integrates the nominal model, ``ds/dt = A_r x + B_r u`` (from 0);
* at every sample ``t_k``: ``(t_k, x - s, xi)`` enters a window of the last ``w`` samples; once it is
  full, the slope at its centre of the least-squares polynomial of order ``polyorder`` through
  ``x - s`` (the model error) gives the centre sample's target ``y = B_r^+ ((A_m - A_r) x + B_m r -
  d(x - s)/dt)`` less the fixed columns' part ``Theta_fixed xi_fixed``; ``(Phi(x_c), y)`` is offered to
  the history stack (new enough when ``||xi - xi_last||^2 / ||xi|| >= eps`` or when it raises the
  stack's rank, the eigenvalues of ``Z^T Z`` above ``rank_rtol`` times the largest; appended while
  there is room, else swapped for the row whose replacement gives the largest minimum singular
  value, and only if that beats the current one). Between samples the stack is fixed.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_lyapunov

W_STAR = np.array([0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214])  # Chowdhary & Johnson's weights


def wing_basis(x):
    """Phi(x) = [1, phi, p, |phi| p, |p| p, phi^3] (the scenario's basis)."""
    phi, p = x
    return np.array([1.0, phi, p, abs(phi) * p, abs(p) * p, phi ** 3])


def pulse_samples(t):
    """The scenario's command ``0.5 (sign(t - 15) - sign(t - 17)) - 0.5 (sign(t - 25) - sign(t - 27))``."""
    return 0.5 * (np.sign(t - 15) - np.sign(t - 17)) - 0.5 * (np.sign(t - 25) - np.sign(t - 27))


class _Stack:
    """The history stack, written from its documented policy with numpy's SVD and eigvalsh."""

    def __init__(self, size, eps, rank_rtol):
        self.size, self.eps, self.rank_rtol = size, eps, rank_rtol
        self.Z, self.Y, self.last = [], [], None

    def rank(self, Z):
        if len(Z) == 0:
            return 0
        ev = np.linalg.eigvalsh(np.asarray(Z).T @ np.asarray(Z))
        return int(np.sum(ev > self.rank_rtol * ev.max())) if ev.max() > 0 else 0

    @staticmethod
    def min_sv(Z):
        Z = np.asarray(Z)
        return 0.0 if Z.shape[0] < Z.shape[1] else float(np.linalg.svd(Z, compute_uv=False)[-1])

    def offer(self, xi, y):
        nxi = np.linalg.norm(xi)
        if nxi == 0.0:
            return False
        new = self.last is None or np.sum((xi - self.last) ** 2) / nxi >= self.eps
        if not new:  # the rank test, whatever the stack's size
            new = self.rank(self.Z + [xi]) > self.rank(self.Z)
        if not new:
            return False
        if len(self.Z) < self.size:
            self.Z.append(xi.copy())
            self.Y.append(y.copy())
        else:
            trials = []
            for j in range(self.size):
                Zj = list(self.Z)
                Zj[j] = xi
                trials.append(self.min_sv(Zj))
            j = int(np.argmax(trials))
            if not trials[j] > self.min_sv(self.Z):
                return False
            self.Z[j], self.Y[j] = xi.copy(), y.copy()
        self.last = xi.copy()
        return True


def wing_rock_package_form(*, concurrent=True, t_end=40.0, dt=0.01, x0=(1.2, 1.0), gamma=1.0, q_lyap=1.0,
                           stack_size=30, eps=0.05, gamma_c=1.0, window=11, polyorder=2, rank_rtol=1e-8,
                           rtol=1e-11, atol=1e-13):
    """The wing rock of ``examples/wing_rock.toml`` in the package's form; returns its samples.

    Returns a dict with ``t``, ``x``, ``x_r`` (N, 2), ``theta`` (N, 1, 10) over the regressor
    ``[r, Phi (6), x (2), 1]``, ``count``, ``rank``, ``min_sv`` of the stack after each sample's
    update, and the stack's final ``Z``, ``Y``.
    """
    A_r = np.array([[0.0, 1.0], [0.0, 0.0]])
    B_r = np.array([[0.0], [1.0]])
    A_m = np.array([[0.0, 1.0], [-1.0, -1.0]])  # omega_n = 1, zeta = 0.5
    B_m = np.array([[0.0], [1.0]])
    L = np.array([[0.0, 0.0], [-0.5, -0.3]])  # A_m + L: Chowdhary's PD error dynamics Kp = 1.5, Kd = 1.3
    P_l = solve_continuous_lyapunov((A_m + L).T, -q_lyap * np.eye(2))
    G = gamma * B_r.T @ P_l  # (1, 2)
    Bp = np.linalg.pinv(B_r)
    # the fixed blocks from the matching conditions: B_r Theta_r = B_m, A_r + B_r Theta_x = A_m
    theta_r, theta_x = Bp @ B_m, Bp @ (A_m - A_r)
    theta0 = np.hstack([theta_r, np.zeros((1, 6)), theta_x, np.zeros((1, 1))])
    adapted = np.arange(1, 7)
    fixed = np.setdiff1d(np.arange(10), adapted)

    t = np.arange(0.0, t_end + 0.5 * dt, dt)
    r_k = pulse_samples(t)
    stack = _Stack(stack_size, eps, rank_rtol)

    def r_at(tt, k):
        return r_k[k] + (tt - t[k]) / (t[k + 1] - t[k]) * (r_k[k + 1] - r_k[k])

    def xi_of(x, r):
        return np.concatenate([[r], wing_basis(x), x, [1.0]])

    def rhs(tt, y, k, Gm, H):
        x, xr, th, _s = y[:2], y[2:4], y[4:14].reshape(1, 10), y[14:16]
        r = r_at(tt, k)
        xi = xi_of(x, r)
        u = th @ xi
        dx = A_r @ x + B_r @ u + B_r[:, 0] * (W_STAR @ xi[adapted])
        dxr = A_m @ xr + B_m[:, 0] * r - L @ (x - xr)
        dth = np.zeros((1, 10))
        dth[:, adapted] = -np.outer(G @ (x - xr), xi[adapted])
        if concurrent and Gm is not None:
            dth[:, adapted] -= gamma_c * (th[:, adapted] @ Gm - H)
        ds = A_r @ x + B_r @ u
        return np.concatenate([dx, dxr, dth.ravel(), ds])

    y = np.concatenate([x0, x0, theta0.ravel(), np.zeros(2)])
    ring = []
    half = (window - 1) // 2
    Ys, counts, ranks, svs = [], [], [], []
    Gm = H = None
    for k in range(t.size):
        x, th, s = y[:2], y[4:14].reshape(1, 10), y[14:16]
        r = r_k[k]
        if concurrent:
            ring.append((t[k], x - s, xi_of(x, r)))
            ring = ring[-window:]
            if len(ring) == window:
                tw = np.array([p[0] for p in ring])
                tc, xi_c = ring[half][0], ring[half][2]
                slope = np.array([np.polyfit(tw - tc, [p[1][i] for p in ring], polyorder)[-2] for i in range(2)])
                x_c, r_c = xi_c[7:9], xi_c[:1]
                target = Bp @ ((A_m - A_r) @ x_c + B_m @ r_c - slope) - th[:, fixed] @ xi_c[fixed]
                if stack.offer(xi_c[adapted], target):
                    Z, Yv = np.array(stack.Z), np.array(stack.Y)
                    Gm, H = Z.T @ Z, Yv.T @ Z
        Ys.append(y.copy())
        counts.append(len(stack.Z))
        ranks.append(stack.rank(stack.Z))
        svs.append(stack.min_sv(stack.Z) if stack.Z else 0.0)
        if k + 1 < t.size:
            sol = solve_ivp(rhs, (t[k], t[k + 1]), y, method="LSODA", args=(k, Gm, H), rtol=rtol, atol=atol)
            assert sol.success, sol.message
            y = sol.y[:, -1]
    Yarr = np.array(Ys)
    return {"t": t, "x": Yarr[:, :2], "x_r": Yarr[:, 2:4], "theta": Yarr[:, 4:14].reshape(-1, 1, 10),
            "count": np.array(counts), "rank": np.array(ranks), "min_sv": np.array(svs),
            "Z": np.array(stack.Z), "Y": np.array(stack.Y), "P_l": P_l}
