"""Concurrent learning (Chowdhary & Johnson) declared as a law of the loop, with its equations.

* Between the samples: the concurrent term of ``dTheta/dt`` (hook ``"adaptation"``,
  :func:`concurrent_rhs_at`, added by the direct MRAC's adaptation law before projection) and the
  nominal model's integral ``s`` (hook ``"rhs"``, :func:`nominal_integral_rhs_at`).
* In the online controller (hooks ``"online_interval"``, ``"online_adapt"``, ``"online_sample"``,
  ``"online_fault"``): ``s`` over each good interval by the trapezoid rule, the concurrent term's
  exact flow over the interval (:func:`cl_flow_at`), the accepted measurement offered to the stack,
  and the derivative window restarted after a gap or a fault.
* At the samples (hook ``"sample"``, :func:`cl_sample_at`): the sample ``(t, x - s, xi)`` enters a
  ring of the last ``window`` samples; the Savitzky-Golay derivative of ``x - s`` at the ring's
  centre (``s`` the integral of the nominal model, so the derivative is the model error
  ``dx/dt - (A_r x + B_r u + D_r + E_r w)``, smooth where ``u`` jumps) gives the target of that
  centre sample, ``y = B_r^+ ((A_m - A_r) x + B_m r + d_m - D_r + (E_m - E_r) w - ds/dt)``
  (``Theta* xi`` exactly when ``B = B_r``), which is offered with its regressor to the history
  stack of :func:`adaptive_ies.control.concurrent.stack_update` (recorded when new enough, swapped
  in where it raises the minimum singular value). The stack holds the adapted columns of ``xi``
  only (``xi_a``) and ``y`` less the fixed columns' part. When it changes, its moments ``G``, ``H``
  (what the right-hand side uses), rank, minimum singular value and the eigen-decomposition of
  ``G`` (the sampled law's exact flow, :func:`cl_flow_at`) are refreshed; the stack's rank,
  minimum singular value and size are the continuous loop's outputs.

The history stack's storage is an array ``D`` from offset ``do`` (the work vector's block of
:data:`STORAGE` in the continuous loop, a block of the state vector in the online controller, so
it is checkpointed). Its design is :mod:`adaptive_ies.control.concurrent`. Sizes: the history
stack's length ``P``, the derivative window ``win`` and the adapted columns ``qa``. Every slot is
read as ``I[lb + ...]`` (``lb``: the law's first slot of ``I``; :func:`adaptive_ies.laws.base.law_slots`).
"""

from __future__ import annotations

import math
from typing import Any

from .._lazy import njit

from ..control.concurrent import (ConcurrentSettings, stack_min_singular_value, stack_moments, stack_rank,
                                  stack_update, sym_eigh)
from .base import Block, Dims, Law, law_slots, total
from .core import ADAPTIVE, K_, M_, N_, O_U, O_W, O_W0, O_X0, O_XI, P_, Q_

__all__ = ["CONCURRENT", "STORAGE", "COUNTERS", "SCALARS", "SLOTS", "RING_COUNT", "COUNT", "RANK", "MIN_SV",
           "cl_blocks_at", "concurrent_rhs_at", "concurrent_adaptation_at", "nominal_integral_rhs_at", "cl_sample_at",
           "cl_flow_at"]

jit = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)

