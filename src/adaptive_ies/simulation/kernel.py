"""The integrator of the closed loop: DOPRI5 on the sample grid, over the equations of
:mod:`adaptive_ies.simulation.equations`, compiled by numba.

:func:`dopri5_interval` advances one state vector over one sample interval, its steps ending
exactly on the sample (the references are piecewise linear, so their kinks never fall inside a
step), with Hairer's PI step-size control and the error norm ``sqrt(mean((err / sc)^2))``,
``sc = atol + rtol max(|z|, |z_new|)``. What it integrates is chosen by ``what``:

* ``LOOP``: the whole closed loop ``z = [x; x_r; vec(Theta)]`` (:func:`run_continuous`);
* ``PLANT``: the plant alone with the input held (sampled-data loops, :mod:`adaptive_ies.online`);
* ``REFERENCE``: the reference model alone (the online controller between two calls).

A law's own states between two calls of the online controller are integrated by an instance of
:func:`dopri5_interval` over the law's hook ``"online_rhs"`` (``adaptive_ies.online.kernel``).

The same source runs in two ways. Compiled (``engine="numba"``), it serves every loop whose
basis, references and disturbance the equations evaluate themselves. Interpreted
(``engine="python"``, :func:`interpreted`), the drivers run in CPython with the equations still
compiled, and the few Python-side pieces (expression bases, references or a disturbance given as
functions of time) are evaluated by :class:`Hooks` before each right-hand side.
"""

from __future__ import annotations

import contextlib
import functools
import types
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from .._lazy import is_jitted, load_numba, njit
from .deferred import deferred_jit, driver_jit, load_cached
from .equations import (
    CLIP,
    CRM,
    EXTERNAL,
    HAS_NL,
    K_,
    LAG,
    M_,
    N_,
    O_F0,
    O_FS,
    O_HI,
    O_LO,
    O_PHIP,
    O_R,
    O_R0,
    O_RS,
    O_TG,
    O_U,
    O_UC,
    O_W,
    O_W0,
    O_WS,
    O_X0,
    O_XC,
    O_XI,
    O_XS,
    PLAN_WIDTH,
    W_SIZE,
    accumulate,
    actuator_limits,
    command,
    control_input,
    crm_term,
    features,
    flags,
    forcing,
    input_hooks,
    loop_rhs,
    plant_rhs,
    reference_rhs,
    regressor,
)
from . import equations as _equations
from . import laws as _laws
from ..laws.base import rebind
from ..laws.registry import LAWS, NAMES as LAW_NAMES
from .laws import law_sample

__all__ = ["LOOP", "PLANT", "REFERENCE", "OK", "BOUND", "TINY_STEP", "TOO_MANY_STEPS",
           "dopri5_interval", "run_continuous", "dopri5_loop", "dopri5_plant", "dopri5_reference",
           "Hooks", "Interpreted", "record", "interval_coefficients", "initial_step",
           "start_step_control", "ZOH_HEAD", "zoh_size", "expm_taylor", "zoh_coefficients",
           "zoh_step"]

LOOP, PLANT, REFERENCE = 0, 1, 2
# divergence causes
OK, BOUND, TINY_STEP, TOO_MANY_STEPS = 0, 1, 2, 3
# slots of the step-controller state vector
H, FACOLD, REJECTED_LAST, STEPS, REJECTED, GUARD = 0, 1, 2, 3, 4, 5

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

# Compiling cost (first run): numba gives every function a C-callable wrapper and a CPython
# wrapper, each lowered, optimised and turned to machine code; the drivers take no function's
# address, so none has the first, and the layers only compiled code calls (``internal``) have
# neither, nor optimisation or machine code of their own: the driver that inlines them optimises
# the whole once (:mod:`~adaptive_ies.simulation.deferred`). A CPython call of an ``internal``
# function would crash: only code compiled with them may call them.
jit = njit(cache=True, no_cfunc_wrapper=True)
inline = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)
internal = deferred_jit


@inline
def _stage(s, z, ks, ztmp, hs):
    """Stage state ``ztmp = z + hs * sum_j A[s, j] k_j``."""
    for i in range(z.shape[0]):
        v = 0.0
        for j in range(s):
            if _A[s, j] != 0.0:
                v += _A[s, j] * ks[j, i]
        ztmp[i] = z[i] + hs * v


@internal
def interval_coefficients(k, sig, Kr, Bm, dm, Em, W, I):
    """Interval ``k``'s ``r = r0 + (t - t_k) rs``, forcing ``f0 + (t - t_k) fs`` and ``w = w0 + (t - t_k) ws`` into ``W``.

    ``sig = (t, x_ref, x_ref slopes, u_ref, u_ref slopes, w, w slopes)`` (values per sample,
    slopes per interval). The forcing is ``f = B_m r + d_m + E_m w``; computed once per interval
    instead of once per stage.
    """
    _, xv, xs, uv, us, wv, wsl = sig
    o_w0, o_ws = I[O_W0], I[O_WS]
    for j in range(I[K_]):
        W[o_w0 + j] = wv[k, j]
        W[o_ws + j] = wsl[k, j]
    drift = _row0() == 0  # True, typed as a bool, not a literal: one compile of forcing serves both calls
    command(Kr, xv[k], 0, uv[k], 0, W, I[O_R0])
    forcing(Bm, dm, Em, W, I[O_R0], o_w0, I[O_F0], drift)
    command(Kr, xs[k], 0, us[k], 0, W, I[O_RS])
    forcing(Bm, dm, Em, W, I[O_RS], o_ws, I[O_FS], not drift)


