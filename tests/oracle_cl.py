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

``wing_rock_sampled`` is the same case under the sampled-data law of the online controller and
``simulate_sampled`` (docs/online.md, docs/laws.md "Sampled"), called at every sample.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from numba import njit
from scipy.linalg import expm, solve_continuous_lyapunov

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


@njit(cache=True)
def _wing_plant_rk4(x, u, dt, steps):
    """The wing rock's plant ``dphi/dt = p``, ``dp/dt = u + W*^T Phi(x)`` over ``dt`` with ``u`` held:
    classical Runge-Kutta, ``steps`` equal steps (its own compiled code, for the sampled oracle)."""
    w = np.array([0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214])

    def f(y):
        phi, p = y[0], y[1]
        return np.array([p, u + w[0] + w[1] * phi + w[2] * p + w[3] * abs(phi) * p + w[4] * abs(p) * p
                         + w[5] * phi ** 3])

    h = dt / steps
    y = x.copy()
    for _ in range(steps):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return y


def wing_rock_sampled(*, concurrent=True, t_end=40.0, dt=0.01, x0=(1.2, 1.0), gamma=1.0, q_lyap=1.0, stack_size=30, eps=0.05,
                      gamma_c=1.0, window=11, polyorder=2, rank_rtol=1e-8, plant_steps=20):
    """The wing rock of ``examples/wing_rock.toml`` under the sampled-data law (docs/online.md and
    docs/laws.md, "Sampled"), called at every sample ``t_k``; returns its samples as
    :func:`wing_rock_package_form` does.

    At each call after the first, over ``dt = t_k - t_(k-1)``:

    * ``x_r`` by ``dx_r/dt = A_m x_r + B_m r - L (x - x_r)``, ``r`` and ``x`` linear between the
      calls: exactly, by the matrix exponential of the system augmented with the lines' ends and
      slopes (one for the whole run: the step is uniform);
    * ``s`` by the trapezoid of ``A_r x + B_r u`` (``x`` linear, ``u`` held: exact);
    * ``Theta``'s adapted columns by the trapezoid ``- dt/2 (G e_(k-1) xi_(k-1)^T + G e_k xi_k^T)``,
      ``G = Gamma B_r^T P_l``, then the concurrent term's exact flow ``dTheta_a/dt = -Gamma_c (Theta_a
      Gm - H)`` over ``dt`` with the stack as it was: ``[Theta_a, 1] expm(dt [[-Gamma_c Gm, 0],
      [Gamma_c H, 0]])`` (one exponential per state of the stack);

    then the sample is offered to the history stack (the window of the last ``w`` samples of ``x - s``,
    the slope at its centre of the least-squares polynomial of order ``polyorder``, the target and the
    stack's policy of :func:`wing_rock_package_form`), and ``u_k = Theta_k xi_k`` is held while the
    plant is advanced to ``t_(k+1)`` (:func:`_wing_plant_rk4`, ``plant_steps`` steps: an error far
    below the package's DOPRI5 at rtol 1e-10). ``concurrent=False``: the same without the stack.
    """
    A_r = np.array([[0.0, 1.0], [0.0, 0.0]])
    B_r = np.array([[0.0], [1.0]])
    A_m = np.array([[0.0, 1.0], [-1.0, -1.0]])
    B_m = np.array([[0.0], [1.0]])
    L = np.array([[0.0, 0.0], [-0.5, -0.3]])
    P_l = solve_continuous_lyapunov((A_m + L).T, -q_lyap * np.eye(2))
    G = gamma * B_r.T @ P_l
    Bp = np.linalg.pinv(B_r)
    th = np.hstack([Bp @ B_m, np.zeros((1, 6)), Bp @ (A_m - A_r), np.zeros((1, 1))])
    adapted = np.arange(1, 7)
    fixed = np.setdiff1d(np.arange(10), adapted)
    qa, half = adapted.size, (window - 1) // 2
    t = np.arange(0.0, t_end + 0.5 * dt, dt)
    r_k = pulse_samples(t)
    # z = [x_r (2), r0, dr, x0 (2), dx (2)] with r(s) = r0 + s dr, x(s) = x0 + s dx: dz/ds = M z
    M = np.zeros((8, 8))
    M[:2, :2], M[:2, 2:3], M[:2, 4:6] = A_m + L, B_m, -L
    M[2, 3] = 1.0
    M[4:6, 6:8] = np.eye(2)
    flow_r = expm(M * dt)
    # the Savitzky-Golay slope at the window's centre, from numpy's least squares on the uniform grid
    V = np.vander((np.arange(window) - half) * dt, polyorder + 1)
    slope_of = np.linalg.pinv(V)[-2]
    stack = _Stack(stack_size, eps, rank_rtol)
    flow_c = None

    def xi_of(x, r):
        return np.concatenate([[r], wing_basis(x), x, [1.0]])

    x, xr, s = np.array(x0, float), np.array(x0, float), np.zeros(2)
    ring, prev, rows, counts, ranks, svs = [], None, [], [], [], []
    for k, tk in enumerate(t):
        r = r_k[k]
        xi = xi_of(x, r)
        if prev is not None:
            xr = (flow_r @ np.concatenate([prev["xr"], [prev["r"], (r - prev["r"]) / dt], prev["x"],
                                           (x - prev["x"]) / dt]))[:2]
            s = s + dt * (A_r @ (0.5 * (prev["x"] + x)) + B_r[:, 0] * prev["u"])
        e = x - xr
        if prev is not None:
            th[:, adapted] -= 0.5 * dt * (np.outer(G @ prev["e"], prev["xi"][adapted]) + np.outer(G @ e, xi[adapted]))
            if flow_c is not None:
                th[0, adapted] = (np.concatenate([th[0, adapted], [1.0]]) @ flow_c)[:qa]
        ring = (ring + [(x - s, xi)])[-window:]
        if concurrent and len(ring) == window:
            slope = slope_of @ np.array([p[0] for p in ring])
            xi_c = ring[half][1]
            target = Bp @ ((A_m - A_r) @ xi_c[7:9] + B_m @ xi_c[:1] - slope) - th[:, fixed] @ xi_c[fixed]
            if stack.offer(xi_c[adapted], target):
                Z, Yv = np.array(stack.Z), np.array(stack.Y)
                Mc = np.zeros((qa + 1, qa + 1))
                Mc[:qa, :qa], Mc[qa, :qa] = -gamma_c * Z.T @ Z, gamma_c * (Yv.T @ Z)[0]
                flow_c = expm(Mc * dt)
        u = float(th[0] @ xi)
        rows.append(np.concatenate([x, xr, th.ravel()]))
        counts.append(len(stack.Z))
        ranks.append(stack.rank(stack.Z))
        svs.append(stack.min_sv(stack.Z) if stack.Z else 0.0)
        prev = {"x": x, "xr": xr, "r": r, "e": e, "xi": xi, "u": u}
        if k + 1 < t.size:
            x = _wing_plant_rk4(x, u, t[k + 1] - tk, plant_steps)
    Yarr = np.array(rows)
    return {"t": t, "x": Yarr[:, :2], "x_r": Yarr[:, 2:4], "theta": Yarr[:, 4:14].reshape(-1, 1, 10),
            "count": np.array(counts), "rank": np.array(ranks), "min_sv": np.array(svs)}