#: the counters at the start of the storage, by name
COUNTERS = ("ring_count", "count", "last_row", "rank", "min_sv", "changed")
#: the scalars of the constant block ``scalars`` (ConcurrentLaw.packed's order): the concurrent
#: term's gain, the recording threshold and the rank tolerance
SCALARS = ("gain", "record_threshold", "rank_rtol")
#: The history stack's storage (the continuous loop's work vector, the online controller's state):
#: six counters (points in the ring, points in the stack, the last recorded row, rank, minimum
#: singular value, changed at the last sample), the ring of the last ``win`` samples ``(t, x - s,
#: xi)``, the stack's regressors ``Z`` and targets ``Y``, the last recorded regressor, the moments
#: ``G``, ``H``, the eigen-solver's matrix and work, its eigenvalues, the offered sample's ``xi_a``
#: and ``y``, the Savitzky-Golay derivative, and ``G``'s eigen-decomposition ``lam``, ``V``.
STORAGE = (
    Block("counters", lambda d: len(COUNTERS)),
    Block("ring", lambda d: d["win"] * (1 + d["n"] + d["q"])),
    Block("Z", lambda d: d["P"] * d["qa"]),
    Block("Y", lambda d: d["P"] * d["m"]),
    Block("last", lambda d: d["qa"]),
    Block("G", lambda d: d["qa"] * d["qa"]),
    Block("H", lambda d: d["m"] * d["qa"]),
    Block("Gs", lambda d: d["qa"] * d["qa"]),
    Block("work", lambda d: 3 * d["qa"] * d["qa"]),
    Block("eig", lambda d: d["qa"]),
    Block("xa", lambda d: d["qa"]),
    Block("ya", lambda d: d["m"]),
    Block("ds", lambda d: d["n"]),
    Block("lam", lambda d: d["qa"]),
    Block("V", lambda d: d["qa"] * d["qa"]),
)

SIZES = ("P", "win", "qa")
STATES = (Block("s", lambda d: d["n"]),)  # the nominal model's integral
#: its run constants (ConcurrentLaw.packed): the scalars; Savitzky-Golay coefficients; adapted
#: columns; the target maps; the nominal model (A_r, B_r, D_r, E_r)
CONSTANTS = (
    Block("scalars", lambda d: len(SCALARS)),
    Block("sg", lambda d: d["win"]),
    Block("ix", lambda d: d["qa"]),
    Block("TX", lambda d: d["m"] * d["n"]),
    Block("TR", lambda d: d["m"] * d["m"]),
    Block("TC", lambda d: d["m"]),
    Block("TW", lambda d: d["m"] * d["k"]),
    Block("BP", lambda d: d["m"] * d["n"]),
    Block("A_r", lambda d: d["n"] * d["n"]),
    Block("B_r", lambda d: d["n"] * d["m"]),
    Block("D_r", lambda d: d["n"]),
    Block("E_r", lambda d: d["n"] * d["k"]),
)
#: its slots of ``I`` relative to its first (``lb``)
SLOTS = law_slots(SIZES, STATES, CONSTANTS, STORAGE)
_Z, _OUT, _STORE = SLOTS.z, SLOTS.out, SLOTS.store
_P, _WIN, _QA = (SLOTS.size[name] for name in SIZES)
(_CG, _CSG, _CIX, _CTX, _CTR, _CTC, _CTW, _CBP, _CAR, _CBR, _CDR, _CER) = (SLOTS.const[b.name] for b in CONSTANTS)
(_RING, _ZS, _YS, _LAST, _GM, _HM, _GS, _WORK, _EIG, _XA, _YA, _DS, _LAM, _V) = (
    SLOTS.storage[name] for name in ("ring", "Z", "Y", "last", "G", "H", "Gs", "work", "eig", "xa", "ya", "ds", "lam", "V"))
_GAIN, _REC, _RTOL = (SCALARS.index(name) for name in ("gain", "record_threshold", "rank_rtol"))
#: the counters' positions at the start of the storage
RING_COUNT, COUNT, LAST_ROW, RANK, MIN_SV, CHANGED = (
    COUNTERS.index(name) for name in ("ring_count", "count", "last_row", "rank", "min_sv", "changed"))


@jit
def cl_blocks_at(I, lb):
    """Offsets of the history stack's storage, relative to its start (its storage in ``W`` at ``I[lb + store]``, or its online block):
    ``(ring, Z, Y, last, G, H, Gs, work, eig, xa, ya, ds, lam, V)``. Before them six counters: points
    in the ring, points in the stack, the last recorded row, the stack's rank, its minimum singular
    value and whether it changed at the last sample."""
    return (I[lb + _RING], I[lb + _ZS], I[lb + _YS], I[lb + _LAST], I[lb + _GM], I[lb + _HM], I[lb + _GS],
            I[lb + _WORK], I[lb + _EIG], I[lb + _XA], I[lb + _YA], I[lb + _DS], I[lb + _LAM], I[lb + _V])