@inline
def plant_stage(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row):
    """``out[row] = dx/dt`` of the plant alone with the input held in ``W`` (``PLANT``)."""
    o_w, o_w0, o_ws = I[O_W], I[O_W0], I[O_WS]
    for j in range(I[K_]):
        W[o_w + j] = W[o_w0 + j] + dtk * W[o_ws + j]
    if F[HAS_NL] != 0:
        features(pplan, z, 0, W, I[O_PHIP])
    plant_rhs(z, 0, W, I, F, A, B, E, D, BrTh, Brd, out, row, 0)


@inline
def reference_stage(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row):
    """``out[row] = dx_r/dt`` of the reference model alone (``REFERENCE``); with a closed-loop
    reference model, ``x`` is linear over the interval: ``x = x0 + dtk xs`` from ``W``."""
    reference_rhs(Am, z, 0, W, I, dtk, out, row, 0)
    if F[CRM] != 0:
        o_xc, o_x0, o_xs = I[O_XC], I[O_X0], I[O_XS]
        for j in range(I[N_]):
            W[o_xc + j] = W[o_x0 + j] + dtk * W[o_xs + j]
        crm_term(W, I, W, o_xc, z, 0, out, row, 0)


#: The stage right-hand side :func:`dopri5_interval` and :func:`first_rhs` call; each compiled
#: instance rebinds it (:func:`_instance`).
_rhs = loop_rhs


def dopri5_interval(z, ks, ztmp, tk, t1, span, ctl, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd,
                    rtol, atol, bound, max_steps):
    """Advance ``z`` from ``t_k`` to ``t1`` (``ks[0]`` holds ``dz/dt`` at ``t_k``: first same as last).

    Written once; :func:`_instance` binds ``_rhs`` to what is integrated (``loop_rhs``,
    ``plant_stage``, ``reference_stage``) and compiles that copy.

    ``A .. pplan`` are the constants of :func:`~adaptive_ies.simulation.equations.loop_rhs` (passed
    one by one: unpacking a tuple per interval costs reference counts); ``ctl`` is the step-size
    controller's state, carried from interval to interval. Returns ``(cause, time)``: ``OK`` or
    the divergence cause and the time it was detected (``z`` then holds the last accepted state).
    """
    size = z.shape[0]
    tiny = 1e-12 * max(1.0, span)
    tt = tk
    while tt < t1:
        h = ctl[H]
        last = tt + h >= t1 - 1e-12 * max(1.0, abs(t1))
        hs = t1 - tt if last else h
        dtk = tt - tk
        s0 = _row0()
        for s in range(1, 7):
            # one inlined copy of the combination per stage: with s a constant there, LLVM folds
            # the tableau row into constants and vectorises over the state (s0 + 1, not a literal
            # 1: one compile of _stage serves the six, see _row0)
            if s == 1:
                _stage(s0 + 1, z, ks, ztmp, hs)
            elif s == 2:
                _stage(s0 + 2, z, ks, ztmp, hs)
            elif s == 3:
                _stage(s0 + 3, z, ks, ztmp, hs)
            elif s == 4:
                _stage(s0 + 4, z, ks, ztmp, hs)
            elif s == 5:
                _stage(s0 + 5, z, ks, ztmp, hs)
            else:
                _stage(s0 + 6, z, ks, ztmp, hs)
            _rhs(ztmp, dtk + _C[s] * hs, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, ks, s)
        # FSAL: the 5th-order solution is the state of the last stage (B5 == A[6])
        err = 0.0
        zmax = 0.0
        for i in range(size):
            zn = ztmp[i]
            zo = z[i]
            v = 0.0
            for j in range(7):
                if _E[j] != 0.0:
                    v += _E[j] * ks[j, i]
            sc = atol + rtol * max(abs(zo), abs(zn))
            err += (hs * v / sc) ** 2
            zmax = max(zmax, abs(zn))
        ctl[STEPS] += 1.0
        ctl[GUARD] += 1.0
        en = np.sqrt(err / size)
        bad = not (zmax <= bound and np.isfinite(en))  # also catches NaN
        e = 0.0 if bad else en
        if bad and hs <= 1e-9 * max(1.0, span):
            return BOUND, tt
        if e <= 1.0 and not bad:
            for i in range(size):
                z[i] = ztmp[i]
                ks[0, i] = ks[6, i]
            tt = t1 if last else tt + hs
            # PI control (Hairer's DOPRI5): the previous error damps the step-size oscillation
            # of the stability-limited regime of fast adaptive loops
            fac = 10.0 if e == 0.0 else 1.0 / max(0.1, min(5.0, e ** 0.17 / ctl[FACOLD] ** 0.04 / 0.9))
            if ctl[REJECTED_LAST] != 0.0:
                fac = min(fac, 1.0)
            if not (last and hs < h):  # a shortened step's error says nothing of the controller
                ctl[FACOLD] = max(e, 1e-4)
            ctl[REJECTED_LAST] = 0.0
            # a step shortened to land on the sample says nothing against the longer h
            h = max(h, hs * fac) if last else hs * fac
        else:
            ctl[REJECTED] += 1.0
            ctl[REJECTED_LAST] = 1.0
            h = hs * (0.25 if bad else 1.0 / min(5.0, e ** 0.17 / 0.9))
        ctl[H] = h
        if h < tiny or ctl[GUARD] > max_steps:
            cause = TINY_STEP if ctl[GUARD] <= max_steps else TOO_MANY_STEPS
            ctl[H] = max(h, 1e-6)
            if ctl[GUARD] > max_steps:
                ctl[GUARD] = 0.0
            return cause, tt
    return OK, tt


def first_rhs(z, ks, P, I, F, W, Brd):
    """``ks[0] = dz/dt`` at the start of an interval (``W`` holds its coefficients); bound by :func:`_instance`."""
    A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan = P
    _rhs(z, 0.0, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, ks, _row0())


