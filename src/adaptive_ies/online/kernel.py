"""The per-call arithmetic of :class:`~adaptive_ies.online.controller.OnlineController`.

:func:`step_core` is one controller call: fault classification, the reference model over the
elapsed interval, the adaptive law, the control law and the fault ride-through. The loop's
equations it uses are those of every other path (:mod:`adaptive_ies.simulation.equations`): the
reference model is integrated by the same DOPRI5 (:data:`adaptive_ies.simulation.kernel.dopri5_reference`)
over the same forcing (:func:`~adaptive_ies.simulation.equations.forcing`)
with ``r`` linear between the calls, the adaptive law's forcing ``-(G e) (mask * xi)^T`` is
integrated by the trapezoid rule over the samples with the exact leakage factor ``exp(-sigma dt)``
(the error is only known at the samples), and ``u = Theta xi`` is the same regressor and control
law. numba compiles it (``cache=True``).

Everything the controller remembers lives in one flat state vector ``S`` and everything it was
designed with in one flat constant vector ``C``. The layouts are below. Where each block starts
is computed once, by :func:`state_offsets` and :func:`pack_constants`, and stored in ``C``'s head,
so the kernel reads the offsets instead of working them out again.

State ``S`` (``HEAD`` scalars at the named slots ``T`` .. ``FAULTS``, then blocks)::

    0 t   1 started   2 has_e   3 has_u   4 has_x_good   5 mode (0 ok, 1 fault, 2 recover)
    6 steps   7 t_meas   8..11 fault counts (missing, nonfinite, stale, out_of_range)
    x_r (n) | Theta (m q, row-major) | r (m) | e (n) | xi (q) | u (m) | x_good (n) | offset (m) | w (k)
    | e_D (n) | K_D (m m) | each registered law's online blocks (adaptive_ies.laws): s (n) | history stack
    | x (n), L1 states

The laws' blocks are declared by the laws (their ``online`` blocks, :func:`law_blocks`) and empty
unless the controller has the law (concurrent learning's nominal-model integral ``s`` and history
stack, L1's measured state at the last call followed by its states).

Constants ``C`` (``CHEAD`` head entries, then blocks)::

    HEAD_FIELDS (n, m, q, p, adaptive, sigma, max_age, bounded, has_rate, fallback_nominal, has_x_r0, rtol:
    read by their names C_N .. C_RTOL) | the start of each block of S (STATE_BLOCKS, read as C[AT_XR] ..)
    | the start of each block of C (CONST_BLOCKS, C[AT_KR] ..)
    K_r (m n) | G (m n) | mask (q) | lower (n) | upper (n) | rate (m) | x_r0 (n) | A_m (n n) | B_m (n m)
    d_m (n) | E_m (n k)

``w`` in ``S`` holds the measured exogenous inputs of the last call; ``e`` the adaptation error
there (``x - x_r``, or ``e_u = x - x_r - e_D`` with the augmented error, whose ``e_D`` and
``K_D`` follow). The law's modifications (:mod:`adaptive_ies.control.modifications`) are the
run constants of the work vector ``W`` (from ``O_LO`` on, written once by the controller) and
the flags ``F`` (:func:`adaptive_ies.simulation.equations.flags`): the leakage, e-modification
and dead-zone scale the trapezoid's terms, projection acts on the interval's mean rate
``(Theta_new - Theta) / dt`` and then keeps each block in its ball; the closed-loop reference
model takes ``x`` linear between the calls; ``e_D`` is integrated with ``du = u_applied - u_cmd``
held over the interval and ``K_D`` by the trapezoid rule.

The added laws join a call at the online hook points (:data:`adaptive_ies.laws.base.ONLINE_HOOK_POINTS`,
bound to the registered laws' hooks by :func:`_online_point`; each law's online form is in its own
module of :mod:`adaptive_ies.laws`): over a good interval (from one accepted measurement to the
next) each law's first online block is integrated by DOPRI5 over its hook ``"online_rhs"`` and its
hook ``"online_interval"`` runs (:func:`interval_hooks`, after the reference model); ``"online_adapt"``
adds its term to the gain update before projection; ``"online_sample"`` runs at an accepted
measurement after the adaptation, ``"online_fault"`` at a rejected one, and ``"online_input"`` adds
its input to ``u`` after the control law. No law is named in this module.

The basis is the plan of :func:`adaptive_ies.simulation.loop.basis_plan`; features it does not
compile are evaluated by the caller and passed in ``phi_in``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._lazy import load_numba, njit
from ..simulation.equations import (
    AUG,
    LAW_SLOTS,
    M_,
    N_,
    P_,
    O_DU,
    O_EA,
    O_F0,
    O_GE,
    O_FS,
    O_RAD,
    O_TL,
    O_TP,
    O_X0,
    O_XS,
    PROJ,
    Q_,
    O_R,
    O_R0,
    O_RS,
    O_U,
    O_W,
    O_W0,
    O_WS,
    O_XI,
    PLAN_WIDTH,
    W_SIZE,
    adaptation_error,
    block_width,
    command,
    control_input,
    dead_zone_scale,
    forcing,
    forcing_hooks,
    gain_error,
    gd_du,
    hook_point,
    hook_template,
    no_hook,
    kd_input,
    leak_rate,
    pb_error,
    project_blocks,
    regressor,
)
from ..laws.base import law_slots, rebind
from ..laws.registry import LAWS, law_dims
from ..simulation.deferred import driver_jit
from ..simulation.kernel import (
    _instance,
    _layers,
    _rebind,
    dopri5_interval,
    dopri5_reference,
    first_reference,
    first_rhs,
    start_step_control,
)

# scalar slots of S
T, STARTED, HAS_E, HAS_U, HAS_X_GOOD, MODE, STEPS, T_MEAS, FAULTS = 0, 1, 2, 3, 4, 5, 6, 7, 8
HEAD = FAULTS + 4
#: the loop's own blocks of S, then each registered law's (its ``online`` blocks, registry order)
CORE_STATE_BLOCKS = ("x_r", "theta", "r", "e", "xi", "u", "x_good", "offset", "w", "e_d", "k_d")
STATE_BLOCKS = CORE_STATE_BLOCKS + tuple(b.name for law in LAWS for b in law.online)
CONST_BLOCKS = ("K_r", "G", "mask", "lower", "upper", "rate", "x_r0", "A_m", "B_m", "d_m", "E_m")
assert CONST_BLOCKS[CONST_BLOCKS.index("K_r") + 1] == "G"  # step_core views the two as one block
#: the scalars at the head of C, by name
HEAD_FIELDS = ("n", "m", "q", "p", "adaptive", "sigma", "max_age", "bounded", "has_rate", "fallback_nominal",
               "has_x_r0", "rtol")
C_N, C_M, C_Q, C_P, C_ADAPTIVE, C_SIGMA, C_MAX_AGE, C_BOUNDED, C_HAS_RATE, C_FALLBACK, C_HAS_XR0, C_RTOL = range(
    len(HEAD_FIELDS))
S_AT = len(HEAD_FIELDS)  # C[S_AT + i]: start of STATE_BLOCKS[i] in S
C_AT = S_AT + len(STATE_BLOCKS)  # C[C_AT + i]: start of CONST_BLOCKS[i] in C
CHEAD = C_AT + len(CONST_BLOCKS)
# the slots of C that hold each block's start, by name
(AT_XR, AT_TH, AT_R, AT_E, AT_XI, AT_U, AT_XG, AT_OFF, AT_W, AT_ED, AT_KD) = (
    S_AT + STATE_BLOCKS.index(name) for name in CORE_STATE_BLOCKS)
(AT_KR, AT_G, AT_MASK, AT_LO, AT_HI, AT_RATE, AT_X0, AT_AM, AT_BM, AT_DM, AT_EM) = (
    C_AT + i for i in range(len(CONST_BLOCKS)))
MODE_OK, MODE_FAULT, MODE_RECOVER = 0.0, 1.0, 2.0
# fault kinds, in the order of online.FAULT_KINDS
MISSING, NONFINITE, STALE, OUT_OF_RANGE = 0, 1, 2, 3
# return codes of step_core (and step_packed's BAD_SIZE: a vector of the wrong length, nothing changed)
OK, BAD_X_REF, BAD_U_REF, BAD_SIZE = 0, 1, 2, 3
# the head of step_packed's int buffer: where S, C, W, phi_in, out, w and u_app end in the float
# buffer (S starts at 0), and where I, F and the plan end in the int buffer (I starts at PACK_HEAD)
PACK_HEAD = 10


def pack_buffers(floats: tuple[np.ndarray, ...], ints: tuple[np.ndarray, ...]
                 ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """The float buffer ``[S | C | W | phi_in | out | w | u_app]`` and the int buffer ``[head | I | F
    | plan]`` of :func:`step_packed` from ``floats`` (those seven) and ``ints`` (``I, F, plan``), and
    views of the ten into the buffers (write through them: the kernel reads the buffers)."""
    ends = np.cumsum([a.size for a in floats])
    iends = PACK_HEAD + np.cumsum([a.size for a in ints])
    B = np.concatenate([np.asarray(a, dtype=np.float64).ravel() for a in floats])
    J = np.concatenate([ends, iends] + [np.asarray(a, np.int64).ravel() for a in ints]).astype(np.int64)
    starts, istarts = np.concatenate([[0], ends[:-1]]), np.concatenate([[PACK_HEAD], iends[:-1]])
    views = [B[a:b] for a, b in zip(starts, ends)] + [J[a:b] for a, b in zip(istarts, iends)]
    views[-1] = views[-1].reshape(-1, PLAN_WIDTH)
    return B, J, tuple(views)


def _starts(names: tuple[str, ...], sizes: tuple[int, ...], at: int) -> dict[str, int]:
    """Start index of each named block laid out from ``at`` (and ``"size"``, the end)."""
    off = {}
    for name, size in zip(names, sizes):
        off[name] = at
        at += size
    off["size"] = at
    return off


def law_blocks(n: int, m: int, q: int, k: int = 0, laws: dict[str, Any] | None = None) -> dict[str, int]:
    """The sizes of the registered laws' blocks of ``S`` (each law's ``online`` blocks, registry order;
    0 for a law the controller has not). ``laws``: the layout sizes of each law it has, by name."""
    laws, p = laws or {}, q - m - n - 1 - k
    return {b.name: (b.length(law_dims(law, n, m, p, k, laws[law.name])) if law.name in laws else 0)
            for law in LAWS for b in law.online}


def state_offsets(n: int, m: int, q: int, k: int = 0, *, laws: dict[str, Any] | None = None) -> dict[str, int]:
    """Start index of every block of ``S`` (and ``"size"``); ``laws``: the layout sizes of each
    registered law the controller has, by name (:func:`law_blocks`)."""
    sizes = (n, m * q, m, n, q, m, n, m, k, n, m * m) + tuple(law_blocks(n, m, q, k, laws).values())
    return _starts(STATE_BLOCKS, sizes, HEAD)


def pack_constants(n: int, m: int, q: int, p: int, k: int, *, adaptive: bool, sigma: float, max_age: float,
                   bounded: bool, rate: list[float] | None, fallback_nominal: bool, x_r0: list[float] | None,
                   rtol: float, K_r: np.ndarray, G: np.ndarray, mask: list[float], lower: list[float],
                   upper: list[float], A_m: np.ndarray, B_m: np.ndarray, d_m: np.ndarray,
                   E_m: np.ndarray, laws: dict[str, Any] | None = None) -> np.ndarray:
    """The constant vector ``C`` in the layout of the module docstring (``laws``: as :func:`state_offsets`)."""
    values = dict(n=n, m=m, q=q, p=p, adaptive=adaptive, sigma=sigma, max_age=max_age, bounded=bounded,
                  has_rate=rate is not None, fallback_nominal=fallback_nominal, has_x_r0=x_r0 is not None, rtol=rtol)
    head = [values[name] for name in HEAD_FIELDS]
    s_off = state_offsets(n, m, q, k, laws=laws)
    c_off = _starts(CONST_BLOCKS, (m * n, m * n, q, n, n, m, n, n * n, n * m, n, n * k), CHEAD)
    head += [s_off[key] for key in STATE_BLOCKS] + [c_off[key] for key in CONST_BLOCKS]
    flat = lambda a: np.asarray(a, dtype=float).reshape(-1).tolist()  # noqa: E731
    return np.array([float(v) for v in head] + flat(K_r) + flat(G) + list(mask) + list(lower) + list(upper)
                    + list(rate or [0.0] * m) + list(x_r0 or [0.0] * n) + flat(A_m) + flat(B_m) + flat(d_m)
                    + flat(E_m))


@njit(cache=True, inline="always")
def _matrix(C, at, rows, cols):
    """The block of ``C`` at ``at`` as a (rows, cols) view.

    Inlined by numba into its callers: the layers are compiled without numba's reference counts
    (:mod:`~adaptive_ies.simulation.deferred`), and such a function may not return a new view.
    """
    return C[at:at + rows * cols].reshape(rows, cols)


def scratch_size(n: int, m: int, q: int = 0, laws: int = 0) -> int:
    """Entries :func:`step_core` needs after the equations' work vector (``I[W_SIZE]``); ``laws``: the
    most that one of the controller's laws needs (:meth:`Law.online_scratch_size
    <adaptive_ies.laws.base.Law.online_scratch_size>`), from :func:`_laws_scratch` on."""
    return 7 * n + n + 6 + n + 2 * m + m * q + m * q + laws


@njit(cache=True, inline="always")
def _laws_scratch(I, n, m):
    """Where the laws' scratch starts in ``W``: after the integrator's and :func:`step_core`'s own."""
    return I[W_SIZE] + 9 * n + 6 + 2 * m + 2 * m * I[Q_]


@njit(cache=True)
def _integrate(z, zo, C, I, F, W, dt, n, Am, K2, none, Bm):
    """Advance ``z[zo:zo+n]`` over ``dt`` by :data:`dopri5_reference` with the forcing in ``W``.

    Its scratch lies after the work vector (no allocation per call); ``Am``, the stages ``K2``
    and the empty ``none`` and ``Bm`` are views made once per call by :func:`_reference_interval`,
    for both of the reference interval's integrations (``reshape`` calls a helper in compiled code).
    """
    at = I[W_SIZE]
    ztmp = W[at + 7 * n:at + 8 * n]
    ctl = W[at + 8 * n:at + 8 * n + 6]
    zero = W[at + 8 * n + 6:at + 9 * n + 6]
    for j in range(n):
        zero[j] = 0.0
    xr = z[zo:zo + n]
    P = (Am, Bm, Bm, zero, Bm, Am, Bm, zero, 0.0, none, none)
    first_reference(xr, K2, P, I, F, W, zero)
    rtol = C[C_RTOL]
    start_step_control(ctl, xr, K2[0], dt, rtol, 1e-2 * rtol)
    dopri5_reference(xr, K2, ztmp, 0.0, dt, dt, ctl, *P, I, F, W, zero, rtol, 1e-2 * rtol, 1e300, 1e12)


# ------------------------------------------------------------------ the laws' online hook points
# As the loop's (adaptive_ies.simulation.equations.hook_point): one source per hook point with
# HOOK_SLOTS slots (equations.hook_template), bound per registry to each law's hook (or a no-op), its
# flag (_F), its first slot of I (_C) and the slot of C that holds where its first online block
# starts in S (_B);
# the interval's slots also bind _R, the DOPRI5 integration of a law's first online block over its
# hook "online_rhs" (or a no-op). step_core calls the points; no law is named here.
_F0 = _F1 = _F2 = _F3 = 1
_C0 = _C1 = _C2 = _C3 = 0
_B0 = _B1 = _B2 = _B3 = 0
_H0 = _H1 = _H2 = _H3 = None
_R0 = _R1 = _R2 = _R3 = None
# a law's stage and block integrator's globals, bound per law by _block_integrator
_RHS: Any = None
_LB = 0
_DOPRI: Any = None
_FIRST: Any = None
#: the slot of a law's state count, relative to its first slot of I
_ZN = law_slots(()).zn
_hook = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)


def _law_stage(z, dtk, A, B, E, D, BrTh, Am, G, mask, sigma, plan, pplan, I, F, W, Brd, out, row):
    """``out[row] = dz/dt`` of a law's first online block ``z = [x; states]`` between two calls: ``x``
    linear over the interval (its slope ``W[O_XS:]``, integrated exactly), its states by the law's
    hook ``"online_rhs"`` (``_RHS``, at its first slot ``_LB``)."""
    o_xs = I[O_XS]
    for j in range(I[N_]):
        out[row, j] = W[o_xs + j]
    _RHS(Am, z, W, I, F, dtk, out, row, _LB)


def _law_block(S, C, I, F, W, dt, ws, lb, cb):
    """Advance a law's first online block ``[x; states]`` over a good interval by DOPRI5 over its
    stage (:func:`_law_stage`; ``_DOPRI``, ``_FIRST`` bound per law), from ``x`` at the interval's
    start (``W[O_X0:]``), with the forcing and ``x``'s slope in ``W`` and the scratch from ``W[ws:]``."""
    n = I[N_]
    at = int(C[cb])
    size = n + I[lb + _ZN]
    zl = S[at:at + size]
    o_x0 = I[O_X0]
    for j in range(n):
        zl[j] = W[o_x0 + j]
    c_am = int(C[AT_AM])
    Am = _matrix(C, c_am, n, n)
    K = W[ws:ws + 7 * size].reshape(7, size)
    ztmp = W[ws + 7 * size:ws + 8 * size]
    ctl = W[ws + 8 * size:ws + 8 * size + 6]
    none = I[:0].reshape(0, 1)
    Bm = _matrix(C, c_am, n, 0)
    empty = ztmp[:0]  # the loop's constants the stage does not read
    P = (Am, Bm, Bm, empty, Bm, Am, Bm, empty, 0.0, none, none)
    _FIRST(zl, K, P, I, F, W, empty)
    rtol = C[C_RTOL]
    start_step_control(ctl, zl, K[0], dt, rtol, 1e-2 * rtol)
    _DOPRI(zl, K, ztmp, 0.0, dt, dt, ctl, *P, I, F, W, empty, rtol, 1e-2 * rtol, 1e300, 1e12)


def _block_integrator(law: Any) -> Any:
    """:func:`_law_block` for ``law`` (its own DOPRI5 instance over its hook ``"online_rhs"``), or the no-op."""
    if law is None or "online_rhs" not in law.hooks:
        return no_hook
    stage = _hook(rebind(_law_stage, f"online_stage_{law.name}", _RHS=law.hooks["online_rhs"],
                         _LB=LAW_SLOTS[law.name].z))
    step = njit(cache=True, no_cfunc_wrapper=True)
    return njit(cache=True)(rebind(_law_block, f"online_block_{law.name}",
                                   _DOPRI=_instance(dopri5_interval, stage, f"online_{law.name}", step),
                                   _FIRST=_instance(first_rhs, stage, f"online_{law.name}", step)))


def _online_point(template: Any, point: str, none: Any, users: list[Any] | None = None, **extra: Any) -> Any:
    """:func:`~adaptive_ies.simulation.equations.hook_point` with each slot's ``_B`` (and ``extra``'s
    names: a function of the law, or of None for an empty slot)."""
    def names(law: Any) -> dict[str, Any]:
        out = {"_B": 0 if law is None else S_AT + STATE_BLOCKS.index(law.online[0].name)}
        out.update({prefix: fn(law) for prefix, fn in extra.items()})
        return out

    return hook_point(template, point, none, users, names)


interval_hooks = _online_point(hook_template(
    "_interval_hooks", "S, C, I, F, W, x, dt, ws",
    "_R{i}(S, C, I, F, W, dt, ws, _C{i}, _B{i}); _H{i}(S, C, I, F, W, x, dt, ws, _C{i}, _B{i})",
    "The laws' work over a good interval (from one accepted measurement to this one, ``x``): each law's first "
    'online block integrated over its hook ``"online_rhs"``, then its hook ``"online_interval"``.', globals()),
    "online_interval", no_hook, [law for law in LAWS if {"online_rhs", "online_interval"} & set(law.hooks)],
    _R=_block_integrator)
adapt_hooks = _online_point(hook_template(
    "_adapt_hooks", "S, th, C, I, F, W, dt", "_H{i}(S, th, C, I, F, W, dt, _C{i}, _B{i})",
    'The laws\' terms of the gain update over the interval, ``Theta = S[th:]`` (hook ``"online_adapt"``).',
    globals()), "online_adapt", no_hook)
sample_hooks = _online_point(hook_template(
    "_sample_hooks", "S, th, C, I, F, W, t, x, new, advanced",
    "_H{i}(S, th, C, I, F, W, t, x, new, advanced, _C{i}, _B{i})",
    'The laws\' work at an accepted measurement (hook ``"online_sample"``).', globals()), "online_sample", no_hook)
_call_hooks = hook_template(
    "_call_hooks", "S, C, I, F, W", "_H{i}(S, C, I, F, W, _C{i}, _B{i})",
    'The laws\' work at a call (hook ``"online_fault"``: a rejected measurement; ``"online_input"``: their '
    "inputs added to ``u`` in ``W``).", globals())
fault_hooks = _online_point(_call_hooks, "online_fault", no_hook)
input_hooks = _online_point(_call_hooks, "online_input", no_hook)


@njit(cache=True)
def _reference_interval(S, C, I, F, W, s_xr, dt, w_now, x, good, n, m, k, plan):
    """Advance the reference model ``x_r`` (and ``e_D``) in ``S`` over ``dt``, ``r`` linear between the
    calls, and over a good interval (from one accepted measurement to this one) the laws' states
    (:func:`interval_hooks`).

    ``W[O_R0:]`` holds ``r`` at the last call and ``W[O_R:]`` at this one; the forcing
    ``f = B_m r + d_m + E_m w`` is linear in between, as is ``x`` for a closed-loop reference model
    (from the last good measurement to ``x`` when this one is ``good``, else held). With the
    augmented error, ``de_D/dt = A_m e_D + L e_D + B_r K_D^T du`` with ``du`` (``W[O_DU:]``) held.
    The laws see the same forcing and ``x`` linear from the last good measurement to this one.
    ``plan`` is the basis plan, read only for its type (an empty slice of it is an unused argument
    of the reference's stages).
    """
    c_bm, c_dm, c_em = int(C[AT_BM]), int(C[AT_DM]), int(C[AT_EM])
    s_w, s_xg, s_ed = int(C[AT_W]), int(C[AT_XG]), int(C[AT_ED])
    Bm = _matrix(C, c_bm, n, m)
    dm = C[c_dm:c_dm + n]
    Em = _matrix(C, c_em, n, k)
    o_r0, o_rs, o_w0, o_ws, o_fs = I[O_R0], I[O_RS], I[O_W0], I[O_WS], I[O_FS]
    # the forcing at the last call, and its slope from the changes of r and w over the interval
    for a in range(m):
        W[o_rs + a] = W[I[O_R] + a] - W[o_r0 + a]
    for j in range(k):
        W[o_w0 + j] = S[s_w + j]
        W[o_ws + j] = w_now[j] - S[s_w + j]
    forcing(Bm, dm, Em, W, o_r0, o_w0, I[O_F0])
    forcing_hooks(W, I, F)  # the laws' terms, with du = u_applied - u_cmd held over the interval
    forcing(Bm, dm, Em, W, o_rs, o_ws, o_fs, False)
    for i in range(n):
        W[o_fs + i] = W[o_fs + i] / dt
    # x over the interval (a closed-loop reference model's, the laws'): from the last good
    # measurement, linear to this one
    o_x0, o_xs = I[O_X0], I[O_XS]
    held = S[HAS_X_GOOD] != 0.0
    for j in range(n):
        x0 = S[s_xg + j] if held else S[s_xr + j]
        W[o_x0 + j] = x0
        W[o_xs + j] = (x[j] - x0) / dt if (good and held) else 0.0
    c_am, at = int(C[AT_AM]), I[W_SIZE]
    Am, K2 = _matrix(C, c_am, n, n), _matrix(W, at, 7, n)
    none, Bm0 = plan[:0], Am[:, :0]  # the placeholders the reference's stages do not read, as slices
    _integrate(S, s_xr, C, I, F, W, dt, n, Am, K2, none, Bm0)
    if good and S[HAS_E] != 0.0:
        interval_hooks(S, C, I, F, W, x, dt, _laws_scratch(I, n, m))
    if F[AUG] != 0:
        o_f0, s_kd = I[O_F0], int(C[AT_KD])
        for i in range(n):
            W[o_f0 + i] = kd_input(S, s_kd, W, I, i)
            W[o_fs + i] = 0.0
            W[I[O_X0] + i] = 0.0  # the closed-loop term becomes + L e_D
            W[I[O_XS] + i] = 0.0
        _integrate(S, s_ed, C, I, F, W, dt, n, Am, K2, none, Bm0)


@njit(cache=True)
def keep_in_balls(th, tho, W, I):
    """Pull each projected block of ``Theta = th[tho:]`` back onto its ball if a sample step left it.

    Proj keeps a continuous-time estimate in the ball of radius ``theta_max``; one step of a
    sampled law can overshoot it by ``dt`` times the rate, so the sampled law ends with the
    radial projection onto that ball.
    """
    m, q = I[M_], I[Q_]
    o_rad, o_tp = I[O_RAD], I[O_TP]
    c0 = 0
    for b in range(5):
        width = block_width(b, I)
        radius = W[o_rad + b]
        if radius > 0.0 and width > 0:
            s = 0.0
            for a in range(m):
                for c in range(c0, c0 + width):
                    d = th[tho + a * q + c] - W[o_tp + a * q + c]
                    s += d * d
            if s > radius * radius:
                k = radius / math.sqrt(s)
                for a in range(m):
                    for c in range(c0, c0 + width):
                        idx = a * q + c
                        th[tho + idx] = W[o_tp + idx] + k * (th[tho + idx] - W[o_tp + idx])
        c0 += width


@njit(cache=True)
def step_core(S, C, I, F, W, plan, t, x, has_x, x_ref, u_ref, w_now, t_meas, has_t_meas, phi_in, u_app, has_u_app,
              out):
    """One controller call: advance ``S`` to time ``t`` and write the input to hold into ``out``.

    Parameters
    ----------
    S, C : ndarray
        State (updated in place) and constants (module docstring).
    I, F : ndarray of int
        Layout of the work vector and the law's flags (:func:`adaptive_ies.simulation.equations.layout`,
        :func:`~adaptive_ies.simulation.equations.flags`).
    W : ndarray
        Work vector, with its run constants from ``O_LO`` on and :func:`scratch_size` entries
        after ``I[W_SIZE]``.
    plan : ndarray of int, shape (p, 2)
        The basis plan; EXTERNAL features are taken from ``phi_in``.
    t : float
        Call time [s], finite and not before the last call (checked by the caller).
    x : ndarray (n,)
        Measurement [state units]; ignored when ``has_x`` is false (missing sample).
    x_ref, u_ref, w_now : ndarray (n,), (m,), (k,)
        References and measured exogenous inputs at ``t``.
    t_meas : float
        Measurement timestamp [s], used when ``has_t_meas``.
    phi_in : ndarray (p,)
        phi(x) computed by the caller for features the plan does not compile.
    u_app : ndarray (m,)
        The input the actuators applied since the last call (used when ``has_u_app``; else the
        last command is taken as applied). Only the augmented error uses it.
    out : ndarray (m,)
        Receives the input [input units].

    Returns
    -------
    int
        ``OK``, or ``BAD_X_REF`` / ``BAD_U_REF`` for a non-finite reference (``S`` untouched).
    """
    n = int(C[C_N])
    m = int(C[C_M])
    q = int(C[C_Q])
    p = int(C[C_P])
    k = w_now.shape[0]
    # block starts, in the order of STATE_BLOCKS and CONST_BLOCKS (written by pack_constants)
    s_xr, s_th, s_r, s_e = int(C[AT_XR]), int(C[AT_TH]), int(C[AT_R]), int(C[AT_E])
    s_xi, s_u, s_xg, s_off = int(C[AT_XI]), int(C[AT_U]), int(C[AT_XG]), int(C[AT_OFF])
    c_kr, c_mask, c_lo = int(C[AT_KR]), int(C[AT_MASK]), int(C[AT_LO])
    c_hi, c_rate, c_x0 = int(C[AT_HI]), int(C[AT_RATE]), int(C[AT_X0])
    s_w = int(C[AT_W])
    o_r, o_r0, o_xi, o_u, o_w = I[O_R], I[O_R0], I[O_XI], I[O_U], I[O_W]

    # operator errors first, before anything changes
    for j in range(n):
        if not math.isfinite(x_ref[j]):
            return BAD_X_REF
    for j in range(m):
        if not math.isfinite(u_ref[j]):
            return BAD_U_REF
    # K_r and G lie one after the other in C (CONST_BLOCKS): one view of both, each its rows
    KG = _matrix(C, c_kr, 2 * m, n)
    Kr = KG[:m]
    command(Kr, x_ref, 0, u_ref, 0, W, o_r)
    for a in range(m):
        W[o_r0 + a] = S[s_r + a]  # r at the last call
    for j in range(k):
        W[o_w + j] = w_now[j]

    # classify the measurement
    kind = -1
    if not has_x:
        kind = MISSING
    else:
        for j in range(n):
            if not math.isfinite(x[j]):
                kind = NONFINITE
                break
        if kind < 0 and has_t_meas and not (t_meas > S[T_MEAS] and t_meas <= t and t - t_meas <= C[C_MAX_AGE]):
            kind = STALE
        if kind < 0 and C[C_BOUNDED] != 0.0:
            for j in range(n):
                if x[j] < C[c_lo + j] or x[j] > C[c_hi + j]:
                    kind = OUT_OF_RANGE
                    break

    # reference model over the elapsed interval, r linear between the calls
    started = S[STARTED] != 0.0
    dt = t - S[T] if started else 0.0
    s_ed, s_kd = int(C[AT_ED]), int(C[AT_KD])
    if not started:
        for j in range(n):
            if C[C_HAS_XR0] != 0.0:
                S[s_xr + j] = C[c_x0 + j]
            elif kind < 0:
                S[s_xr + j] = x[j]
            else:
                S[s_xr + j] = x_ref[j]
    at = I[W_SIZE] + 9 * n + 6  # scratch after the integrator's: g0 (m), v0 (m), Y (m q)
    g0, v0 = W[at:at + m], W[at + m:at + 2 * m]
    o_du = I[O_DU]  # du = u_applied - u_cmd over the interval just ended (the augmented error)
    for a in range(m):
        W[o_du + a] = (u_app[a] - S[s_u + a]) if (has_u_app and S[HAS_U] != 0.0) else 0.0
        W[o_u + a] = u_app[a] if has_u_app else S[s_u + a]  # the input held over the interval (the laws')
    if started and dt > 0.0:
        _reference_interval(S, C, I, F, W, s_xr, dt, w_now, x, kind < 0, n, m, k, plan)
    for j in range(k):
        S[s_w + j] = w_now[j]  # the exogenous inputs of this call, for the next interval
    advanced = dt > 0.0 and S[HAS_E] != 0.0  # a good interval led here (with kind < 0)
    adapting = C[C_ADAPTIVE] != 0.0 and advanced

    if kind < 0:
        # regressor xi = [r; phi(x); x; 1; w], tracking error e = x - x_r
        for c in range(p):
            W[o_xi + m + c] = phi_in[c]  # EXTERNAL features; compiled ones are overwritten next
        regressor(W, I, plan, x, 0)
        o_ea, o_ge = I[O_EA], I[O_GE]
        if adapting:
            # trapezoid on the forcing -G e_a xi^T, exact leakage factor a towards Theta_c
            G = KG[m:]
            aug = F[AUG] != 0
            for i in range(n):  # the error at the last call
                W[o_ea + i] = S[s_e + i]
            s0 = dead_zone_scale(W, I, F)
            gain_error(G, W, o_ea, W, I)
            lam0 = leak_rate(W, I, F, C[C_SIGMA])
            for a in range(m):
                g0[a] = W[o_ge + a]
                if aug:
                    v0[a] = pb_error(W, I, a)
            adaptation_error(x, 0, S, s_xr, S, s_ed, W, I, F)  # and now
            s1 = dead_zone_scale(W, I, F)
            gain_error(G, W, o_ea, W, I)
            lam1 = leak_rate(W, I, F, C[C_SIGMA])
            a_leak = math.exp(-(0.5 * (lam0 * s0 + lam1 * s1)) * dt)
            h = 0.5 * dt
            o_tl = I[O_TL]
            proj = F[PROJ] != 0
            Y = W[at + 2 * m:at + 2 * m + m * q]
            old = W[at + 2 * m + m * q:at + 2 * m + 2 * m * q]
            if proj:
                for idx in range(m * q):
                    old[idx] = S[s_th + idx]
            for a in range(m):
                g0a = (s0 * g0[a]) * (a_leak * h)
                g1a = (s1 * W[o_ge + a]) * h
                for c in range(q):
                    if C[c_mask + c] != 0.0:
                        kk = s_th + a * q + c
                        tc = W[o_tl + a * q + c]
                        S[kk] = (tc + a_leak * (S[kk] - tc)) - (g0a * S[s_xi + c] + g1a * W[o_xi + c])
            adapt_hooks(S, s_th, C, I, F, W, dt)  # the laws' terms, before projection
            if proj:
                for idx in range(m * q):  # the interval's mean rate, projected
                    Y[idx] = (S[s_th + idx] - old[idx]) / dt
                    S[s_th + idx] = old[idx]
                project_blocks(S, s_th, Y, 0, W, I)
                for idx in range(m * q):
                    S[s_th + idx] += dt * Y[idx]
                keep_in_balls(S, s_th, W, I)
            if aug:  # K_D by the trapezoid rule, du held over the interval
                for b in range(m):
                    v1 = pb_error(W, I, b)
                    for a in range(m):
                        S[s_kd + a * m + b] += h * gd_du(W, I, a) * (v0[b] + v1)
        else:
            adaptation_error(x, 0, S, s_xr, S, s_ed, W, I, F)
        sample_hooks(S, s_th, C, I, F, W, t, x, dt > 0.0 or not started, advanced)
        for j in range(n):
            S[s_e + j] = W[o_ea + j]
            S[s_xg + j] = x[j]
        for c in range(q):
            S[s_xi + c] = W[o_xi + c]
        S[HAS_E] = 1.0
        S[HAS_X_GOOD] = 1.0
        S[T_MEAS] = t_meas if has_t_meas else t
        control_input(S, s_th, W, I)
        input_hooks(S, C, I, F, W)
        for a in range(m):
            out[a] = W[o_u + a]
    else:
        S[FAULTS + kind] += 1.0
        fault_hooks(S, C, I, F, W)
        S[HAS_E] = 0.0  # freeze: the next interval does not adapt either
        if C[C_FALLBACK] == 0.0 and S[HAS_U] != 0.0:  # hold the last applied input
            for a in range(m):
                out[a] = S[s_u + a]
        else:  # nominal law u = r - K_r x on the last good measurement (x_ref if none yet)
            for a in range(m):
                acc = W[o_r + a]
                for j in range(n):
                    xe = S[s_xg + j] if S[HAS_X_GOOD] != 0.0 else x_ref[j]
                    acc -= Kr[a, j] * xe
                out[a] = acc

    # rate limit while faulted, and a decaying offset back to the adaptive command afterwards
    faulted = kind >= 0
    if C[C_HAS_RATE] == 0.0 or S[HAS_U] == 0.0:
        S[MODE] = MODE_FAULT if faulted else MODE_OK
    elif faulted:
        S[MODE] = MODE_FAULT
        for a in range(m):
            step = C[c_rate + a] * dt
            out[a] = min(max(out[a], S[s_u + a] - step), S[s_u + a] + step)
    else:
        if S[MODE] == MODE_FAULT:  # first good call after a fault: start from the gap
            S[MODE] = MODE_RECOVER
            for a in range(m):
                S[s_off + a] = S[s_u + a] - out[a]
        if S[MODE] == MODE_RECOVER:
            left = False
            for a in range(m):
                d = S[s_off + a]
                d = math.copysign(max(abs(d) - C[c_rate + a] * dt, 0.0), d)
                S[s_off + a] = d
                out[a] += d
                if d != 0.0:
                    left = True
            if not left:
                S[MODE] = MODE_OK  # the adaptive command is reached again
    if S[MODE] != MODE_RECOVER:
        for a in range(m):
            S[s_off + a] = 0.0

    for a in range(m):
        S[s_u + a] = out[a]
        S[s_r + a] = W[o_r + a]
    S[T] = t
    S[STARTED] = 1.0
    S[HAS_U] = 1.0
    S[STEPS] += 1.0
    return OK


@njit(cache=True)
def _unpacked_step(B, J, t, x, has_x, x_ref, u_ref, t_meas, has_t_meas, has_u_app):
    """:func:`step_core` over the buffers of :func:`pack_buffers` (the views of the ten arrays in them).

    A layer below :func:`_packed` (as step_core is): compiled without numba's reference counts
    (:mod:`~adaptive_ies.simulation.deferred`), so its ten views of the buffers cost no atomic
    increment and decrement each per call, as they would in the driver."""
    S, C, W, phi_in, out = B[:J[0]], B[J[0]:J[1]], B[J[1]:J[2]], B[J[2]:J[3]], B[J[3]:J[4]]
    w_now, u_app = B[J[4]:J[5]], B[J[5]:J[6]]
    I, F = J[PACK_HEAD:J[7]], J[J[7]:J[8]]
    plan = J[J[8]:J[9]].reshape(-1, PLAN_WIDTH)
    if x.shape[0] != int(C[C_N]) or x_ref.shape[0] != int(C[C_N]) or u_ref.shape[0] != int(C[C_M]):
        return BAD_SIZE  # the caller's vectors are checked here, where it costs nothing
    return step_core(S, C, I, F, W, plan, t, x, has_x, x_ref, u_ref, w_now, t_meas, has_t_meas, phi_in, u_app,
                     has_u_app, out)


def _packed(B, J, t, x, has_x, x_ref, u_ref, t_meas, has_t_meas, has_u_app):
    """:func:`step_core` over the buffers of :func:`pack_buffers`: 5 arrays where it takes 13
    (numba's dispatch checks each argument's type on every call, so fewer arrays cost less)."""
    return _unpacked_step(B, J, t, x, has_x, x_ref, u_ref, t_meas, has_t_meas, has_u_app)


# The call compiled as the simulator's drivers are (simulation.deferred): step_core and everything it
# calls as IR-only layers (shared with the drivers where the same), optimised once here. Finalising
# each function on its own, as plain numba does, would optimise the tree again at every level
# above it, and the first step would pay for each of those passes.
step_packed = _rebind(_packed, _unpacked_step=_layers(_unpacked_step, {}, "online", {})[0])
step_packed.__name__ = step_packed.__qualname__ = "step_packed"
step_packed = driver_jit(cache=True, no_cfunc_wrapper=True)(step_packed)


def ready_step(B: np.ndarray, J: np.ndarray, n: int, m: int) -> None:
    """Compile :data:`step_packed` for its one signature (or load it from the cache), then let it compile
    nothing else: a call with other argument types (a list, an int or non-contiguous array) raises
    ``TypeError``, and the controller converts them, instead of numba compiling a variant mid-loop."""
    if not step_packed.overloads:
        x = np.zeros(n)
        step_packed.compile(tuple(load_numba().typeof(a) for a in (B, J, 0.0, x, True, x, np.zeros(m), 0.0, False, False)))
    step_packed.disable_compile()
