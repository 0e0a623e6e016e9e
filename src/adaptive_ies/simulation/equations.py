"""The closed-loop equations, each written once, for one run.

Every path of the package evaluates the loop through these functions: the continuous simulator
(single runs and batches, :mod:`adaptive_ies.simulation.kernel`), scipy's stiff solvers (through
:func:`loop_rhs`), the sampled-data simulator and the online controller
(:mod:`adaptive_ies.online.kernel`). They are plain functions over float64 arrays and scalars,
compiled by numba (``cache=True``); the test oracle (``tests/oracle.py``) is written separately.

* plant ``dx/dt = A x + B u + E w + D + B_r theta_nl phi_p(x) + B_r d``
* reference model ``dx_r/dt = A_m x_r + f``, ``f = B_m r + d_m + E_m w``, ``r = K_r x_ref + u_ref``
* regressor ``xi = [r; phi(x); x; 1; w]`` and control law ``u = Theta xi`` (clipped to the
  actuators' limits when they are given)
* adaptation ``dTheta/dt = -(G e) (mask * xi)^T - sigma Theta``, ``G = Gamma B_r^T P_l``, ``e = x - x_r``
* metrics: ``sum |e|``, trapezoids of ``t |e|``, ``||u||_1`` and ``||u||_2``, and the input range

Matrices are per run (``A (n, n)``), ``Theta`` flat row-major ``(m q)``; vectors are read and
written at offsets into larger arrays (the state ``z``, the work vector ``W``, see :func:`layout`).
A basis is a *plan*, an
int array ``(p, 2)`` of ``(kind, state index)`` per feature (kinds below); a feature of kind
``EXTERNAL`` is evaluated by the caller (expression bases) and left untouched here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "SIN", "COS", "IDENTITY", "CONSTANT", "EXTERNAL", "ACC_SIZE", "layout", "flags", "features", "regressor",
    "control_input", "plant_rhs", "command", "forcing", "reference_rhs", "gain_error", "adaptation_rhs",
    "loop_rhs", "accumulate", "acc_layout",
]

# feature kinds of a basis plan
SIN, COS, IDENTITY, CONSTANT, EXTERNAL = 1, 2, 3, 4, -1

# Plain compiled functions, not inlined by numba: LLVM inlines them into the compiled drivers,
# where the layout is a constant (see kernel.compiled_driver), and numba compiles each only once
# (measured: 2.6x less compile time than numba-level inlining at the same speed).
# No cfunc wrapper: nothing takes their address, and each wrapper cost compiling (see kernel).
jit = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)
inline = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)


# Layout of the int vector ``I`` (sizes, flags and the work vector's block starts) and of the
# work vector ``W`` (scratch of one run: r, xi, u, phi_p, ge, w, target, then the interval's
# command r0, rs, forcing f0, fs and exogenous w0, ws). One float vector and one int vector
# instead of tuples of arrays: in the innermost loop every array taken from a tuple costs an
# atomic reference count (measured: 44 % of the time).
N_, M_, P_, PP_, K_, Q_ = range(6)
O_R, O_XI, O_U, O_PHIP, O_GE, O_W, O_TG, O_R0, O_RS, O_F0, O_FS, O_W0, O_WS, O_LO, O_HI, W_SIZE = range(6, 22)
I_SIZE = 22
# the run's flags, a separate int vector F
HAS_NL, ADAPTIVE, SAME_BASIS, HAS_D, LEAKY, CLIP = range(6)


def flags(*, has_nl: bool = False, adaptive: bool = False, same_basis: bool = False, has_d: bool = False,
          leaky: bool = True, clip: bool = False) -> np.ndarray:
    """The flag vector ``F``: a plant nonlinearity, adaptation, shared bases, a disturbance ``B_r d``,
    sigma-modification (``leaky``: the ``sigma Theta`` term is evaluated), actuator magnitude limits
    (``clip``: the applied input is ``u = clip(Theta xi, lower, upper)``)."""
    return np.array([has_nl, adaptive, same_basis, has_d, leaky, clip], dtype=np.int64)


def layout(n: int, m: int, p: int, pp: int, k: int) -> np.ndarray:
    """The int vector ``I`` of sizes and work-vector offsets (see the comment above ``layout``)."""
    q = m + p + n + 1 + k
    I = np.zeros(I_SIZE, dtype=np.int64)
    I[:6] = (n, m, p, pp, k, q)
    at = 0
    for slot, size in ((O_R, m), (O_XI, q), (O_U, m), (O_PHIP, max(pp, 1)), (O_GE, m), (O_W, k), (O_TG, n),
                       (O_R0, m), (O_RS, m), (O_F0, n), (O_FS, n), (O_W0, k), (O_WS, k), (O_LO, m), (O_HI, m)):
        I[slot] = at
        at += size
    I[W_SIZE] = at
    return I


@jit
def features(plan, z, zo, out, o0):
    """``out[o0 + c] = phi_c(x)``, ``x = z[zo:]``, for every feature of ``plan`` (EXTERNAL ones left as they are).

    States are read at an offset instead of through a slice: views cost reference counts in
    the innermost loop.
    """
    for c in range(plan.shape[0]):
        kind = plan[c, 0]
        if kind == SIN:
            out[o0 + c] = math.sin(z[zo + plan[c, 1]])
        elif kind == COS:
            out[o0 + c] = math.cos(z[zo + plan[c, 1]])
        elif kind == IDENTITY:
            out[o0 + c] = z[zo + plan[c, 1]]
        elif kind == CONSTANT:
            out[o0 + c] = 1.0


@jit
def regressor(W, I, plan, z, zo):
    """``xi = [r; phi(x); x; 1; w]`` into ``W`` with ``x = z[zo:zo+n]`` (EXTERNAL basis entries pre-filled)."""
    n, m, p, k = I[N_], I[M_], I[P_], I[K_]
    o_xi, o_r, o_w = I[O_XI], I[O_R], I[O_W]
    for a in range(m):
        W[o_xi + a] = W[o_r + a]
    features(plan, z, zo, W, o_xi + m)
    for j in range(n):
        W[o_xi + m + p + j] = z[zo + j]
    W[o_xi + m + p + n] = 1.0
    for j in range(k):
        W[o_xi + m + p + n + 1 + j] = W[o_w + j]


@jit
def control_input(th, tho, W, I):
    """``u = Theta xi`` into ``W`` with ``Theta = th[tho:]`` flat row-major ``(m q)``."""
    m, q, o_xi, o_u = I[M_], I[Q_], I[O_XI], I[O_U]
    for a in range(m):
        s = 0.0
        for c in range(q):
            s += th[tho + a * q + c] * W[o_xi + c]
        W[o_u + a] = s


@jit
def actuator_limits(W, I, F):
    """The applied input: ``u`` in ``W`` clipped to the actuators' ``[lower, upper]`` (when ``F[CLIP]``)."""
    if F[CLIP] != 0:
        o_u, o_lo, o_hi = I[O_U], I[O_LO], I[O_HI]
        for a in range(I[M_]):
            W[o_u + a] = min(max(W[o_u + a], W[o_lo + a]), W[o_hi + a])