@inline
def _row0():
    """0, typed as a run-time int64 rather than a literal.

    numba compiles a callee once per distinct argument type, and a literal ``0`` is a type of its
    own: the first right-hand side, the first sample and the first record would each compile a second
    copy of everything below them, and a first run would pay for it. Through this
    function they share the copy the loop uses for every other row and sample.
    """
    return np.int64(0)


def _rebind(fn: Any, **names: Any) -> types.FunctionType:
    """The Python source of ``fn`` (compiled or not) as a plain function, with global ``names`` rebound."""
    py = getattr(fn, "py_func", fn)
    out = rebind(fn, py.__name__ + "_interpreted", **names)
    out.__qualname__ = py.__qualname__  # the name's only change (as before): callers rename it for the cache
    return out


def _instance(fn: Any, rhs: Any, name: str, compiled: Any = inline) -> Any:
    """``fn`` with its ``_rhs`` bound to ``rhs``, compiled by ``compiled`` (None: left as Python)."""
    py = _rebind(fn, _rhs=rhs)
    py.__name__ = py.__qualname__ = f"{fn.__name__}_{name}"  # one cache entry per instance
    return py if compiled is None else compiled(py)


dopri5_loop = _instance(dopri5_interval, loop_rhs, "loop", internal)
dopri5_plant = _instance(dopri5_interval, plant_stage, "plant", jit)
dopri5_reference = _instance(dopri5_interval, reference_stage, "reference", jit)
first_loop = _instance(first_rhs, loop_rhs, "loop", internal)
first_plant = _instance(first_rhs, plant_stage, "plant", jit)
first_reference = _instance(first_rhs, reference_stage, "reference", jit)


@jit
def initial_step(z, f, dt0, rtol, atol):
    """First step size, as Hairer's: ``0.01 ||z|| / ||f||`` in the error norm, within ``[1e-6, 1] dt0``."""
    size = z.shape[0]
    d0 = 0.0
    d1 = 0.0
    for i in range(size):
        sc = atol + rtol * abs(z[i])
        d0 += (z[i] / sc) ** 2
        d1 += (f[i] / sc) ** 2
    d0 = np.sqrt(d0 / size)
    d1 = np.sqrt(d1 / size)
    h = 0.01 * d0 / d1 if (d0 > 1e-5 and d1 > 1e-5) else 1e-3 * dt0
    return min(max(h, 1e-6 * dt0), dt0)


@inline
def start_step_control(ctl, z, f, dt0, rtol, atol):
    """Reset the step-size controller's state ``ctl`` for a fresh integration from ``z`` (slope ``f``)."""
    ctl[H] = initial_step(z, f, dt0, rtol, atol)
    ctl[FACOLD] = 1e-4
    ctl[REJECTED_LAST] = 0.0
    ctl[STEPS] = 0.0
    ctl[REJECTED] = 0.0
    ctl[GUARD] = 0.0


# ------------------------------------------------------------------ the exact step of a linear plant
# A plant without the matched nonlinearity and without d(t) is linear with the input held and the
# exogenous input a ramp over each sample interval, so its state at the next sample is exact:
# x(h) = Phi x0 + Gamma0 f0 + Gamma1 fs, f0 = B u + E w0 + D and fs = E ws, where
# [[Phi, Gamma0, Gamma1], ...] = expm([[A, I, 0], [0, 0, I], [0, 0, 0]] h). The sampled loops
# (adaptive_ies.online.sampled) take this step instead of an adaptive DOPRI5 over the interval.

#: Entries of the plant's step cache (:func:`zoh_size`) before its matrices: ``h``, then the
#: step-size controller's state of the DOPRI5 a nonlinear plant takes instead.
ZOH_HEAD = 7


@jit
def zoh_size(n: int, m: int, k: int) -> int:
    """Length of a plant's step cache: ``[h | DOPRI5 controller (6) | Phi (n n) | Gamma0 B (n m) |
    Gamma0 E (n k) | Gamma1 E (n k) | Gamma0 D (n)]`` (:func:`zoh_coefficients`)."""
    return ZOH_HEAD + n * n + n * m + 2 * n * k + n


@jit
def expm_taylor(M):
    """``exp(M)`` of a small square matrix: scaling by ``2^-s`` until ``||M||_1 <= 1/2``, the Taylor
    polynomial of degree 18 (its remainder below ``1e-22`` there), then ``s`` squarings."""
    size = M.shape[0]
    norm = 0.0
    for j in range(size):
        c = 0.0
        for i in range(size):
            c += abs(M[i, j])
        norm = max(norm, c)
    sq = 0
    while norm > 0.5:
        norm *= 0.5
        sq += 1
    X = M * (0.5 ** sq)  # a power of two: the scaling is exact
    P = np.eye(size)
    T = np.empty((size, size))
    for d in range(18, 0, -1):  # Horner: P = I + X P / d
        for i in range(size):
            for j in range(size):
                v = 0.0
                for c in range(size):
                    v += X[i, c] * P[c, j]
                T[i, j] = v / d
        for i in range(size):
            for j in range(size):
                P[i, j] = T[i, j] + (1.0 if i == j else 0.0)
    for _ in range(sq):
        for i in range(size):
            for j in range(size):
                v = 0.0
                for c in range(size):
                    v += P[i, c] * P[c, j]
                T[i, j] = v
        P[:, :] = T
    return P


