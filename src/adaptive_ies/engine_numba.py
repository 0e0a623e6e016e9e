"""Compiled kernel of the closed-loop simulator (needs the optional ``fast`` extra: numba).

These are the equations of :mod:`adaptive_ies.dynamics` and the DOPRI5-on-the-sample-grid scheme
of :mod:`adaptive_ies.integrate`, written once more as scalar loops that numba compiles:

* plant ``dx/dt = A x + B u + D + B_r theta_nl phi_p(x)``
* reference ``dx_r/dt = A_m x_r + B_m r + d_m``, ``r = K_r x_ref(t) + u_ref(t)``
* control ``u = Theta xi``, ``xi = [r; phi(x); x; 1]``
* adaptation ``dTheta/dt = -(G e) (mask * xi)^T - sigma Theta``, ``e = x - x_r``

The step-size control, the divergence checks and the streamed metrics are those of the numpy
path, applied to each run on its own (the numpy path shares one step size across a batch); the
tests hold the two equal to 1e-6 in every metric. Each run is independent, so the batch driver
spreads runs over threads with ``prange``. Do not import this module directly: use
:mod:`adaptive_ies.engine`, which imports it lazily.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# Basis codes understood by the kernel (see engine.basis_code).
NONE, SIN, COS, IDENTITY, CONSTANT = 0, 1, 2, 3, 4
# Divergence causes.
OK, BOUND, TINY_STEP, TOO_MANY_STEPS = 0, 1, 2, 3

_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_A = np.zeros((7, 6))
_A[1, :1] = [1 / 5]
_A[2, :2] = [3 / 40, 9 / 40]
_A[3, :3] = [44 / 45, -56 / 15, 32 / 9]
_A[4, :4] = [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729]
_A[5, :5] = [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]
_A[6, :6] = [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]
_B5 = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0])
_B4 = np.array([5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
_E = _B5 - _B4


@njit(cache=True, inline="always")
def _basis(kind, x, out, o0, p):
    """``out[o0:o0+p] = phi(x[:p])`` for the compiled basis ``kind`` (no slices: they cost)."""
    for j in range(p):
        if kind == SIN:
            out[o0 + j] = np.sin(x[j])
        elif kind == COS:
            out[o0 + j] = np.cos(x[j])
        elif kind == IDENTITY:
            out[o0 + j] = x[j]
        else:
            out[o0 + j] = 1.0


@njit(cache=True, inline="always")
def _regressor(tt, k, z, n, m, p, t, xv, xs, uv, us, Kr, kind, xref, r, xi):
    """Fill ``x_ref(t)``, ``r`` and ``xi = [r; phi(x); x; 1]`` for sample interval ``k``."""
    dtk = tt - t[k]
    for j in range(n):
        xref[j] = xv[k, j] + dtk * xs[k, j]
    for a in range(m):
        s = 0.0
        for j in range(n):
            s += Kr[a, j] * xref[j]
        r[a] = s + uv[k, a] + dtk * us[k, a]
        xi[a] = r[a]
    _basis(kind, z, xi, m, p)
    for j in range(n):
        xi[m + p + j] = z[j]
    xi[m + p + n] = 1.0


@njit(cache=True, inline="always")
def _rhs(tt, k, z, out, row, n, m, p, pp, q, sig, mats, sigma, kind, pkind, has_nl, adaptive, ws):
    # Grouped arguments: CPython compiles a call with more than 30 arguments as f(*args), which
    # numba cannot inline, and a call that is not inlined costs more than the equations here.
    t, xv, xs, uv, us = sig
    A, B, D, BrTh, Am, Bm, dm, Kr, G, mask = mats
    xref, r, xi, u, phip, e = ws
    _regressor(tt, k, z, n, m, p, t, xv, xs, uv, us, Kr, kind, xref, r, xi)
    th0 = 2 * n
    for a in range(m):
        s = 0.0
        for c in range(q):
            s += z[th0 + a * q + c] * xi[c]
        u[a] = s
    if has_nl:
        if pkind == kind and pp == p:  # the plant's basis is the controller's: reuse phi(x)
            for c in range(p):
                phip[c] = xi[m + c]
        else:
            _basis(pkind, z, phip, 0, pp)
    for i in range(n):
        s = D[i]
        for j in range(n):
            s += A[i, j] * z[j]
        for a in range(m):
            s += B[i, a] * u[a]
        if has_nl:
            for c in range(pp):
                s += BrTh[i, c] * phip[c]
        out[row, i] = s
        s = dm[i]
        for j in range(n):
            s += Am[i, j] * z[n + j]
        for a in range(m):
            s += Bm[i, a] * r[a]
        out[row, n + i] = s
    if adaptive:
        for i in range(n):
            e[i] = z[i] - z[n + i]
        for a in range(m):
            ge = 0.0
            for i in range(n):
                ge += G[a, i] * e[i]
            for c in range(q):
                idx = th0 + a * q + c
                out[row, idx] = -(ge * (mask[c] * xi[c]) + sigma * z[idx])
    else:
        for idx in range(th0, z.size):
            out[row, idx] = 0.0


@njit(cache=True, inline="always")
def _observe(k, tt, z, n, m, p, q, N, sig, Kr, kind, target_is_ref, ws, acc, keep, outs):
    """Stream the metrics (and store the sample if asked) at sample ``k`` of one run."""
    t, xv, xs, uv, us = sig
    xref, r, xi, u, phip, e = ws
    abs_sum, itae, ce, ae_prev, uprev, umin, umax = acc
    ox, oxr, otg, ou, oth = outs
    kk = min(k, N - 2)
    _regressor(tt, kk, z, n, m, p, t, xv, xs, uv, us, Kr, kind, xref, r, xi)
    u1 = 0.0
    u2 = 0.0
    for a in range(m):
        s = 0.0
        for c in range(q):
            s += z[2 * n + a * q + c] * xi[c]
        u[a] = s
        u1 += abs(s)
        u2 += s * s
        if s < umin[a]:
            umin[a] = s
        if s > umax[a]:
            umax[a] = s
    u2 = np.sqrt(u2)
    dt = tt - t[k - 1] if k > 0 else 0.0
    for j in range(n):
        tg = xref[j] if target_is_ref else z[n + j]
        ae = abs(z[j] - tg)
        abs_sum[j] += ae
        if k > 0:
            itae[j] += 0.5 * dt * (t[k - 1] * ae_prev[j] + tt * ae)
        ae_prev[j] = ae
        if keep:
            ox[k, j] = z[j]
            oxr[k, j] = z[n + j]
            otg[k, j] = tg
    if k > 0:
        ce[0] += 0.5 * dt * (uprev[0] + u1)
        ce[1] += 0.5 * dt * (uprev[1] + u2)
    uprev[0] = u1
    uprev[1] = u2
    if keep:
        for a in range(m):
            ou[k, a] = u[a]
            for c in range(q):
                oth[k, a, c] = z[2 * n + a * q + c]


@njit(cache=True)
def _run_one(t, xv, xs, uv, us, A, B, D, BrTh, Am, Bm, dm, Kr, G, sigma, mask, z0, kind, pkind, has_nl,
             adaptive, target_is_ref, rtol, atol, bound, max_steps, span, abs_sum, itae, ce, umin, umax, status,
             keep, ox, oxr, otg, ou, oth):
    """Integrate one run over the grid; returns (cause, time of divergence, steps taken)."""
    n = D.size
    m = Kr.shape[0]
    q = mask.size
    p = q - m - n - 1
    pp = BrTh.shape[1]
    N = t.size
    size = z0.size
    z = z0.copy()
    znew = np.empty(size)
    ztmp = np.empty(size)
    acc_v = np.empty(size)
    ks = np.empty((7, size))
    xref = np.empty(n)
    r = np.empty(m)
    xi = np.empty(q)
    u = np.empty(m)
    phip = np.empty(pp)
    e = np.empty(n)
    ae_prev = np.zeros(n)
    uprev = np.zeros(2)
    for a in range(m):
        umin[a] = np.inf
        umax[a] = -np.inf
    sig = (t, xv, xs, uv, us)
    mats = (A, B, D, BrTh, Am, Bm, dm, Kr, G, mask)
    ws = (xref, r, xi, u, phip, e)
    acc = (abs_sum, itae, ce, ae_prev, uprev, umin, umax)
    outs = (ox, oxr, otg, ou, oth)
    _observe(0, t[0], z, n, m, p, q, N, sig, Kr, kind, target_is_ref, ws, acc, keep, outs)
    cause = OK
    tdiv = np.nan
    steps = 0
    tiny = 1e-12 * max(1.0, span)
    _rhs(t[0], 0, z, ks, 0, n, m, p, pp, q, sig, mats, sigma, kind, pkind, has_nl, adaptive, ws)
    # initial step, as integrate._initial_step
    d0 = 0.0
    d1 = 0.0
    for i in range(size):
        sc = atol + rtol * abs(z[i])
        d0 += (z[i] / sc) ** 2
        d1 += (ks[0, i] / sc) ** 2
    d0 = np.sqrt(d0 / size)
    d1 = np.sqrt(d1 / size)
    dt0 = t[1] - t[0]
    h = 0.01 * d0 / d1 if (d0 > 1e-5 and d1 > 1e-5) else 1e-3 * dt0
    h = min(max(h, 1e-6 * dt0), dt0)
    for k in range(N - 1):
        tk = t[k]
        t1 = t[k + 1]
        tt = tk
        while cause == OK and tt < t1:
            last = tt + h >= t1 - 1e-12 * max(1.0, abs(t1))
            hs = t1 - tt if last else h
            for s in range(1, 7):
                # stage state; loops ordered so the inner one runs over contiguous memory (SIMD)
                for i in range(size):
                    acc_v[i] = 0.0
                for j in range(s):
                    a_sj = _A[s, j]
                    for i in range(size):
                        acc_v[i] += a_sj * ks[j, i]
                for i in range(size):
                    ztmp[i] = z[i] + hs * acc_v[i]
                _rhs(tt + _C[s] * hs, k, ztmp, ks, s, n, m, p, pp, q, sig, mats, sigma, kind, pkind, has_nl, adaptive,
                     ws)
            ok = True
            errn = 0.0
            for i in range(size):
                acc_v[i] = 0.0
            for j in range(7):
                e_j = _E[j]
                for i in range(size):
                    acc_v[i] += e_j * ks[j, i]
            for i in range(size):
                # FSAL: the 5th-order solution is the state of the last stage (B5 == A[6])
                zn = ztmp[i]
                acce = acc_v[i]
                znew[i] = zn
                if not (abs(zn) <= bound):  # also catches NaN
                    ok = False
                sc = atol + rtol * max(abs(z[i]), abs(zn))
                errn += (hs * acce / sc) ** 2
            errn = np.sqrt(errn / size)
            if not np.isfinite(errn):
                ok = False
            steps += 1
            if not ok:
                errn = 0.0
                if hs <= 1e-9 * max(1.0, span):
                    cause = BOUND
                    tdiv = tt
                    break
            if errn <= 1.0 and ok:
                for i in range(size):
                    z[i] = znew[i]
                    ks[0, i] = ks[6, i]
                tt = t1 if last else tt + hs
                fac = 5.0 if errn == 0.0 else min(5.0, max(0.2, 0.9 * errn ** -0.2))
                h = max(h, hs * fac) if last else hs * fac
            else:
                h = hs * (0.25 if not ok else max(0.2, 0.9 * errn ** -0.2))
            if h < tiny or steps > max_steps:
                cause = TINY_STEP if steps <= max_steps else TOO_MANY_STEPS
                tdiv = tt
        _observe(k + 1, t1, z, n, m, p, q, N, sig, Kr, kind, target_is_ref, ws, acc, keep, outs)
    status[0] = cause
    status[1] = steps
    return tdiv


@njit(cache=True, parallel=True)
def drive(t, xv, xs, uv, us, A, B, D, BrTh, Am, Bm, dm, Kr, G, sigma, mask, z0, kind, pkind, has_nl, adaptive,
          target_is_ref, rtol, atol, bound, max_steps, span, abs_sum, itae, ce, umin, umax, status, tdiv, keep,
          ox, oxr, otg, ou, oth):
    """Integrate every run of a batch (runs spread over numba's threads)."""
    b = z0.shape[0]
    for i in prange(b):
        j = i * np.int64(keep)  # trajectory slot: run i, or the one dummy slot
        tdiv[i] = _run_one(t, xv, xs, uv, us, A[i], B[i], D[i], BrTh[i], Am[i], Bm[i], dm[i], Kr[i], G[i],
                           sigma[i], mask[i], z0[i], kind, pkind, has_nl, adaptive, target_is_ref, rtol, atol,
                           bound[i], max_steps, span, abs_sum[i], itae[i], ce[i], umin[i], umax[i], status[i],
                           keep, ox[j], oxr[j], otg[j], ou[j], oth[j])
