"""The closed-loop equations, each written once, for one run.

Every path of the package evaluates the loop through these functions: the continuous simulator
(single runs and batches, :mod:`adaptive_ies.simulation.kernel`), scipy's stiff solvers (through
:func:`loop_rhs`), the sampled-data simulator and the online controller
(:mod:`adaptive_ies.online.kernel`). They are plain functions over float64 arrays and scalars,
compiled by numba (``cache=True``); the test oracle (``tests/oracle.py``) is written separately.

* plant ``dx/dt = A x + B u + E w + D + B_r theta_nl phi_p(x) + B_r d``
* reference model ``dx_r/dt = A_m x_r + f [- L (x - x_r)]``, ``f = B_m r + d_m + E_m w``,
  ``r = K_r x_ref + u_ref`` (the bracket: closed-loop reference model)
* regressor ``xi = [r; phi(x); x; 1; w]`` and control law ``u_cmd = Theta xi``; the applied ``u``
  is ``u_cmd`` clipped to the actuators' limits, or, for an actuator with a lag, its state with
  ``du/dt = clamp((u_cmd - u) / tau, -rate, rate)`` held in ``[lower, upper]``
* adaptation ``dTheta/dt = -(G e) (mask * xi)^T - sigma Theta``, ``G = Gamma B_r^T P_l``, ``e = x - x_r``,
  with the modifications of :mod:`adaptive_ies.control.modifications` (leakage centre,
  e-modification, dead-zone, projection, augmented error ``e_u = e - e_D``)
* metrics: ``sum |e|``, trapezoids of ``t |e|``, ``||u||_1`` and ``||u||_2``, and the input range

Matrices are per run (``A (n, n)``), ``Theta`` flat row-major ``(m q)``; vectors are read and
written at offsets into larger arrays (the state ``z``, the work vector ``W``, see :func:`layout`).
A basis is a *plan*, an
int array ``(p, 4)`` per feature: ``(kind, state index, 0, 0)``, or for a ``MONOMIAL`` ``(kind, f1, f2,
f3)``, the product of up to three factors, each coded ``i + 1`` for ``x_i``, ``-(i + 1)`` for ``|x_i|``
and 0 for none (kinds below); a feature of kind ``EXTERNAL`` is evaluated by the caller (other
expressions) and left untouched here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._lazy import njit
from ..control.projection import projection_block
from ..laws.base import offsets, rebind, total
from ..laws.core import (  # noqa: F401  (the loop's slots and flags, re-exported for the package's modules)
    ADAPTIVE, AUG, CLIP, CORE_FLAGS, CRM, DEADZONE, EMOD, EPS, HAS_D, HAS_NL, K_, LAG, LEAKY, M_, MU, N_, O_BR, O_DU,
    O_E0, O_EA, O_F0, O_FS, O_GD, O_GE, O_HI, O_L, O_LO, O_PAR, O_PB, O_PHIP, O_R, O_R0, O_RAD, O_RATE, O_RS, O_TAU,
    O_TG, O_TL, O_TP, O_U, O_UC, O_W, O_W0, O_WS, O_X0, O_XC, O_XI, O_XS, P_, PARAMS, PP_, PROJ, Q_, SAME_BASIS, W_SIZE,
    reference_rhs,
)
from ..laws.registry import LAWS, NAMES as LAW_NAMES, law_dims, slot_table
from ..models.actuators import lag_rate

__all__ = [
    "SIN", "COS", "IDENTITY", "CONSTANT", "MONOMIAL", "EXTERNAL", "PLAN_WIDTH", "ACC_SIZE", "layout", "flags",
    "features", "regressor",
    "control_input", "plant_rhs", "command", "forcing", "reference_rhs", "gain_error", "adaptation_rhs",
    "loop_rhs", "accumulate", "acc_layout", "actuator_limits", "crm_term", "adaptation_error", "dead_zone_scale",
    "leak_rate", "project_blocks", "block_width", "kd_input", "pb_error", "gd_du", "augmented_rhs", "aug_size",
    "lag_rhs", "run_constants",
    "reference_hooks", "forcing_hooks", "input_hooks", "rhs_hooks", "sample_hooks", "adaptation_hooks", "hook_point",
    "hook_template", "no_hook",
]

# feature kinds of a basis plan, and its columns
SIN, COS, IDENTITY, CONSTANT, MONOMIAL, EXTERNAL = 1, 2, 3, 4, 5, -1
PLAN_WIDTH = 4

# Plain compiled functions, not inlined by numba: LLVM inlines them into the compiled drivers,
# where the layout is a constant (see kernel.compiled_driver), and numba compiles each only once
# (numba-level inlining would compile a copy into every caller, for the same machine code).
# No cfunc wrapper: nothing takes their address, and each wrapper cost compiling (see kernel).
jit = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)
inline = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)


# Layout of the int vector ``I`` (sizes, flags and the work vector's block starts) and of the
# work vector ``W``: first the scratch of one run (r, xi, u, phi_p, ge, w, target, the interval's
# command r0, rs, forcing f0, fs and exogenous w0, ws, the command before the actuators u_cmd, the
# adaptation error e_a, and x at a stage, at the interval's start and its slope for the closed-loop
# reference model), then the run's constants from ``O_LO`` on (:func:`run_constants`): actuator
# limits, leakage and projection centres, ``L``, ``B_r``, ``P_l B_r``, ``Gamma_D``, ``1/e_0``, the
# projection radii and the scalars ``mu`` and ``eps``. One float vector and one int vector
# instead of tuples of arrays: in the innermost loop every array taken from a tuple costs an
# atomic reference count, which would dominate the arithmetic of a step.
# (the slots' numbers: adaptive_ies.laws.core, where the laws' hooks read them too)
# The added laws' slots, after ``W_SIZE``, derived from their declarations
# (:mod:`adaptive_ies.laws.registry`): where each law's states start in ``z`` (-1: none) and its
# outputs' first column, its sizes, its states' offsets within its block, its constants' blocks in
# ``W`` (after the run constants, in the order of its ``packed()``), then its storage (after every
# law's constants, so the run constants from ``O_LO`` on are one block). A law's compiled functions
# read them from its first slot (its module's ``law_slots``); the package reads LAW_SLOTS[name].
LAW_SLOTS, EX_W, I_SIZE = slot_table(W_SIZE + 1)
#: where the laws' storage starts in ``W``, after every law's constants (the end of the run constants from ``O_LO``)
O_STORE = LAW_SLOTS[LAWS[0].name].store
# the run's flags, a separate int vector F: the loop's own (adaptive_ies.laws.core), then one per registered law
FLAG_NAMES = CORE_FLAGS + LAW_NAMES
#: each law's flag, by name
LAW_FLAG = {name: len(CORE_FLAGS) + i for i, name in enumerate(LAW_NAMES)}


def flags(*, has_nl: bool = False, adaptive: bool = False, same_basis: bool = False, has_d: bool = False,
          leaky: bool = True, clip: bool = False, emod: bool = False, deadzone: bool = False, proj: bool = False,
          crm: bool = False, aug: bool = False, lag: bool = False, **laws: bool) -> np.ndarray:
    """The flag vector ``F``: a plant nonlinearity, adaptation, shared bases, a disturbance ``B_r d``,
    sigma-modification (``leaky``: the ``sigma Theta`` term is evaluated), actuator magnitude limits
    (``clip``: the applied input is ``u = clip(Theta xi, lower, upper)``), the law's
    modifications (:mod:`adaptive_ies.control.modifications`): e-modification, dead-zone,
    projection, closed-loop reference model, augmented error, and lagged actuators (``lag``: the
    applied inputs with ``tau > 0`` are states of the loop, last in ``z``); ``laws``: a flag per
    registered law by name (:data:`adaptive_ies.laws.registry.NAMES`: ``cl=True``, ...), False when
    not given."""
    unknown = set(laws) - set(LAW_NAMES)
    if unknown:
        raise TypeError(f"flags: no adaptive law {', '.join(sorted(unknown))} (known: {', '.join(LAW_NAMES)})")
    return np.array([has_nl, adaptive, same_basis, has_d, leaky, clip, emod, deadzone, proj, crm, aug, lag]
                    + [bool(laws.get(name, False)) for name in LAW_NAMES], dtype=np.int64)


def run_constants(lower: Any, upper: Any, rate: Any, tau: Any, mods: np.ndarray) -> np.ndarray:
    """The run constants of the work vector (from ``O_LO`` on): actuator limits, rates and lags
    (m each), then the law's packed modifications (:meth:`Modifications.packed
    <adaptive_ies.control.modifications.Modifications.packed>`)."""
    return np.ascontiguousarray(np.concatenate([np.ravel(lower), np.ravel(upper), np.ravel(rate), np.ravel(tau),
                                                np.ravel(mods)]), dtype=float)


def layout(n: int, m: int, p: int, pp: int, k: int, *, aug: bool = False,
           laws: dict[str, Any] | None = None) -> np.ndarray:
    """The int vector ``I`` of sizes and work-vector offsets (see the comments above ``layout``).

    ``aug``: the state carries the augmented error's ``e_D``, ``K_D``; ``laws``: the layout sizes of
    each registered law a run of the batch has, by name, in the order of its declared ``sizes``
    (:mod:`adaptive_ies.laws.registry`; e.g. ``{"l1": (order,)}``).
    """
    laws = dict(laws or {})
    q = m + p + n + 1 + k
    I = np.zeros(I_SIZE, dtype=np.int64)
    I[:6] = (n, m, p, pp, k, q)
    at = 0
    for slot, size in ((O_R, m), (O_XI, q), (O_U, m), (O_PHIP, max(pp, 1)), (O_GE, m), (O_W, k), (O_TG, n),
                       (O_R0, m), (O_RS, m), (O_F0, n), (O_FS, n), (O_W0, k), (O_WS, k), (O_UC, m), (O_DU, m), (O_EA, n),
                       (O_XC, n), (O_X0, n), (O_XS, n), (O_LO, m), (O_HI, m), (O_RATE, m), (O_TAU, m), (O_TL, m * q), (O_TP, m * q),
                       (O_L, n * n), (O_BR, n * m), (O_PB, n * m), (O_GD, m * m), (O_E0, n), (O_RAD, 5),
                       (O_PAR, len(PARAMS))):
        I[slot] = at
        at += size
    dims = {law.name: law_dims(law, n, m, p, k, laws.get(law.name)) for law in LAWS}
    on = {law.name: laws.get(law.name) is not None for law in LAWS}
    for law in LAWS:
        sl, d = LAW_SLOTS[law.name], dims[law.name]
        for name in law.sizes:
            I[sl.size[name]] = d[name]
        for name, rel in offsets(law.states, d).items():
            if name != "size":
                I[sl.state[name]] = rel
        for b in law.constants:
            I[sl.const[b.name]] = at
            at += b.length(d) if on[law.name] else 0
    for law in LAWS:
        sl, d = LAW_SLOTS[law.name], dims[law.name]
        I[sl.store] = at
        for name, rel in offsets(law.storage, d).items():
            if name != "size":
                I[sl.storage[name]] = rel
        at += total(law.storage, d) if on[law.name] else 0
    I[W_SIZE] = at
    z_at = 2 * n + m * q + (aug_size(n, m) if aug else 0)
    ex = 0
    for law in LAWS:
        sl, d = LAW_SLOTS[law.name], dims[law.name]
        I[sl.z] = z_at if on[law.name] else -1
        I[sl.zn] = total(law.states, d) if on[law.name] else 0
        I[sl.out] = ex
        if on[law.name]:
            z_at += total(law.states, d)
            ex += total(law.outputs, d)
    I[EX_W] = ex
    return I


def aug_size(n: int, m: int) -> int:
    """States the augmented error adds to a loop's state vector: ``e_D`` (n) and ``K_D`` (m m)."""
    return n + m * m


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
        elif kind == MONOMIAL:  # x_i, |x_i| factors, left to right as numpy evaluates the expression
            v = 1.0
            for f in range(1, PLAN_WIDTH):
                code = plan[c, f]
                if code > 0:
                    v *= z[zo + code - 1]
                elif code < 0:
                    v *= abs(z[zo - code - 1])
            out[o0 + c] = v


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
def actuator_limits(W, I, F, z, uo):
    """The applied input from the command ``u_cmd`` in ``W[O_U:]`` (kept at ``O_UC``, the augmented
    error's ``du = u - u_cmd``): clipped to ``[lower, upper]`` (``F[CLIP]``), or, for an input with a
    lag (``F[LAG]``, ``tau > 0``), the actuator's state ``z[uo + a]``.
    """
    if F[CLIP] != 0 or F[LAG] != 0:
        o_u, o_uc, o_lo, o_hi, o_tau = I[O_U], I[O_UC], I[O_LO], I[O_HI], I[O_TAU]
        lag = F[LAG] != 0
        for a in range(I[M_]):
            v = W[o_u + a]
            W[o_uc + a] = v
            if lag and W[o_tau + a] > 0.0:
                W[o_u + a] = z[uo + a]
            else:
                W[o_u + a] = min(max(v, W[o_lo + a]), W[o_hi + a])


@jit
def lag_rhs(z, uo, W, I, out, row):
    """``du/dt`` of the lagged actuators' states ``z[uo:uo+m]`` into ``out[row]`` (0 for inputs without a lag):
    :func:`~adaptive_ies.models.actuators.lag_rate` of the command at ``O_UC``."""
    o_uc, o_lo, o_hi, o_rate, o_tau = I[O_UC], I[O_LO], I[O_HI], I[O_RATE], I[O_TAU]
    for a in range(I[M_]):
        out[row, uo + a] = lag_rate(z[uo + a], W[o_uc + a], W[o_lo + a], W[o_hi + a], W[o_rate + a], W[o_tau + a])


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
def crm_term(W, I, x, xo, xr, xro, out, row, o0):
    """The closed-loop reference model's term: ``out[row, o0:o0+n] -= L (x - x_r)`` (``L`` from ``W``)."""
    n, o_l = I[N_], I[O_L]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += W[o_l + i * n + j] * (x[xo + j] - xr[xro + j])
        out[row, o0 + i] -= s


@jit
def adaptation_error(x, xo, xr, xro, ed, edo, W, I, F):
    """The error the adaptive laws see into ``W[O_EA:]``: ``e = x - x_r``, or ``e_u = e - e_D`` (``F[AUG]``)."""
    o_ea = I[O_EA]
    aug = F[AUG] != 0
    for i in range(I[N_]):
        v = x[xo + i] - xr[xro + i]
        if aug:
            v -= ed[edo + i]
        W[o_ea + i] = v


@jit
def gain_error(G, e, eo, W, I):
    """``ge = G e`` into ``W``, ``e = e[eo:eo+n]``: the adaptive laws' error signal."""
    n, m, o_ge = I[N_], I[M_], I[O_GE]
    for a in range(m):
        s = 0.0
        for i in range(n):
            s += G[a, i] * e[eo + i]
        W[o_ge + a] = s


@jit
def dead_zone_scale(W, I, F):
    """The dead-zone's factor ``max(0, 1 - 1/||e_a / e_0||)`` on the whole update (1 without a dead-zone)."""
    if F[DEADZONE] == 0:
        return 1.0
    o_ea, o_e0 = I[O_EA], I[O_E0]
    rho2 = 0.0
    for i in range(I[N_]):
        v = W[o_ea + i] * W[o_e0 + i]
        rho2 += v * v
    if rho2 <= 1.0:
        return 0.0
    return 1.0 - 1.0 / math.sqrt(rho2)


@jit
def leak_rate(W, I, F, sigma):
    """The leakage rate ``lambda = sigma + mu ||G e_a||`` (sigma- and e-modification; ``G e_a`` read from ``W``)."""
    lam = sigma if F[LEAKY] != 0 else 0.0
    if F[EMOD] != 0:
        o_ge = I[O_GE]
        g2 = 0.0
        for a in range(I[M_]):
            g2 += W[o_ge + a] * W[o_ge + a]
        lam += W[I[O_PAR] + MU] * math.sqrt(g2)
    return lam


@jit
def block_width(b, I):
    """Columns of block ``b`` of ``Theta`` (0..4: ``r``, ``phi``, ``x``, ``bias``, ``w``)."""
    n, m, p, q = I[N_], I[M_], I[P_], I[Q_]
    return m if b == 0 else (p if b == 1 else (n if b == 2 else (1 if b == 3 else q - m - p - n - 1)))


@jit
def project_blocks(th, tho, y, yo, W, I):
    """Lavretsky's projection of the update ``y[yo:]`` of ``Theta = th[tho:]``, block by block.

    Each block ``r, phi, x, bias, w`` with a radius > 0 (``W[O_RAD:]``) is projected on its ball
    around the nominal gains (``W[O_TP:]``) by :func:`~adaptive_ies.control.projection.projection_block`.
    """
    m, q = I[M_], I[Q_]
    o_rad, eps = I[O_RAD], W[I[O_PAR] + EPS]
    c0 = 0
    for b in range(5):
        width = block_width(b, I)
        radius = W[o_rad + b]
        if radius > 0.0 and width > 0:
            projection_block(th, tho, y, yo, W, I[O_TP], m, q, c0, c0 + width, radius, eps)
        c0 += width


@jit
def adaptation_rhs(W, I, F, mask, sigma, th, tho, out, row, o0):
    """``out[row, o0:] = dTheta/dt`` (flat row-major), ``Theta = th[tho:]``: the law of
    :mod:`adaptive_ies.control.modifications`,
    ``s(e_a) Proj(-ge (mask * xi)^T - lambda mask * (Theta - Theta_c) + laws)`` (``ge = G e_a`` in ``W``;
    ``laws``: the registered laws' terms at the hook point ``"adaptation"``)."""
    m, q, o_ge, o_xi, o_tl = I[M_], I[Q_], I[O_GE], I[O_XI], I[O_TL]
    scale = dead_zone_scale(W, I, F)
    lam = leak_rate(W, I, F, sigma)
    leaky = (F[LEAKY] != 0 or F[EMOD] != 0) and lam != 0.0
    for a in range(m):
        for c in range(q):
            idx = a * q + c
            v = W[o_ge + a] * (mask[c] * W[o_xi + c])
            if leaky:
                v += lam * (mask[c] * (th[tho + idx] - W[o_tl + idx]))
            out[row, o0 + idx] = -(scale * v)
    adaptation_hooks(th, tho, W, I, F, out, row, o0)  # the laws' terms (concurrent learning's), before projection
    if F[PROJ] != 0:
        project_blocks(th, tho, out[row], o0, W, I)


@jit
def kd_input(kd, kdo, W, I, i):
    """``(B_r K_D^T du)_i``, ``K_D = kd[kdo:]`` (m m, row-major), ``du`` at ``O_DU`` of ``W``."""
    m, o_br, o_du = I[M_], I[O_BR], I[O_DU]
    s = 0.0
    for a in range(m):
        kdu = 0.0
        for c in range(m):
            kdu += kd[kdo + c * m + a] * W[o_du + c]
        s += W[o_br + i * m + a] * kdu
    return s


@jit
def pb_error(W, I, b):
    """``(B_r^T P_l e_a)_b``, ``e_a`` at ``O_EA`` of ``W``: the augmented error's law's error signal."""
    m, o_pb, o_ea = I[M_], I[O_PB], I[O_EA]
    v = 0.0
    for i in range(I[N_]):
        v += W[o_pb + i * m + b] * W[o_ea + i]
    return v


@jit
def gd_du(W, I, a):
    """``(Gamma_D du)_a``, ``du`` at ``O_DU`` of ``W``."""
    m, o_gd, o_du = I[M_], I[O_GD], I[O_DU]
    g = 0.0
    for c in range(m):
        g += W[o_gd + a * m + c] * W[o_du + c]
    return g


@jit
def augmented_rhs(Am, z, edo, W, I, F, out, row, o0):
    """``d[e_D; vec(K_D)]/dt`` of the augmented error into ``out[row, o0:]`` (``e_D = z[edo:]``, ``K_D`` after it).

    ``de_D/dt = A_m e_D (+ L e_D with a closed-loop reference model) + B_r K_D^T du`` and
    ``dK_D/dt = Gamma_D du (B_r^T P_l e_u)^T``, ``du = u - u_cmd`` (written to ``O_DU``) and
    ``e_u`` read from ``W``.
    """
    n, m = I[N_], I[M_]
    o_u, o_uc, o_du, o_l = I[O_U], I[O_UC], I[O_DU], I[O_L]
    for c in range(m):
        W[o_du + c] = W[o_u + c] - W[o_uc + c]
    kdo = edo + n
    crm = F[CRM] != 0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += Am[i, j] * z[edo + j]
            if crm:
                s += W[o_l + i * n + j] * z[edo + j]
        out[row, o0 + i] = s + kd_input(z, kdo, W, I, i)
    for b in range(m):
        v = pb_error(W, I, b)
        for a in range(m):
            out[row, o0 + n + a * m + b] = gd_du(W, I, a) * v


# ------------------------------------------------------------------ the laws' hook points
# Each hook point calls, in the registry's order, the hook of every registered law that has one
# there, where the run has the law (its flag): one source with HOOK_SLOTS slots (hook_template), whose
# globals are rebound per registry (laws.base.rebind) to the laws' hooks and flags, or to a no-op. In a
# compiled driver the flags are constants, so a law a run has not costs nothing.
HOOK_SLOTS = 4
# the slots' globals, bound by hook_point (these defaults: empty slots, never compiled as they are)
_F0 = _F1 = _F2 = _F3 = 1
_C0 = _C1 = _C2 = _C3 = 0
_H0 = _H1 = _H2 = _H3 = None


@jit
def no_hook(*args):
    """An empty slot of a hook point (any arguments)."""
    return None


@jit
def _no_sample_hook(k, t, z, I, F, W, keep, oex, lb):
    """An empty slot of :func:`sample_hooks`."""
    return False


def hook_template(name: str, params: str, call: str, doc: str, glb: dict[str, Any], changed: bool = False) -> Any:
    """The source of a hook point, its ``HOOK_SLOTS`` slots made here rather than written out each:
    ``def name(params)``, then for each slot ``i`` ``if F[_F{i}] != 0:`` and ``call`` with ``{i}``
    the slot's number (``;`` separates lines); with ``changed``, the calls' results or-ed and
    returned. The function belongs to the module of the globals ``glb`` (and its file to numba's
    cache of it); :func:`hook_point` binds its slots."""
    lines = [f"def {name}({params}):", f'    """{doc}"""'] + (["    changed = False"] if changed else [])
    for i in range(HOOK_SLOTS):
        lines.append(f"    if F[_F{i}] != 0:")
        for line in call.format(i=i).split(";"):
            body = line.strip()
            lines += [f"        if {body}:", "            changed = True"] if changed else [f"        {body}"]
    lines += ["    return changed"] if changed else []
    exec(compile("\n".join(lines) + "\n", glb["__file__"], "exec"), glb)  # noqa: S102 - our own fixed source
    return glb.pop(name)


def hook_point(template: Any, point: str, none: Any, users: list[Any] | None = None, extra: Any = None) -> Any:
    """``template`` with its slots bound to the registered laws' hooks at ``point``, compiled.

    Slot ``i`` binds ``_F{i}`` (the law's flag), ``_H{i}`` (its hook, ``none`` where it has none)
    and ``_C{i}`` (its first slot of ``I``); ``users``: the laws the slots serve (by default those
    with a hook at ``point``), ``extra(law)``: more names of a slot by prefix (``{"_B": value}``
    binds ``_B{i}``; ``law`` None for an empty slot).
    """
    users = [law for law in LAWS if point in law.hooks] if users is None else users
    if len(users) > HOOK_SLOTS:
        raise RuntimeError(f"more than {HOOK_SLOTS} laws join the hook point {point!r}: raise HOOK_SLOTS")
    names: dict[str, Any] = {}
    for i in range(HOOK_SLOTS):
        law = users[i] if i < len(users) else None
        # an empty slot tests a flag and calls a no-op: ADAPTIVE's, any will do
        names[f"_F{i}"] = ADAPTIVE if law is None else LAW_FLAG[law.name]
        names[f"_H{i}"] = law.hooks[point] if law is not None and point in law.hooks else none
        # the law's first slot of I (its hooks read I[lb + laws.base.law_slots(...)...])
        names[f"_C{i}"] = 0 if law is None else LAW_SLOTS[law.name].z
        for prefix, value in (extra(law) if extra is not None else {}).items():
            names[f"{prefix}{i}"] = value
    tag = "_".join(law.name for law in users) or "none"
    return jit(rebind(template, f"{point}_hooks_{tag}", **names))


reference_hooks = hook_point(hook_template(
    "_reference_hooks", "z, W, I, F, out, row", "_H{i}(z, W, I, F, out, row, _C{i})",
    'The registered laws\' terms of ``dx_r/dt`` into ``out[row, n:2n]`` (hook point ``"reference"``).', globals()),
    "reference", no_hook)
forcing_hooks = hook_point(hook_template(
    "_forcing_hooks", "W, I, F", "_H{i}(W, I, F, _C{i})",
    'The registered laws\' terms of the reference model\'s forcing at ``W[O_F0:]`` (hook point ``"forcing"``).',
    globals()), "forcing", no_hook)
input_hooks = hook_point(hook_template(
    "_input_hooks", "z, W, I, F", "_H{i}(z, W, I, F, _C{i})",
    'The registered laws\' inputs added to ``u`` in ``W`` (hook point ``"input"``, after the nominal control, '
    'before the actuators).', globals()), "input", no_hook)
rhs_hooks = hook_point(hook_template(
    "_rhs_hooks", "Am, z, W, I, F, dtk, out, row", "_H{i}(Am, z, W, I, F, dtk, out, row, _C{i})",
    'The registered laws\' own states\' derivatives into ``out[row]`` (hook point ``"rhs"``, after the loop\'s '
    'own terms).', globals()), "rhs", no_hook)
sample_hooks = hook_point(hook_template(
    "_sample_hooks", "k, t, z, I, F, W, keep, oex", "_H{i}(k, t, z, I, F, W, keep, oex, _C{i})",
    'The registered laws\' work at sample ``k`` of the continuous loop and their outputs in ``oex[k]`` when '
    '``keep`` (hook point ``"sample"``); True when a law changed a state.', globals(), changed=True),
    "sample", _no_sample_hook)
adaptation_hooks = hook_point(hook_template(
    "_adaptation_hooks", "th, tho, W, I, F, out, row, o0", "_H{i}(th, tho, W, I, F, out, row, o0, _C{i})",
    'The registered laws\' terms of ``dTheta/dt`` added to ``out[row, o0:]`` (hook point ``"adaptation"``, '
    'before projection).', globals()), "adaptation", no_hook)


@inline
def loop_rhs(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row):
    """``out[row] = dz/dt`` of one closed loop, ``z = [x; x_r; vec(Theta)]`` (then ``[e_D; vec(K_D)]``
    with the augmented error, then each added law's states, see :func:`layout`),
    at ``t_k + dtk``.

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
    input_hooks(z, W, I, F)
    uo = z.shape[0] - m  # the lagged actuators' states, last in z (when F[LAG])
    actuator_limits(W, I, F, z, uo)
    if F[HAS_NL] != 0:
        if F[SAME_BASIS] != 0:  # the plant's basis is the controller's: reuse phi(x)
            o_pp, o_xi = I[O_PHIP], I[O_XI]
            for c in range(I[P_]):
                W[o_pp + c] = W[o_xi + m + c]
        else:
            features(pplan, z, 0, W, I[O_PHIP])
    plant_rhs(z, 0, W, I, F, A, B, E, D, BrTh, Brd, out, row, 0)
    reference_rhs(Am, z, n, W, I, dtk, out, row, n)
    if F[CRM] != 0:
        crm_term(W, I, z, 0, z, n, out, row, n)
    reference_hooks(z, W, I, F, out, row)
    if F[ADAPTIVE] != 0:
        ea = 2 * n + m * I[Q_]  # e_D, when the loop carries the augmented error
        adaptation_error(z, 0, z, n, z, ea, W, I, F)
        gain_error(G, W, I[O_EA], W, I)
        adaptation_rhs(W, I, F, mask, sigma, z, 2 * n, out, row, 2 * n)
        if F[AUG] != 0:
            augmented_rhs(Am, z, ea, W, I, F, out, row, ea)
    else:
        for idx in range(2 * n, z.shape[0]):
            out[row, idx] = 0.0
    rhs_hooks(Am, z, W, I, F, dtk, out, row)
    if F[LAG] != 0:
        lag_rhs(z, uo, W, I, out, row)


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