@jit
def zoh_coefficients(A, B, E, D, h, Z):
    """The exact step over ``h`` [s] of ``dx/dt = A x + B u + E w + D`` (``u`` held, ``w`` a ramp)
    into the cache ``Z`` (:func:`zoh_size`), ``Z[0] = h``."""
    n, m, k = A.shape[0], B.shape[1], E.shape[1]
    M = np.zeros((3 * n, 3 * n))
    for i in range(n):
        for j in range(n):
            M[i, j] = A[i, j] * h
        M[i, n + i] = h
        M[n + i, 2 * n + i] = h
    X = expm_taylor(M)
    at = ZOH_HEAD
    for i in range(n):
        for j in range(n):
            Z[at + i * n + j] = X[i, j]
    at += n * n
    for i in range(n):  # Gamma0 B, Gamma0 E, Gamma1 E, Gamma0 D
        for a in range(m):
            v = 0.0
            for j in range(n):
                v += X[i, n + j] * B[j, a]
            Z[at + i * m + a] = v
        for c in range(k):
            v0 = 0.0
            v1 = 0.0
            for j in range(n):
                v0 += X[i, n + j] * E[j, c]
                v1 += X[i, 2 * n + j] * E[j, c]
            Z[at + n * m + i * k + c] = v0
            Z[at + n * m + n * k + i * k + c] = v1
        v = 0.0
        for j in range(n):
            v += X[i, n + j] * D[j]
        Z[at + n * m + 2 * n * k + i] = v
    Z[0] = h


@jit
def zoh_step(z, ztmp, Z, W, I):
    """``z`` one cached exact step on (:func:`zoh_coefficients`), ``u``, ``w0`` and ``ws`` read from ``W``."""
    n, m, k = I[N_], I[M_], I[K_]
    o_u, o_w0, o_ws = I[O_U], I[O_W0], I[O_WS]
    at = ZOH_HEAD
    ob, oe = at + n * n, at + n * n + n * m
    o1, od = oe + n * k, oe + 2 * n * k
    for i in range(n):
        v = Z[od + i]
        for j in range(n):
            v += Z[at + i * n + j] * z[j]
        for a in range(m):
            v += Z[ob + i * m + a] * W[o_u + a]
        for c in range(k):
            v += Z[oe + i * k + c] * W[o_w0 + c] + Z[o1 + i * k + c] * W[o_ws + c]
        ztmp[i] = v
    for i in range(n):
        z[i] = ztmp[i]


@internal
def _sample(k, z, sig, Kr, Bm, dm, Em, I, W, target_is_ref):
    """``r``, ``w`` and the metrics' target at sample ``k`` into ``W``.

    Leaves in ``W`` the coefficients of interval ``min(k, N - 2)``: the one integrated next.
    """
    t, xv, xs = sig[0], sig[1], sig[2]
    kk = min(k, t.shape[0] - 2)
    dtk = t[k] - t[kk]
    interval_coefficients(kk, sig, Kr, Bm, dm, Em, W, I)
    o_r, o_r0, o_rs, o_w, o_w0, o_ws, o_tg = I[O_R], I[O_R0], I[O_RS], I[O_W], I[O_W0], I[O_WS], I[O_TG]
    for a in range(I[M_]):
        W[o_r + a] = W[o_r0 + a] + dtk * W[o_rs + a]
    for j in range(I[K_]):
        W[o_w + j] = W[o_w0 + j] + dtk * W[o_ws + j]
    n = I[N_]
    for j in range(n):
        W[o_tg + j] = xv[kk, j] + dtk * xs[kk, j] if target_is_ref else z[n + j]


@inline
def record(k, z, t, plan, I, F, W, acc, keep, ox, oxr, otg, ou, oth, ouc):
    """The input ``u = Theta xi`` at sample ``k`` (time ``t[k]``; the applied one, within the
    actuators' limits), the metrics, and the stored sample if ``keep`` (``ouc``: the command
    before the limits, kept when the inputs are clipped)."""
    n, m = I[N_], I[M_]
    regressor(W, I, plan, z, 0)
    control_input(z, 2 * n, W, I)
    input_hooks(z, W, I, F)
    actuator_limits(W, I, F, z, z.shape[0] - m)
    accumulate(acc, k, t[k], t[k - 1] if k > 0 else t[k], z, 0, W, I)
    if keep:
        o_tg, o_u, o_uc = I[O_TG], I[O_U], I[O_UC]
        for j in range(n):
            ox[k, j] = z[j]
            oxr[k, j] = z[n + j]
            otg[k, j] = W[o_tg + j]
        for a in range(m):
            ou[k, a] = W[o_u + a]
        if F[CLIP] != 0 or F[LAG] != 0:
            for a in range(m):
                ouc[k, a] = W[o_uc + a]
        for c in range(oth.shape[1]):
            oth[k, c] = z[2 * n + c]


def scratch(z0: np.ndarray, I: np.ndarray) -> tuple[np.ndarray, ...]:
    """The work arrays of one :func:`run_continuous` from ``z0``: ``(z, ztmp, ks, W, ctl)``.

    Made by the caller (numpy), not in the compiled driver: its allocations compiled six of
    numba's array constructors into a first compile, which numpy has ready.
    """
    size = z0.shape[0]
    return z0.copy(), np.empty(size), np.empty((7, size)), np.zeros(int(I[W_SIZE])), np.empty(6)