@jit
def concurrent_rhs_at(th, tho, W, I, out, row, o0, lb):
    """The concurrent-learning term (Chowdhary & Johnson) added to ``dTheta/dt`` in ``out[row, o0:]``:
    ``-Gamma_c sum_j (Theta xi_j - y_j) xi_j^T = -Gamma_c (Theta_a G - H)`` on the adapted columns,
    with the history stack's moments ``G = sum xi_j xi_j^T``, ``H = sum y_j xi_j^T`` (in ``W``,
    refreshed when the stack changes, :mod:`adaptive_ies.simulation.laws`)."""
    m, q, qa = I[M_], I[Q_], I[lb + _QA]
    o_ix, d0 = I[lb + _CIX], I[lb + _STORE]
    blk = cl_blocks_at(I, lb)
    gm, hm = d0 + blk[4], d0 + blk[5]
    gain = W[I[lb + _CG] + _GAIN]
    for a in range(m):
        for kk in range(qa):
            acc = -W[hm + a * qa + kk]
            for ll in range(qa):
                acc += th[tho + a * q + int(W[o_ix + ll])] * W[gm + ll * qa + kk]
            out[row, o0 + a * q + int(W[o_ix + kk])] -= gain * acc


@jit
def concurrent_adaptation_at(th, tho, W, I, F, out, row, o0, lb):
    """:func:`concurrent_rhs_at` at the loop's hook point ``"adaptation"`` (the direct MRAC's law,
    before projection). Nine arguments: a driver without the law rebinds this name to the stub
    table's stub of that arity (``stubs``)."""
    concurrent_rhs_at(th, tho, W, I, out, row, o0, lb)


@jit
def nominal_integral_rhs_at(W, I, out, row, zs, lb):
    """``ds/dt = A_r x + B_r u + D_r + E_r w`` (the nominal model, ``u`` applied) into ``out[row, zs:]``.

    ``x - s`` then has the model error ``dx/dt - (A_r x + B_r u + D_r + E_r w)`` as its
    derivative, smooth where ``u`` jumps: concurrent learning smooths it to estimate the model
    error at recorded points. ``x`` is read from ``xi`` in ``W``.
    """
    n, m, p, k = I[N_], I[M_], I[P_], I[K_]
    o_ar, o_br, o_dr, o_er, o_u, o_w = I[lb + _CAR], I[lb + _CBR], I[lb + _CDR], I[lb + _CER], I[O_U], I[O_W]
    ox = I[O_XI] + m + p
    for i in range(n):
        s = W[o_dr + i]
        for j in range(n):
            s += W[o_ar + i * n + j] * W[ox + j]
        for a in range(m):
            s += W[o_br + i * m + a] * W[o_u + a]
        for j in range(k):
            s += W[o_er + i * k + j] * W[o_w + j]
        out[row, zs + i] = s