@jit
def plant_rhs(z, zo, W, I, F, A, B, E, D, BrTh, Brd, out, row, o0):
    """``out[row, o0:o0+n] = A x + B u + E w + D + B_r theta_nl phi_p(x) [+ B_r d]``, ``x = z[zo:zo+n]``.

    ``u``, ``w`` and ``phi_p(x)`` are read from ``W``; ``Brd`` holds ``B_r d(t)`` (used when ``F[HAS_D]``).
    """
    n, m, k, pp = I[N_], I[M_], I[K_], I[PP_]
    o_u, o_w, o_pp = I[O_U], I[O_W], I[O_PHIP]
    has_nl, has_d = F[HAS_NL] != 0, F[HAS_D] != 0
    for i in range(n):
        s = D[i]
        for j in range(n):
            s += A[i, j] * z[zo + j]
        for a in range(m):
            s += B[i, a] * W[o_u + a]
        for j in range(k):
            s += E[i, j] * W[o_w + j]
        if has_nl:
            for c in range(pp):
                s += BrTh[i, c] * W[o_pp + c]
        if has_d:
            s += Brd[i]
        out[row, o0 + i] = s


@jit
def command(Kr, x_ref, xo, u_ref, uo, W, r_at):
    """The command ``r = K_r x_ref + u_ref`` into ``W[r_at:]`` (``x_ref = x_ref[xo:]``, ``u_ref = u_ref[uo:]``)."""
    m, n = Kr.shape[0], Kr.shape[1]
    for a in range(m):
        s = u_ref[uo + a]
        for j in range(n):
            s += Kr[a, j] * x_ref[xo + j]
        W[r_at + a] = s