@internal
def run_continuous(sig, P, Kr, Bm, dm, Em, z0, I, F, bound, rtol, atol, max_steps, span, target_is_ref, acc, status,
                   keep, outs, Brd, lim, work):
    """Integrate one closed loop over the grid ``sig[0]`` from ``z0``, streaming its metrics.

    Writes ``acc`` (:func:`~adaptive_ies.simulation.equations.accumulate`) and
    ``status = [cause, steps, rejected, divergence time]``; after a divergence the state is frozen
    and the metrics go on with it, as the numbers of a frozen run. ``lim`` holds the run's
    constants of the work vector from ``O_LO`` on (:func:`~adaptive_ies.simulation.equations.layout`):
    the actuators' lower and upper limits and the law's modifications. ``work``: :func:`scratch`.
    """
    t = sig[0]
    N = t.shape[0]
    size = z0.shape[0]
    plan = P[9]
    ox, oxr, otg, ou, oth, ouc, oex = outs
    z, ztmp, ks, W, ctl = work
    o_lo = I[O_LO]
    for c in range(lim.shape[0]):  # the run's constants: actuator limits and the law's modifications
        W[o_lo + c] = lim[c]
    k0 = _row0()  # not a literal 0 (see _row0)
    _sample(k0, z, sig, Kr, Bm, dm, Em, I, W, target_is_ref)
    if F[LAG] != 0:  # lagged actuators start where the first command puts them, within their limits
        regressor(W, I, plan, z, 0)
        control_input(z, 2 * I[N_], W, I)
        for a in range(I[M_]):
            z[size - I[M_] + a] = min(max(W[I[O_U] + a], W[I[O_LO] + a]), W[I[O_HI] + a])
    record(k0, z, t, plan, I, F, W, acc, keep, ox, oxr, otg, ou, oth, ouc)
    law_sample(k0, t[0], z, I, F, W, keep, oex)  # the laws' work at the samples (their flags decide)
    A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan = P
    first_loop(z, ks, P, I, F, W, Brd)
    start_step_control(ctl, z, ks[0], t[1] - t[0], rtol, atol)
    active = True
    status[0] = OK
    status[3] = np.nan
    for k in range(N - 1):
        if active:
            cause, when = dopri5_loop(z, ks, ztmp, t[k], t[k + 1], span, ctl, A, B, E, D, BrTh, Am, G, mask, sigma,
                                      plan, pplan, I, F, W, Brd, rtol, atol, bound, max_steps)
            if cause != OK:
                active = False
                status[0] = cause
                status[3] = when
        _sample(k + 1, z, sig, Kr, Bm, dm, Em, I, W, target_is_ref)
        record(k + 1, z, t, plan, I, F, W, acc, keep, ox, oxr, otg, ou, oth, ouc)
        if law_sample(k + 1, t[k + 1], z, I, F, W, keep, oex) and active:
            first_loop(z, ks, P, I, F, W, Brd)  # the slope changed with the stack or the held estimate
    status[1] = ctl[STEPS]
    status[2] = ctl[REJECTED]


#: The flags a compiled driver is specialised for, in the order they end its ``layout_key``: the
#: loop's own, then one per registered law (:mod:`adaptive_ies.laws.registry`). Build a key with
#: :func:`driver_key`, by name.
DRIVER_FLAGS = ("same_basis", "has_nl", "leaky", "clip", "emod", "deadzone", "proj", "crm", "aug", "lag") + LAW_NAMES
#: The features a driver can leave off, and the compiled functions their stubs replace.
_MOD_STUBS = {"proj": ("project_blocks",), "aug": ("augmented_rhs",), "crm": ("crm_term",), "lag": ("lag_rhs",),
              "deadzone": ("dead_zone_scale",)}


def driver_key(**on: bool) -> tuple[int, ...]:
    """The flags' end of a compiled driver's ``layout_key``, in the order of :data:`DRIVER_FLAGS`, from
    keywords by name (every flag must be given: a missing or unknown one is a TypeError, not a
    silently shifted key)."""
    if set(on) != set(DRIVER_FLAGS):
        missing, unknown = set(DRIVER_FLAGS) - set(on), set(on) - set(DRIVER_FLAGS)
        raise TypeError(f"driver_key: missing {sorted(missing)}, unknown {sorted(unknown)}")
    return tuple(int(bool(on[name])) for name in DRIVER_FLAGS)


def compiled_driver(layout_key: tuple[int, ...], plans: tuple[tuple[int, ...], tuple[int, ...]] = ((), ())
                    ) -> Callable[..., None]:
    """:func:`run_continuous` compiled for one problem size (releasing the GIL), cached per size.

    ``layout_key`` is the layout ``I`` and, last, the flags of :data:`DRIVER_FLAGS`: plant and
    controller share the basis, some plant has a nonlinearity, some controller has
    sigma-modification, the inputs are clipped to actuator limits, and the law's modifications
    (e-modification, dead-zone, projection, closed-loop reference model, augmented error) some run
    uses. ``plans`` are the controller's and the plant's basis plans, flattened: constants too, so
    the features fold. ``I`` is then a constant of the compiled code: LLVM knows every size and
    offset, unrolls the small loops of the equations and keeps their reference counts out of the
    innermost loop (sizes read at run time would leave every loop and branch in it). Every function it
    calls is an ``internal`` layer (:func:`_driver_variant`), inlined with LLVM's
    ``alwaysinline``: the first driver of a process compiles them, a new size its own top only;
    numba's disk cache keeps both.

    Within :func:`priming`, a stand-in that compiles one share of the driver's layers and runs
    nothing.
    """
    return _compiled_driver(layout_key, plans, _PRIMING[0])  # the share, "probe" or None


#: The share of the layers :func:`compiled_driver`'s stand-ins compile (:func:`priming`), or None,
#: and whether every driver they met was in numba's disk cache.
_PRIMING: list[Any] = [None, True]


class Priming:
    """What the stand-ins within :func:`priming` found: ``cached`` is True when every driver they
    met was in numba's disk cache already (they loaded it then, and primed nothing)."""

    def __init__(self) -> None:
        self.cached = True


@contextlib.contextmanager
def priming(share: str | None) -> Iterator[Priming]:
    """Within: the drivers :func:`compiled_driver` hands out compile one share of their layers,
    with the argument types :func:`run_continuous` gives them, into numba's disk cache, and run
    nothing. A driver numba's cache holds already is loaded instead, and nothing primed.

    ``share`` is ``"rhs"`` (everything that inlines the loop's right-hand side: the first slope and
    the step, the larger share of a first compile), ``"rest"`` (the samples, the input, the
    record and the step-size controller's start) or None (only load what is cached:
    the yielded :class:`Priming` says whether all was). Two processes that prime the two shares
    side by side, then one compiles the driver, which loads both from the cache: the first run's
    compile shared between two cores (``studies.reproduce.warm_up``).
    """
    if share is not None and share not in _SHARES:
        raise ValueError(f"priming: share must be one of {', '.join(_SHARES)} or None, got {share!r}")
    found = Priming()
    _PRIMING[0], _PRIMING[1] = share or "probe", found
    try:
        yield found
    finally:
        _PRIMING[0], _PRIMING[1] = None, True