@njit(cache=True)
def cl_sample_at(t, x, s, so, xi, xio, th, tho, I, W, D, do, lb):
    """Offer the sample at time ``t`` to the history stack; True when the stack changed.

    ``x`` (n) the state, ``s[so:]`` the nominal model's integral, ``xi[xio:]`` the regressor at
    ``t``, ``Theta = th[tho:]``; constants from ``W``, storage ``D[do:]``.
    """
    n, m, p, k, q = I[N_], I[M_], I[P_], I[K_], I[Q_]
    P, win, qa = I[lb + _P], I[lb + _WIN], I[lb + _QA]
    ring, zs, ys, last, gm, hm, gs, work, eig, xa, ya, ds, lam, V = cl_blocks_at(I, lb)
    width = 1 + n + q
    cnt = int(D[do + RING_COUNT])
    row = do + ring + (cnt % win) * width
    D[row] = t
    for i in range(n):
        D[row + 1 + i] = x[i] - s[so + i]
    for c in range(q):
        D[row + 1 + n + c] = xi[xio + c]
    cnt += 1
    D[do + RING_COUNT] = cnt
    D[do + CHANGED] = 0.0
    if cnt < win:
        return False
    head = cnt % win  # the oldest sample's row
    t_old = D[do + ring + head * width]
    dt = (t - t_old) / (win - 1)
    if not dt > 0.0:
        return False
    o_sg = I[lb + _CSG]
    for i in range(n):  # Savitzky-Golay derivative at the window's centre (coefficients for a unit step)
        acc = 0.0
        for j in range(win):
            acc += W[o_sg + j] * D[do + ring + ((head + j) % win) * width + 1 + i]
        D[do + ds + i] = acc / dt
    c0 = do + ring + ((head + (win - 1) // 2) % win) * width + 1 + n  # the centre sample's xi
    o_tx, o_tr, o_tc, o_tw, o_bp, o_ix = I[lb + _CTX], I[lb + _CTR], I[lb + _CTC], I[lb + _CTW], I[lb + _CBP], I[lb + _CIX]
    for ll in range(qa):
        D[do + xa + ll] = D[c0 + int(W[o_ix + ll])]
    for a in range(m):
        y = W[o_tc + a]
        for j in range(n):
            y += W[o_tx + a * n + j] * D[c0 + m + p + j] - W[o_bp + a * n + j] * D[do + ds + j]
        for b in range(m):
            y += W[o_tr + a * m + b] * D[c0 + b]
        for j in range(k):
            y += W[o_tw + a * k + j] * D[c0 + m + p + n + 1 + j]
        for c in range(q):  # less the fixed columns' part
            y -= th[tho + a * q + c] * D[c0 + c]
        for ll in range(qa):
            y += th[tho + a * q + int(W[o_ix + ll])] * D[do + xa + ll]
        D[do + ya + a] = y
    o_g = I[lb + _CG]
    code = stack_update(D[do + zs:do + zs + P * qa], D[do + ys:do + ys + P * m], D[do + COUNT:do + COUNT + 2],
                        D[do + last:do + last + qa], D[do + xa:do + xa + qa], D[do + ya:do + ya + m],
                        W[o_g + _REC], W[o_g + _RTOL], D[do + gs:do + gs + qa * qa],
                        D[do + work:do + work + 3 * qa * qa], D[do + eig:do + eig + qa])
    if code == 0:
        return False
    count = int(D[do + COUNT])
    Zs, Gs, wk, eg = D[do + zs:do + zs + P * qa], D[do + gs:do + gs + qa * qa], D[do + work:do + work + 3 * qa * qa], \
        D[do + eig:do + eig + qa]
    stack_moments(Zs, D[do + ys:do + ys + P * m], count, qa, D[do + gm:do + gm + qa * qa], D[do + hm:do + hm + m * qa])
    D[do + RANK] = stack_rank(Zs, count, qa, W[o_g + _RTOL], Gs, wk, eg)
    D[do + MIN_SV] = stack_min_singular_value(Zs, count, qa, Gs, wk, eg)
    sym_eigh(D[do + gm:do + gm + qa * qa], qa, wk, D[do + lam:do + lam + qa], D[do + V:do + V + qa * qa])
    D[do + CHANGED] = 1.0
    return True


@njit(cache=True)
def cl_flow_at(th, tho, dt, I, W, D, do, lb):
    """The concurrent term's exact flow over ``dt`` with the stack fixed (the sampled law).

    ``dTheta_a/dt = -Gamma_c (Theta_a G - H)`` is linear: in the eigenbasis ``G = V diag(lam) V^T``
    each column of ``T = Theta_a V`` decays to ``(H V)_k / lam_k`` by ``exp(-Gamma_c lam_k dt)``
    (and moves by ``Gamma_c dt (H V)_k`` where ``lam_k = 0``), so any ``Gamma_c dt`` is stable.
    """
    m, q, qa = I[M_], I[Q_], I[lb + _QA]
    if D[do + COUNT] == 0.0:
        return
    blk = cl_blocks_at(I, lb)
    hm, work, lam, V = do + blk[5], do + blk[7], do + blk[12], do + blk[13]
    gain, o_ix = W[I[lb + _CG] + _GAIN], I[lb + _CIX]
    for a in range(m):
        for kk in range(qa):  # T = Theta_a V and HV into the scratch
            tv = 0.0
            hv = 0.0
            for ll in range(qa):
                vv = D[V + ll * qa + kk]
                tv += th[tho + a * q + int(W[o_ix + ll])] * vv
                hv += D[hm + a * qa + ll] * vv
            lk = D[lam + kk]
            g = gain * lk * dt
            if g > 1e-12:
                f = math.exp(-g)
                tv = tv * f + hv / lk * (1.0 - f)
            else:  # lam ~ 0: the first-order flow
                tv += gain * dt * (hv - lk * tv)
            D[work + kk] = tv
        for ll in range(qa):
            acc = 0.0
            for kk in range(qa):
                acc += D[work + kk] * D[V + ll * qa + kk]
            th[tho + a * q + int(W[o_ix + ll])] = acc


@jit
def _adaptation_hook(th, tho, W, I, F, out, row, o0, lb):
    """Hook ``"adaptation"``: the concurrent term of ``dTheta/dt`` (:func:`concurrent_adaptation_at`)."""
    concurrent_adaptation_at(th, tho, W, I, F, out, row, o0, lb)


@jit
def _rhs_hook(Am, z, W, I, F, dtk, out, row, lb):
    """Hook ``"rhs"``: the nominal model's integral ``s`` (:func:`nominal_integral_rhs_at`)."""
    nominal_integral_rhs_at(W, I, out, row, I[lb + _Z], lb)


@jit
def _sample_hook(k, t, z, I, F, W, keep, oex, lb):
    """Hook ``"sample"`` (the continuous loop, ``W`` holding ``xi``): the sample offered to the
    stack (:func:`cl_sample_at`), then its outputs (rank, minimum singular value, size) in ``oex[k]``
    when ``keep``; True when the stack changed."""
    n, d0 = I[N_], I[lb + _STORE]
    changed = cl_sample_at(t, z, z, I[lb + _Z], W, I[O_XI], z, 2 * n, I, W, W, d0, lb)
    if keep:
        c = I[lb + _OUT]
        oex[k, c] = W[d0 + RANK]
        oex[k, c + 1] = W[d0 + MIN_SV]
        oex[k, c + 2] = W[d0 + COUNT]
    return changed


# ------------------------------------------------------------------ its online form
# The online controller (adaptive_ies.online.kernel.step_core) learns concurrently only while it
# adapts (F[ADAPTIVE]); its blocks of the state S are ``cl_s`` (the integral s) at int(C[cb]) and
# ``cl`` (the stack's storage) at int(C[cb + 1]).


@jit
def _online_interval(S, C, I, F, W, x, dt, ws, lb, cb):
    """Hook ``"online_interval"``: the nominal model's integral ``s`` over a good interval by the
    trapezoid rule on :func:`nominal_integral_rhs_at` (affine in ``x``, ``u``, ``w``: evaluated once
    at the interval's mean ``x`` and ``w``, ``u`` the input held over it), exact for ``x`` and ``w``
    linear. ``W[ws:]``: the rate (n) and ``w`` now (k)."""
    if F[ADAPTIVE] == 0:
        return
    n, m, k = I[N_], I[M_], I[K_]
    o_x, o_w, o_w0, o_x0 = I[O_XI] + m + I[P_], I[O_W], I[O_W0], I[O_X0]
    for j in range(n):  # the last good measurement is where x's line starts
        W[o_x + j] = 0.5 * (W[o_x0 + j] + x[j])
    for j in range(k):
        W[ws + n + j] = W[o_w + j]
        W[o_w + j] = 0.5 * (W[o_w0 + j] + W[ws + n + j])
    rate = W[ws:ws + n].reshape(1, n)
    nominal_integral_rhs_at(W, I, rate, 0, I[lb + _Z], lb)  # I[lb + z] = 0 in the online layout
    s_cs = int(C[cb])
    for i in range(n):
        S[s_cs + i] += dt * rate[0, i]
    for j in range(k):
        W[o_w + j] = W[ws + n + j]


@jit
def _online_adapt(S, th, C, I, F, W, dt, lb, cb):
    """Hook ``"online_adapt"``: the concurrent term's exact flow over the interval (:func:`cl_flow_at`,
    the stack as it was), before projection as in the continuous law."""
    cl_flow_at(S, th, dt, I, W, S, int(C[cb + 1]), lb)


@jit
def _online_sample(S, th, C, I, F, W, t, x, new, advanced, lb, cb):
    """Hook ``"online_sample"``: the accepted measurement at a new time offered to the history stack
    (:func:`cl_sample_at`, with ``xi`` in ``W``); after a gap (no good interval led to it) the
    derivative window starts again."""
    if F[ADAPTIVE] == 0 or not new:
        return
    d0 = int(C[cb + 1])
    if not advanced:
        S[d0 + RING_COUNT] = 0.0
    cl_sample_at(t, x, S, int(C[cb]), W, I[O_XI], S, th, I, W, S, d0, lb)


@jit
def _online_fault(S, C, I, F, W, lb, cb):
    """Hook ``"online_fault"``: the derivative window restarts after the fault."""
    if F[ADAPTIVE] != 0:
        S[int(C[cb + 1]) + RING_COUNT] = 0.0


def _online_outputs(blocks: Any, d: Dims) -> dict[str, float]:
    """Its outputs (the stack's rank, minimum singular value and size) from its online storage."""
    D = blocks["cl"]
    return {"rank": float(D[RANK]), "min_sv": float(D[MIN_SV]), "count": float(D[COUNT])}


#: the keys of ``[controller.concurrent]`` (an option of the direct MRAC design,
#: ``MRACSettings.concurrent``): :class:`~adaptive_ies.control.concurrent.ConcurrentSettings`' fields
OPTION_KEYS = {"stack_size": "int", "record_threshold": "number", "gain": "number", "window": "int",
               "polyorder": "int", "rank_rtol": "number"}


CONCURRENT = Law(
    name="cl",
    title="concurrent learning",
    sizes=SIZES,
    constants=CONSTANTS,
    storage=STORAGE,
    states=STATES,
    online=(Block("cl_s", lambda d: d["n"]), Block("cl", lambda d: total(STORAGE, d))),
    online_scratch=lambda d: d["n"] + d["k"],
    # its hooks write the rate of ``s`` into the scratch row at ``W[ws:]`` from its start
    online_z=lambda d: 0,
    online_outputs=_online_outputs,
    checkpoint_sizes=(Block("stack", lambda d: total(STORAGE, d)),),
    # one number per sample each (shape (): the result holds a vector (N,))
    outputs=(Block("rank", lambda d: 1, lambda d: ()), Block("min_sv", lambda d: 1, lambda d: ()),
             Block("count", lambda d: 1, lambda d: ())),
    output_prefix="stack_",
    # a driver without the law rebinds these to stubs (its hooks call them)
    stubs=("concurrent_adaptation_at", "nominal_integral_rhs_at"),
    attribute="concurrent",
    samples=True,
    sizes_of=lambda design: tuple(design.sizes),
    option="concurrent",
    option_keys=OPTION_KEYS,
    from_option=lambda keys: ConcurrentSettings(**keys),
    hooks={"adaptation": _adaptation_hook, "rhs": _rhs_hook, "sample": _sample_hook,
           "online_interval": _online_interval, "online_adapt": _online_adapt, "online_sample": _online_sample, "online_fault": _online_fault},
)