@jit
def forcing(Bm, dm, Em, W, r_at, w_at, f_at, drift=True):
    """The reference model's forcing ``f = d_m + B_m r + E_m w`` into ``W[f_at:]`` (``r``, ``w`` read from ``W``).

    ``drift=False`` leaves ``d_m`` out: the forcing's change from a change of ``r`` and ``w``.
    """
    n, m, k = Bm.shape[0], Bm.shape[1], Em.shape[1]
    for i in range(n):
        s = dm[i] if drift else 0.0
        for a in range(m):
            s += Bm[i, a] * W[r_at + a]
        for j in range(k):
            s += Em[i, j] * W[w_at + j]
        W[f_at + i] = s


@jit
def reference_rhs(Am, z, zo, W, I, dtk, out, row, o0):
    """``out[row, o0:o0+n] = A_m x_r + f``, ``x_r = z[zo:zo+n]``, forcing linear over the interval: ``f = f0 + dtk fs``."""
    n, o_f0, o_fs = I[N_], I[O_F0], I[O_FS]
    for i in range(n):
        s = W[o_f0 + i] + dtk * W[o_fs + i]
        for j in range(n):
            s += Am[i, j] * z[zo + j]
        out[row, o0 + i] = s


@jit
def gain_error(G, x, xo, xm, xmo, W, I):
    """``ge = G (x - x_r)`` into ``W``, ``x = x[xo:]``, ``x_r = xm[xmo:]``: the adaptive laws' error signal."""
    n, m, o_ge = I[N_], I[M_], I[O_GE]
    for a in range(m):
        s = 0.0
        for i in range(n):
            s += G[a, i] * (x[xo + i] - xm[xmo + i])
        W[o_ge + a] = s


@jit
def adaptation_rhs(W, I, F, mask, sigma, th, tho, out, row, o0):
    """``out[row, o0:] = dTheta/dt = -ge (mask * xi)^T - sigma Theta`` (flat row-major), ``Theta = th[tho:]``."""
    m, q, o_ge, o_xi = I[M_], I[Q_], I[O_GE], I[O_XI]
    leaky = F[LEAKY] != 0 and sigma != 0.0
    for a in range(m):
        for c in range(q):
            idx = a * q + c
            v = W[o_ge + a] * (mask[c] * W[o_xi + c])
            if leaky:
                v += sigma * th[tho + idx]
            out[row, o0 + idx] = -v