def _prime_rhs(sig, P, Kr, Bm, dm, Em, z0, I, F, bound, rtol, atol, max_steps, span, target_is_ref, acc, status,
               keep, outs, Brd, lim, work):
    """:func:`run_continuous`'s calls of the layers over the loop's right-hand side (the first slope
    and the step), with the same argument types, and nothing else (written as there: change one,
    change both; ``tests/test_deferred.py`` holds them to it)."""
    t = sig[0]
    z, ztmp, ks, W, ctl = work
    first_loop(z, ks, P, I, F, W, Brd)
    A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan = P
    for k in range(t.shape[0] - 1):
        dopri5_loop(z, ks, ztmp, t[k], t[k + 1], span, ctl, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F,
                    W, Brd, rtol, atol, bound, max_steps)


def _prime_rest(sig, P, Kr, Bm, dm, Em, z0, I, F, bound, rtol, atol, max_steps, span, target_is_ref, acc, status,
                keep, outs, Brd, lim, work):
    """:func:`run_continuous`'s calls of its other layers (samples, input, record, step-size
    controller's start), with the same argument types (as there)."""
    t = sig[0]
    plan = P[9]
    ox, oxr, otg, ou, oth, ouc, oex = outs
    z, _, ks, W, ctl = work
    k0 = _row0()
    _sample(k0, z, sig, Kr, Bm, dm, Em, I, W, target_is_ref)
    regressor(W, I, plan, z, 0)
    control_input(z, 2 * I[N_], W, I)
    record(k0, z, t, plan, I, F, W, acc, keep, ox, oxr, otg, ou, oth, ouc)
    law_sample(k0, t[0], z, I, F, W, keep, oex)
    start_step_control(ctl, z, ks[0], t[1] - t[0], rtol, atol)


_SHARES = {"rhs": _prime_rhs, "rest": _prime_rest}


@functools.cache
def _compiled_driver(layout_key: tuple[int, ...], plans: tuple[tuple[int, ...], tuple[int, ...]], share: str | None
                     ) -> Callable[..., None]:
    """:func:`compiled_driver`, cached per size (and per share of :func:`priming`)."""
    nf = len(DRIVER_FLAGS)
    Ic = np.array(layout_key[:-nf], dtype=np.int64)
    f = dict(zip(DRIVER_FLAGS, (bool(v) for v in layout_key[-nf:])))
    # every run adapts here (a fixed controller has G = 0 and sigma = 0, so its terms add exact
    # zeros), and the flags are constants: a branch on a run-time flag stays in the innermost loop
    # and keeps LLVM from folding the features a run does not use
    Fc = flags(adaptive=True, has_d=False, **f)
    plan_c = np.array(plans[0], dtype=np.int64).reshape(-1, PLAN_WIDTH)
    pplan_c = np.array(plans[1], dtype=np.int64).reshape(-1, PLAN_WIDTH)

    def run_one(sig, P, Kr, Bm, dm, Em, z0, I, F, bound, rtol, atol, max_steps, span, target_is_ref, acc, status,
                keep, outs, Brd, lim, work):
        Pc = (P[0], P[1], P[2], P[3], P[4], P[5], P[6], P[7], P[8], plan_c, pplan_c)
        run_continuous(sig, Pc, Kr, Bm, dm, Em, z0, Ic, Fc, bound, rtol, atol, max_steps, span, target_is_ref, acc,
                       status, keep, outs, Brd, lim, work)

    # the closure's constants (Ic, Fc, the plans) key its cache entry; run_continuous is the
    # variant without the features this driver's flags leave off
    variant, shares = _driver_variant(_features_off(f))
    if share is not None:
        if share in shares:
            run_share = _rebind(run_one, run_continuous=shares[share])
            run_share.__name__ = run_share.__qualname__ = f"run_one_{share}"
            stand_in = deferred_jit(run_share)
        driver = _compiled_driver(layout_key, plans, None).compiled

        def prime(*args: Any) -> None:
            argtypes = tuple(load_numba().typeof(a) for a in (*args, scratch(args[6], Ic)))
            if load_cached(driver, argtypes):  # a warm cache has the driver itself: loaded, prime nothing
                return
            _PRIMING[1].cached = False
            if share in shares:
                stand_in.compile(argtypes)

        return prime
    run_one = _rebind(run_one, run_continuous=variant)
    run_one.__name__ = run_one.__qualname__ = "run_one"
    compiled = driver_jit(cache=True, nogil=True, no_cfunc_wrapper=True)(run_one)

    def run(sig, P, Kr, Bm, dm, Em, z0, I, F, bound, rtol, atol, max_steps, span, target_is_ref, acc, status, keep,
            outs, Brd, lim):
        compiled(sig, P, Kr, Bm, dm, Em, z0, I, F, bound, rtol, atol, max_steps, span, target_is_ref, acc, status,
                 keep, outs, Brd, lim, scratch(z0, Ic))

    run.compiled = compiled  # type: ignore[attr-defined]
    return run


# ------------------------------------------------------------------ drivers without unused features
# A feature a driver's constant flags leave off is still compiled into it (numba does not prune
# branches on a constant array's values), and the added laws cost most: the history stack's
# sample-time work is the largest part of a first compile. So each driver runs a
# variant of the same source in which the functions of the features it leaves off are rebound to
# stubs that do nothing: the equations stay written once, and a driver compiles only what it uses.

