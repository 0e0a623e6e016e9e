"""What the added adaptive laws do at the samples, written once for the continuous loop and the online controller.

Between samples the laws are right-hand-side terms of :mod:`adaptive_ies.simulation.equations`
(:func:`~adaptive_ies.simulation.equations.concurrent_rhs`,
:func:`~adaptive_ies.simulation.equations.nominal_integral_rhs`,
:func:`~adaptive_ies.simulation.equations.l1_rhs`). At each sample:

* **concurrent learning** (Chowdhary & Johnson, CDC 2010; ACC 2011; :func:`cl_sample`): the sample
  ``(t, x - s, xi)`` enters a ring of the last ``window`` samples; the Savitzky-Golay derivative
  of ``x - s`` at the ring's centre (``s`` the integral of the nominal model, so the derivative
  is the model error ``dx/dt - (A_r x + B_r u + D_r + E_r w)``, smooth where ``u`` jumps) gives the
  target of that centre sample, ``y = B_r^+ ((A_m - A_r) x + B_m r + d_m - D_r + (E_m - E_r) w - ds/dt)``
  (``Theta* xi`` exactly when ``B = B_r``), which is offered with its regressor to the history
  stack of :func:`adaptive_ies.control.concurrent.stack_update` (recorded when new enough, swapped
  in where it raises the minimum singular value). The stack holds the adapted columns of ``xi``
  only (``xi_a``) and ``y`` less the fixed columns' part. When it changes, its moments ``G``, ``H``
  (what the right-hand side uses), rank, minimum singular value and the eigen-decomposition of
  ``G`` (the sampled law's exact flow, :func:`cl_flow`) are refreshed;
* **L1, piecewise-constant law** (Hovakimyan & Cao, Sec. 3.3; :func:`l1_sample`):
  ``sigmahat_full = -Phi(T_s)^-1 e^{A_m T_s} xtilde``, ``sigmahat = B_m^+ sigmahat_full``, held to
  the next sample.

The history stack's storage is an array ``D`` from offset ``do`` (the work vector's block from
``O_CLD`` in the continuous loop, a block of the state vector in the online controller, so it is
checkpointed), laid out by :func:`~adaptive_ies.simulation.equations.cl_blocks`.
"""

from __future__ import annotations

import math

from numba import njit

from ..control.concurrent import (
    stack_min_singular_value,
    stack_moments,
    stack_rank,
    stack_update,
    sym_eigh,
)
from ..laws.concurrent import COUNTERS
from ..laws.l1 import l1_sample_at
from .equations import (
    CL,
    CL_EPS,
    CL_GAIN,
    CL_P,
    CL_QA,
    CL_RTOL,
    CL_WIN,
    K_,
    LB_L1,
    M_,
    N_,
    O_CBP,
    O_CG,
    O_CIX,
    O_CLD,
    O_CSG,
    O_CTC,
    O_CTR,
    O_CTW,
    O_CTX,
    O_XI,
    P_,
    Q_,
    X_CL,
    Z_CL,
    cl_blocks,
    sample_hooks,
)

__all__ = ["COUNT", "MIN_SV", "RANK", "cl_flow", "cl_sample", "l1_sample", "law_sample"]

jit = njit(cache=True)

#: counters at the start of the stack's storage (its block ``counters``, laws.concurrent.STORAGE): points in
#: the ring, points in the stack, the last recorded row, rank, minimum singular value, changed
RING_COUNT, COUNT, LAST_ROW, RANK, MIN_SV, CHANGED = (
    COUNTERS.index(name) for name in ("ring_count", "count", "last_row", "rank", "min_sv", "changed"))


