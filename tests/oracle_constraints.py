"""Independent oracles for constraint-aware adaptation, written from the papers (no package code).

- :func:`karason_scalar`: the scalar MRAC with a saturated input, without and with the augmented
  error of Karason & Annaswamy, "Adaptive control in the presence of input constraints", IEEE TAC
  39(5), 1994, in the form and with the parameters of issue 11: plant dx_p/dt = a_p x_p + b_p u,
  u = sat(u_cmd, u_max), u_cmd = theta x_p + k r; model dx_m/dt = a_m x_m + b_m r; e = x_p - x_m;
  du = u - u_cmd; de_D/dt = a_m e_D + beta du; e_u = e - e_D; dtheta/dt = -g1 e_u x_p,
  dk/dt = -g2 e_u r, dbeta/dt = g3 e_u du (unprotected: e_u = e, beta and e_D frozen at 0).
  Solved by scipy's LSODA at rtol 1e-10.
- :func:`proj_oracle`: Lavretsky & Gibson's projection operator (arXiv:1112.4232, Definition 5)
  written with the gradient of f and the full outer product, in plain numpy.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

#: Issue 11's scalar example.
KA_PARAMS = dict(a_p=1.0, b_p=1.0, a_m=-1.0, b_m=1.0, u_max=10.0, g1=0.1, g2=0.1, g3=1.0)
KA_INITIAL = dict(x_p=-9.99, x_m=-9.9, theta=-2.2, k=1.1, beta=0.0, e_D=0.0)


def ka_command(t):
    """The command r(t) = 5 sin(0.5 t)."""
    return 5.0 * np.sin(0.5 * t)


def karason_scalar(protected: bool, *, x_p0: float = KA_INITIAL["x_p"], t_end: float = 40.0, n_out: int = 40001,
                   blow_up: float = 1e6, params: dict | None = None):
    """Simulate the scalar example; stops early (``diverged``) if ``|x_p|`` exceeds ``blow_up``.

    Returns
    -------
    dict
        ``t, x_p, x_m, theta, k, beta, e_D, u_cmd, u, e`` at the output times, and ``diverged``.
    """
    p = dict(KA_PARAMS, **(params or {}))
    a_p, b_p, a_m, b_m, u_max = p["a_p"], p["b_p"], p["a_m"], p["b_m"], p["u_max"]
    g1, g2, g3 = p["g1"], p["g2"], p["g3"]

    def rhs(t, y):
        x_p, x_m, theta, k, beta, e_D = y
        r = ka_command(t)
        u_cmd = theta * x_p + k * r
        u = min(max(u_cmd, -u_max), u_max)
        du = u - u_cmd
        e = x_p - x_m
        e_u = e - e_D if protected else e
        return [a_p * x_p + b_p * u,
                a_m * x_m + b_m * r,
                -g1 * e_u * x_p,
                -g2 * e_u * r,
                g3 * e_u * du if protected else 0.0,
                a_m * e_D + beta * du if protected else 0.0]

    def escape(t, y):
        return abs(y[0]) - blow_up

    escape.terminal = True
    y0 = [x_p0, KA_INITIAL["x_m"], KA_INITIAL["theta"], KA_INITIAL["k"], KA_INITIAL["beta"], KA_INITIAL["e_D"]]
    t_eval = np.linspace(0.0, t_end, n_out)
    sol = solve_ivp(rhs, (0.0, t_end), y0, method="LSODA", rtol=1e-10, atol=1e-12, t_eval=t_eval, events=escape)
    assert sol.status in (0, 1), sol.message
    x_p, x_m, theta, k, beta, e_D = sol.y
    r = ka_command(sol.t)
    u_cmd = theta * x_p + k * r
    return dict(t=sol.t, x_p=x_p, x_m=x_m, theta=theta, k=k, beta=beta, e_D=e_D, u_cmd=u_cmd,
                u=np.clip(u_cmd, -u_max, u_max), e=x_p - x_m, diverged=sol.status == 1)


def proj_oracle(theta, y, theta_c, theta_max, eps):
    """Proj(theta, y) with f = ((1 + eps) ||theta - theta_c||^2 - theta_max^2) / (eps theta_max^2)."""
    theta, y, theta_c = (np.asarray(a, float) for a in (theta, y, theta_c))
    d = theta - theta_c
    f = ((1 + eps) * d @ d - theta_max ** 2) / (eps * theta_max ** 2)
    grad = 2 * (1 + eps) * d / (eps * theta_max ** 2)
    if f > 0 and y @ grad > 0:
        return y - np.outer(grad, grad) @ y / (grad @ grad) * f
    return y.copy()


def mrac_saturated_oracle(A, B, D, Br, A_m, B_m, d_m, P_l, t, r_of_t, x0, xm0, theta0, *, lower, upper,
                          gamma=1.0, gamma_d=0.0, protected=False, theta_nl=None, basis=None,
                          explicit_d=False, kd0=None, rtol=1e-10, atol=1e-12, n_out=None, blow_up=1e8):
    """MIMO direct MRAC with clipped inputs, without and with the augmented error (issue 11's MIMO form).

    Plant ``dx/dt = A x + B u + D + Br theta_nl phi(x)``; ``u_cmd = Theta xi`` with
    ``xi = [r, phi(x), x, (1)]``; ``u = clip(u_cmd, lower, upper)``; ``du = u - u_cmd``; reference
    model ``dx_m/dt = A_m x_m + B_m r + d_m``; ``e = x - x_m``; augmented error
    ``de_D/dt = A_m e_D + Br K_D^T du``, ``e_u = e - e_D``, ``dK_D/dt = gamma_d du e_u^T P_l Br``;
    every block ``dTheta/dt = -gamma Br^T P_l e_u xi^T`` (``e_u = e`` and ``e_D = K_D = 0`` unprotected).

    Parameters
    ----------
    r_of_t : callable
        The command ``r(t)``, shape (m,).
    x0, xm0 : ndarray, shape (n,)
        Initial plant and reference-model states.
    theta0 : ndarray, shape (m, q)
        Initial estimates, columns in the order of ``xi``.

    Returns
    -------
    dict
        ``t, x, x_m, e, e_D, theta (N, m, q), K_D (N, m, m), u_cmd, u`` and ``diverged``.
    """
    A, B, Br, A_m, B_m, P_l = (np.atleast_2d(np.asarray(v, float)) for v in (A, B, Br, A_m, B_m, P_l))
    D, d_m = np.atleast_1d(np.asarray(D, float)), np.atleast_1d(np.asarray(d_m, float))
    n, m = B.shape
    basis = basis if basis is not None else (lambda x: np.zeros(0))
    p = basis(np.zeros(n)).size
    theta_nl = np.zeros((m, p)) if theta_nl is None else np.asarray(theta_nl, float)
    q = m + p + n + (1 if explicit_d else 0)
    theta0 = np.asarray(theta0, float).reshape(m, q)
    kd0 = np.zeros((m, m)) if kd0 is None else np.asarray(kd0, float)
    lower, upper = np.broadcast_to(lower, (m,)).astype(float), np.broadcast_to(upper, (m,)).astype(float)
    sizes = (n, n, n, m * q, m * m)
    cuts = np.cumsum(sizes)[:-1]

    def parts(tt, y):
        x, xm, eD, th, kd = np.split(y, cuts)
        th, kd = th.reshape(m, q), kd.reshape(m, m)
        r = np.asarray(r_of_t(tt), float).reshape(m)
        xi = np.concatenate([r, basis(x), x] + ([np.ones(1)] if explicit_d else []))
        u_cmd = th @ xi
        u = np.minimum(np.maximum(u_cmd, lower), upper)
        return x, xm, eD, th, kd, r, xi, u_cmd, u

    def rhs(tt, y):
        x, xm, eD, th, kd, r, xi, u_cmd, u = parts(tt, y)
        du = u - u_cmd
        e = x - xm
        e_u = e - eD if protected else e
        dx = A @ x + B @ u + D + Br @ (theta_nl @ basis(x))
        dxm = A_m @ xm + B_m @ r + d_m
        deD = A_m @ eD + Br @ (kd.T @ du) if protected else np.zeros(n)
        dth = -gamma * np.outer(Br.T @ P_l @ e_u, xi)
        dkd = gamma_d * np.outer(du, e_u @ P_l @ Br) if protected else np.zeros((m, m))
        return np.concatenate([dx, dxm, deD, dth.ravel(), dkd.ravel()])

    def escape(tt, y):
        return np.abs(y[:n]).max() - blow_up

    escape.terminal = True
    t = np.asarray(t, float)
    y0 = np.concatenate([np.ravel(x0), np.ravel(xm0), np.zeros(n), theta0.ravel(), kd0.ravel()])
    sol = solve_ivp(rhs, (t[0], t[-1]), y0, method="LSODA", rtol=rtol, atol=atol, t_eval=t, events=escape)
    assert sol.status in (0, 1), sol.message
    out = {k: [] for k in ("x", "x_m", "e_D", "theta", "K_D", "u_cmd", "u")}
    for k in range(sol.t.size):
        x, xm, eD, th, kd, r, xi, u_cmd, u = parts(sol.t[k], sol.y[:, k])
        for name, v in zip(out, (x, xm, eD, th, kd, u_cmd, u)):
            out[name].append(v)
    res = {k: np.array(v) for k, v in out.items()}
    res.update(t=sol.t, e=res["x"] - res["x_m"], diverged=sol.status == 1)
    return res


def mrac_modified_oracle(A, B, Br, A_m, B_m, P_l, t, r_of_t, x0, xm0, theta0, *, gamma=1.0, sigma=0.0, theta_c=None,
                         mu=0.0, e0=None, radius=None, theta_p=None, eps=0.1, L=None, lower=None, upper=None,
                         rtol=1e-10, atol=1e-12):
    """MIMO direct MRAC ``xi = [r, x]`` with the law modifications of issue 11, from their textbook forms.

    ``e = x - x_m``; ``dx_m/dt = A_m x_m + B_m r - L e`` (closed-loop reference model, ``L``
    optional); ``y = -gamma Br^T P_l e xi^T - (sigma + mu gamma ||Br^T P_l e||) (Theta - theta_c)``;
    the dead-zone scales ``y`` by ``max(0, 1 - 1/||e / e0||)``; with ``radius`` (a list of
    ``(columns, theta_max)``) each block of columns is projected by :func:`proj_oracle` around
    ``theta_p``. Solved by LSODA.

    Returns
    -------
    dict
        ``t, x, x_m, e, theta (N, m, q), u``.
    """
    A, B, Br, A_m, B_m, P_l = (np.atleast_2d(np.asarray(v, float)) for v in (A, B, Br, A_m, B_m, P_l))
    n, m = B.shape
    q = m + n
    theta0 = np.asarray(theta0, float).reshape(m, q)
    theta_c = np.zeros((m, q)) if theta_c is None else np.asarray(theta_c, float).reshape(m, q)
    theta_p = np.zeros((m, q)) if theta_p is None else np.asarray(theta_p, float).reshape(m, q)
    L = np.zeros((n, n)) if L is None else np.asarray(L, float)
    lo = np.full(m, -np.inf) if lower is None else np.broadcast_to(lower, (m,)).astype(float)
    hi = np.full(m, np.inf) if upper is None else np.broadcast_to(upper, (m,)).astype(float)

    def parts(tt, y):
        x, xm, th = y[:n], y[n:2 * n], y[2 * n:].reshape(m, q)
        r = np.asarray(r_of_t(tt), float).reshape(m)
        xi = np.concatenate([r, x])
        return x, xm, th, r, xi, np.clip(th @ xi, lo, hi)

    def rhs(tt, y):
        x, xm, th, r, xi, u = parts(tt, y)
        e = x - xm
        dx = A @ x + B @ u
        dxm = A_m @ xm + B_m @ r - L @ e
        ge = gamma * (Br.T @ P_l @ e)
        lam = sigma + mu * np.linalg.norm(ge)
        dth = -np.outer(ge, xi) - lam * (th - theta_c)
        if e0 is not None:
            rho = np.linalg.norm(e / np.asarray(e0, float))
            dth = dth * max(0.0, 1.0 - 1.0 / rho) if rho > 0 else 0.0 * dth
        if radius is not None:
            for cols, tmax in radius:
                blk = proj_oracle(th[:, cols].ravel(), dth[:, cols].ravel(), theta_p[:, cols].ravel(), tmax, eps)
                dth[:, cols] = blk.reshape(m, -1)
        return np.concatenate([dx, dxm, dth.ravel()])

    y0 = np.concatenate([np.asarray(x0, float), np.asarray(xm0, float), theta0.ravel()])
    sol = solve_ivp(rhs, (float(t[0]), float(t[-1])), y0, method="LSODA", t_eval=t, rtol=rtol, atol=atol)
    assert sol.status == 0, sol.message
    Y = sol.y.T
    u = np.array([parts(tt, y)[5] for tt, y in zip(sol.t, Y)])
    return dict(t=sol.t, x=Y[:, :n], x_m=Y[:, n:2 * n], e=Y[:, :n] - Y[:, n:2 * n],
                theta=Y[:, 2 * n:].reshape(-1, m, q), u=u)