@inline
def _stub3(a, b, c):
    """Stands in for an equation of a feature the driver leaves off (never reached: its flag is 0)."""
    return None


@inline
def _stub4(a, b, c, d):
    """As :func:`_stub3`, four arguments."""
    return None


@inline
def _stub6(a, b, c, d, e, f):
    """As :func:`_stub3`, six arguments."""
    return None


@inline
def _stub7(a, b, c, d, e, f, g):
    """As :func:`_stub3`, seven arguments."""
    return None


@inline
def _stub9(a, b, c, d, e, f, g, h, i):
    """As :func:`_stub3`, nine arguments."""
    return None


@inline
def _stub_false(k, t, z, I, F, W, keep, oex):
    """Stands in for the sample-time work of the added laws (no law to update: the slope is unchanged)."""
    return False


#: the stubs by number of arguments
_STUBS = {3: _stub3, 4: _stub4, 6: _stub6, 7: _stub7, 9: _stub9}


@inline
def _stub_one(W, I, F):
    """Stands in for the dead-zone's factor (no dead-zone: 1)."""
    return 1.0


def _features_off(f: dict[str, bool]) -> tuple[str, ...]:
    """The features a driver with flags ``f`` leaves off (names of :func:`_driver_variant`): each
    registered law and each stubbed modification it has not, and ``"laws"`` (their sample-time
    work) when it has no law that acts at the samples."""
    # a law without stubs has no variant of its own (its hooks are dead code where its flag is 0)
    off = [law.name for law in LAWS if law.stubs and not f[law.name]] + [name for name in _MOD_STUBS if not f[name]]
    if not any(f[law.name] for law in LAWS if law.samples):
        off.append("laws")
    return tuple(off)


def _stub_for(name: str, law: Any = None) -> Any:
    """The stub of the compiled function ``name`` (of the equations, the laws' sample-time work, or
    one the hooks of ``law`` call, as their module holds it): one with its number of arguments,
    returning what a feature left off gives."""
    special = {"dead_zone_scale": _stub_one, "law_sample": _stub_false}
    if name in special:
        return special[name]
    # a law's stubbed function is a global of its hooks' module (where the rebinding reaches it)
    fn = next((g[name] for g in (getattr(h, "py_func", h).__globals__ for h in getattr(law, "hooks", {}).values())
               if name in g), None)
    fn = fn or getattr(_equations, name, None) or getattr(_laws, name)
    arity = getattr(fn, "py_func", fn).__code__.co_argcount
    return _STUBS[arity]


@functools.cache
def _driver_variant(off: tuple[str, ...]) -> tuple[Any, dict[str, Any]]:
    """:func:`run_continuous` with the equations of the features ``off`` rebound to stubs, and the
    shares of :func:`priming` over the same layers.

    Every compiled function it calls, down to the equations, is a copy compiled as an
    ``internal`` layer (:func:`_layers`): no CPython wrapper, and no optimisation or machine code
    of its own, which the driver's inlining would throw away.
    """
    stubbed = {**{law.name: law.stubs for law in LAWS}, **_MOD_STUBS, "laws": ("law_sample",)}
    declared = {law.name: law for law in LAWS}
    names: dict[str, Any] = {}
    for feature in off:
        names.update({name: _stub_for(name, declared.get(feature)) for name in stubbed[feature]})
    tag, memo = "_".join(("without",) + off), {}
    return (_layers(run_continuous, names, tag, memo)[0],
            {share: _layers(fn, names, tag, memo)[0] for share, fn in _SHARES.items()})


#: Layers no stub reaches, shared by every variant: ``id(original) -> copy``.
_SHARED: dict[int, Any] = {}


def _layers(fn: Any, names: dict[str, Any], tag: str, memo: dict[int, tuple[Any, bool]]) -> tuple[Any, bool]:
    """``fn`` as an ``internal`` layer, and whether a stub of ``names`` reaches it.

    The copy's globals ``names`` are rebound and every compiled function of this package it calls
    is copied the same way (``memo``: the copies made for this variant, by id of the original). A
    copy that some stub reaches is named ``<name>_<tag>``; the others ``<name>_layer``, one for all
    variants (:data:`_SHARED`): one compile, and one cache entry, each.
    """
    if id(fn) in memo:
        return memo[id(fn)]
    py = getattr(fn, "py_func", fn)
    glb = py.__globals__
    rebound, stubbed = {}, False
    for name in py.__code__.co_names:
        stubbed = stubbed or name in names
        g = names.get(name, glb.get(name))
        if is_jitted(g) and g.py_func.__module__.startswith("adaptive_ies.") \
                and g.targetoptions.get("inline") != "always":  # numba inlines those itself
            rebound[name], below = _layers(g, names, tag, memo)
            stubbed = stubbed or below
    if not stubbed and id(fn) in _SHARED:
        memo[id(fn)] = (_SHARED[id(fn)], False)
        return memo[id(fn)]
    copy = _rebind(fn, **rebound)
    copy.__name__ = copy.__qualname__ = f"{py.__name__}_{tag if stubbed else 'layer'}"  # its cache entry
    compiled = internal(copy)
    if not stubbed:
        _SHARED[id(fn)] = compiled
    memo[id(fn)] = (compiled, stubbed)
    return memo[id(fn)]