@inline
def loop_rhs(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row):
    """``out[row] = dz/dt`` of one closed loop, ``z = [x; x_r; vec(Theta)]``, at ``t_k + dtk``.

    ``r`` and ``w`` are linear over the interval (``r = r0 + dtk rs`` from ``W``), as is the
    reference forcing. On return ``W`` holds ``r``, ``xi`` and the applied ``u`` at that time.
    """
    n, m, k = I[N_], I[M_], I[K_]
    o_r, o_r0, o_rs, o_w, o_w0, o_ws = I[O_R], I[O_R0], I[O_RS], I[O_W], I[O_W0], I[O_WS]
    for a in range(m):
        W[o_r + a] = W[o_r0 + a] + dtk * W[o_rs + a]
    for j in range(k):
        W[o_w + j] = W[o_w0 + j] + dtk * W[o_ws + j]
    regressor(W, I, plan, z, 0)
    control_input(z, 2 * n, W, I)
    actuator_limits(W, I, F)
    if F[HAS_NL] != 0:
        if F[SAME_BASIS] != 0:  # the plant's basis is the controller's: reuse phi(x)
            o_pp, o_xi = I[O_PHIP], I[O_XI]
            for c in range(I[P_]):
                W[o_pp + c] = W[o_xi + m + c]
        else:
            features(pplan, z, 0, W, I[O_PHIP])
    plant_rhs(z, 0, W, I, F, A, B, E, D, BrTh, Brd, out, row, 0)
    reference_rhs(Am, z, n, W, I, dtk, out, row, n)
    if F[ADAPTIVE] != 0:
        gain_error(G, z, 0, z, n, W, I)
        adaptation_rhs(W, I, F, mask, sigma, z, 2 * n, out, row, 2 * n)
    else:
        for idx in range(2 * n, z.shape[0]):
            out[row, idx] = 0.0


def acc_layout(n: int, m: int) -> dict[str, slice]:
    """Slices of the metric accumulator vector of :func:`accumulate` (size :func:`ACC_SIZE`)."""
    sizes = (("abs_sum", n), ("itae", n), ("ce", 2), ("ae_prev", n), ("u_prev", 2), ("u_min", m), ("u_max", m))
    out, at = {}, 0
    for name, size in sizes:
        out[name] = slice(at, at + size)
        at += size
    return out


def ACC_SIZE(n: int, m: int) -> int:  # noqa: N802 - reads as a constant of the layout
    """Length of the metric accumulator vector."""
    return 4 * n + 4 + 2 * m


@jit
def accumulate(acc, k, t, t_prev, x, xo, W, I):
    """Add sample ``k`` (time ``t``; the previous at ``t_prev``) to the metric accumulator ``acc``.

    The state is ``x[xo:xo+n]``; the target and the input are read from ``W``. Layout
    (:func:`acc_layout`): ``sum |e|`` (n), ITAE (n), ``CE_1``, ``CE_2``, ``|e|`` and ``||u||_1``,
    ``||u||_2`` of the previous sample, and the input's running minimum and maximum (m).
    """
    n, m, o_tg, o_u = I[N_], I[M_], I[O_TG], I[O_U]
    o_itae, o_ce, o_ae, o_up, o_min, o_max = n, 2 * n, 2 * n + 2, 3 * n + 2, 3 * n + 4, 3 * n + 4 + m
    if k == 0:
        for a in range(m):
            acc[o_min + a] = np.inf
            acc[o_max + a] = -np.inf
    u1 = 0.0
    u2 = 0.0
    for a in range(m):
        s = W[o_u + a]
        u1 += abs(s)
        u2 += s * s
        if s < acc[o_min + a]:
            acc[o_min + a] = s
        if s > acc[o_max + a]:
            acc[o_max + a] = s
    u2 = math.sqrt(u2)
    dt = t - t_prev
    for j in range(n):
        ae = abs(x[xo + j] - W[o_tg + j])
        acc[j] += ae
        if k > 0:
            acc[o_itae + j] += 0.5 * dt * (t_prev * acc[o_ae + j] + t * ae)
        acc[o_ae + j] = ae
    if k > 0:
        acc[o_ce] += 0.5 * dt * (acc[o_up] + u1)
        acc[o_ce + 1] += 0.5 * dt * (acc[o_up + 1] + u2)
    acc[o_up] = u1
    acc[o_up + 1] = u2