@jit
def cl_sample(t, x, s, so, xi, xio, th, tho, I, W, D, do):
    """Offer the sample at time ``t`` to the history stack; True when the stack changed.

    ``x`` (n) the state, ``s[so:]`` the nominal model's integral, ``xi[xio:]`` the regressor at
    ``t``, ``Theta = th[tho:]``; constants from ``W``, storage ``D[do:]``.
    """
    n, m, p, k, q = I[N_], I[M_], I[P_], I[K_], I[Q_]
    P, win, qa = I[CL_P], I[CL_WIN], I[CL_QA]
    ring, zs, ys, last, gm, hm, gs, work, eig, xa, ya, ds, lam, V = cl_blocks(I)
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
    o_sg = I[O_CSG]
    for i in range(n):  # Savitzky-Golay derivative at the window's centre (coefficients for a unit step)
        acc = 0.0
        for j in range(win):
            acc += W[o_sg + j] * D[do + ring + ((head + j) % win) * width + 1 + i]
        D[do + ds + i] = acc / dt
    c0 = do + ring + ((head + (win - 1) // 2) % win) * width + 1 + n  # the centre sample's xi
    o_tx, o_tr, o_tc, o_tw, o_bp, o_ix = I[O_CTX], I[O_CTR], I[O_CTC], I[O_CTW], I[O_CBP], I[O_CIX]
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
    o_g = I[O_CG]
    code = stack_update(D[do + zs:do + zs + P * qa], D[do + ys:do + ys + P * m], D[do + COUNT:do + COUNT + 2],
                        D[do + last:do + last + qa], D[do + xa:do + xa + qa], D[do + ya:do + ya + m],
                        W[o_g + CL_EPS], W[o_g + CL_RTOL], D[do + gs:do + gs + qa * qa],
                        D[do + work:do + work + 3 * qa * qa], D[do + eig:do + eig + qa])
    if code == 0:
        return False
    count = int(D[do + COUNT])
    Zs, Gs, wk, eg = D[do + zs:do + zs + P * qa], D[do + gs:do + gs + qa * qa], D[do + work:do + work + 3 * qa * qa], \
        D[do + eig:do + eig + qa]
    stack_moments(Zs, D[do + ys:do + ys + P * m], count, qa, D[do + gm:do + gm + qa * qa], D[do + hm:do + hm + m * qa])
    D[do + RANK] = stack_rank(Zs, count, qa, W[o_g + CL_RTOL], Gs, wk, eg)
    D[do + MIN_SV] = stack_min_singular_value(Zs, count, qa, Gs, wk, eg)
    sym_eigh(D[do + gm:do + gm + qa * qa], qa, wk, D[do + lam:do + lam + qa], D[do + V:do + V + qa * qa])
    D[do + CHANGED] = 1.0
    return True


@jit
def cl_flow(th, tho, dt, I, W, D, do):
    """The concurrent term's exact flow over ``dt`` with the stack fixed (the sampled law).

    ``dTheta_a/dt = -Gamma_c (Theta_a G - H)`` is linear: in the eigenbasis ``G = V diag(lam) V^T``
    each column of ``T = Theta_a V`` decays to ``(H V)_k / lam_k`` by ``exp(-Gamma_c lam_k dt)``
    (and moves by ``Gamma_c dt (H V)_k`` where ``lam_k = 0``), so any ``Gamma_c dt`` is stable.
    """
    m, q, qa = I[M_], I[Q_], I[CL_QA]
    if D[do + COUNT] == 0.0:
        return
    blk = cl_blocks(I)
    hm, work, lam, V = do + blk[5], do + blk[7], do + blk[12], do + blk[13]
    gain, o_ix = W[I[O_CG] + CL_GAIN], I[O_CIX]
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
def l1_sample(x, xh, xho, I, W):
    """:func:`adaptive_ies.laws.l1.l1_sample_at` at L1's slots (the online controller)."""
    return l1_sample_at(x, xh, xho, I, W, LB_L1)


@jit
def law_sample(k, t, z, I, F, W, keep, oex):
    """The added laws at sample ``k`` of the continuous loop (``W`` holds ``xi`` there); stores the
    stack's rank, minimum singular value and size and the L1 states in ``oex[k]`` when ``keep``.
    Returns True when a state or the stack changed (the driver then evaluates ``dz/dt`` again)."""
    n = I[N_]
    changed = False
    if F[CL] != 0:
        changed = cl_sample(t, z, z, I[Z_CL], W, I[O_XI], z, 2 * n, I, W, W, I[O_CLD])
    if sample_hooks(k, t, z, I, F, W, keep, oex):  # the registered laws' (laws.l1's: its piecewise law, its states)
        changed = True
    if keep:
        if F[CL] != 0:  # the outputs of laws.concurrent: rank, min_sv, count
            d0, c = I[O_CLD], I[X_CL]
            oex[k, c] = W[d0 + RANK]
            oex[k, c + 1] = W[d0 + MIN_SV]
            oex[k, c + 2] = W[d0 + COUNT]
    return changed