# ---------------------------------------------------------------------------- interpreted drivers
class Hooks:
    """The Python-side pieces of a loop, evaluated before each right-hand side (``engine="python"``).

    Parameters
    ----------
    x_ref, u_ref, w : Signal
        References and exogenous inputs (sampled or functions of time).
    K_r, B_m, d_m, E_m : ndarray
        The run's command gain and reference-model input, drift and exogenous response.
    basis, plant_basis : Basis
        Controller and plant bases; features of kind ``EXTERNAL`` in the plans are evaluated here.
    plan, pplan : ndarray
        Their plans.
    disturbance : callable or None
        ``d(t)`` (m,), entering as ``B_r d``.
    Br : ndarray
        Nominal input matrix.
    t : ndarray
        The sample grid [s].
    I : ndarray
        The run's int layout vector.
    """

    def __init__(self, x_ref: Any, u_ref: Any, w: Any, K_r: np.ndarray, B_m: np.ndarray, d_m: np.ndarray,
                 E_m: np.ndarray, basis: Any, plant_basis: Any, plan: np.ndarray, pplan: np.ndarray,
                 disturbance: Callable[[float], Any] | None, Br: np.ndarray, t: np.ndarray, I: np.ndarray):
        self.x_ref, self.u_ref, self.w = x_ref, u_ref, w
        self.K_r, self.B_m, self.d_m, self.E_m = K_r, B_m, d_m, E_m
        self.basis, self.plant_basis = basis, plant_basis
        self.ext = plan[:, 0] == EXTERNAL
        self.pext = pplan[:, 0] == EXTERNAL
        self.disturbance, self.Br, self.t, self.I = disturbance, Br, t, I
        self.k, self.tk = 0, float(t[0])
        self.n, self.m = K_r.shape[1], K_r.shape[0]

    def command(self, t: float, W: np.ndarray) -> None:
        """Exact ``r``, forcing and ``w`` at ``t`` into the interval block of ``W`` (slopes zero)."""
        I, k = self.I, min(self.k, self.t.size - 2)
        n, m, kw = self.n, self.m, int(I[K_])
        if kw:
            W[I[O_W0]:I[O_W0] + kw] = self.w.at(t, k)
            W[I[O_WS]:I[O_WS] + kw] = 0.0
        command(self.K_r, self.x_ref.at(t, k), 0, self.u_ref.at(t, k), 0, W, I[O_R0])
        forcing(self.B_m, self.d_m, self.E_m, W, I[O_R0], I[O_W0], I[O_F0])
        W[I[O_RS]:I[O_RS] + m] = 0.0
        W[I[O_FS]:I[O_FS] + n] = 0.0

    def features(self, t: float, z: np.ndarray, W: np.ndarray) -> None:
        """Evaluate the EXTERNAL features of both bases at ``(x, t)`` into ``xi`` and ``phi_p`` of ``W``."""
        x = z[None, :self.n]
        if self.ext.any():
            at = int(self.I[O_XI]) + self.m
            blk = W[at:at + self.ext.size]
            blk[self.ext] = self.basis(x, t)[0][self.ext]
        if self.pext.any():
            at = int(self.I[O_PHIP])
            blk = W[at:at + self.pext.size]
            blk[self.pext] = self.plant_basis(x, t)[0][self.pext]

    def disturbance_at(self, t: float, Brd: np.ndarray) -> None:
        """``B_r d(t)`` into ``Brd``."""
        d = np.asarray(self.disturbance(t), dtype=float).reshape(self.m)
        Brd[:] = self.Br @ d


class Interpreted:
    """The drivers run by CPython with ``hooks`` evaluated before each right-hand side.

    The drivers' own source is reused with names rebound (:func:`_rebind`): the sample, the
    first and the per-stage right-hand side become exact evaluations at the stage time; the
    equations they call stay compiled.

    Attributes
    ----------
    run : callable
        :func:`run_continuous` with the same arguments.
    rhs : callable
        ``rhs(what, z, dtk, P, I, F, W, Brd, out, row)`` at ``hooks.tk + dtk``.
    sample : callable
        ``sample(k, z, sig, Kr, Bm, dm, Em, I, W, target_is_ref)`` as :func:`_sample`.
    """

    def __init__(self, hooks: Hooks):
        self.hooks = hooks
        n = hooks.n

        def rhs(what, z, dtk, P, I, F, W, Brd, out, row):
            t = hooks.tk + dtk
            hooks.command(t, W)
            hooks.features(t, z, W)
            if hooks.disturbance is not None:
                hooks.disturbance_at(t, Brd)
            _compiled_rhs(what, z, 0.0, P, I, F, W, Brd, out, row)

        def stage_rhs(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row):
            rhs(LOOP, z, dtk, (A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan), I, F, W, Brd, out, row)

        def first(z, ks, P, I, F, W, Brd):
            rhs(LOOP, z, 0.0, P, I, F, W, Brd, ks, 0)

        def sample(k, z, sig, Kr, Bm, dm, Em, I, W, target_is_ref):
            t = sig[0]
            hooks.k = min(k, t.size - 2)
            hooks.tk = float(t[hooks.k])
            tt = float(t[k])
            hooks.command(tt, W)
            hooks.features(tt, z, W)
            m, kw = hooks.m, int(I[K_])
            W[I[O_R]:I[O_R] + m] = W[I[O_R0]:I[O_R0] + m]
            W[I[O_W]:I[O_W] + kw] = W[I[O_W0]:I[O_W0] + kw]
            W[I[O_TG]:I[O_TG] + n] = hooks.x_ref.at(tt, hooks.k) if target_is_ref else z[n:2 * n]

        self.rhs, self.sample = rhs, sample
        step = _instance(dopri5_interval, stage_rhs, "interpreted", None)
        run = _rebind(run_continuous, _sample=sample, first_loop=first, dopri5_loop=step)

        def run_with_scratch(*args: Any) -> None:
            run(*args, scratch(args[6], args[7]))

        self.run = run_with_scratch


@jit
def _compiled_rhs(what, z, dtk, P, I, F, W, Brd, out, row):
    """The stage right-hand side of ``what`` with the constants as a tuple (for the interpreted drivers)."""
    A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan = P
    if what == LOOP:
        loop_rhs(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row)
    elif what == PLANT:
        plant_stage(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row)
    else:
        reference_stage(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row)
