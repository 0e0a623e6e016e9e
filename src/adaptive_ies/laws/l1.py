"""The L1 augmentation (Hovakimyan & Cao) declared as a law of the loop, with its equations.

* Between the samples (hook ``"rhs"``, :func:`l1_rhs_at`): the predictor, the projection law (or the
  piecewise law's held estimates) and the low-pass filter; with the predictor on the applied input
  the actuators' shortfall first (:func:`l1_shortfall_at`).
* Its input (hook ``"input"``, :func:`l1_input_at`): the filter's output ``u_ad`` added to ``u``.
* At the samples (hook ``"sample"``, :func:`l1_sample_at`): the piecewise-constant law, and the L1
  states as the continuous loop's outputs.

Each takes ``lb``, the law's first slot of ``I`` (the ``_at`` of their names).

Its design is :mod:`adaptive_ies.control.l1`. Size: the low-pass filter's ``order`` (1 or 2). Every
slot is read as ``I[lb + SLOTS...]`` (``lb``: the law's first slot of ``I``, which the hook points
pass; :func:`adaptive_ies.laws.base.law_slots`), every scalar by its name in :data:`SCALARS`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._lazy import njit
from ..control.projection import projection_block
from .base import Block, Dims, Law, law_slots, offsets, split, total
from .core import CLIP, LAG, M_, N_, O_DU, O_U, O_UC, reference_rhs

__all__ = ["L1", "STATES", "SCALARS", "SLOTS", "SCENARIO_KEYS", "l1_input_at", "l1_rhs_at", "l1_shortfall_at",
           "l1_sample_at"]

jit = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)

#: The L1 states in ``z``: the predictor ``xhat``, the estimates ``Thetahat`` (m n, row-major) and
#: ``sigmahat``, the piecewise law's full ``sigmahat`` and the filter (order states per input).
STATES = (
    Block("xhat", lambda d: d["n"]),
    Block("theta", lambda d: d["m"] * d["n"], lambda d: (d["m"], d["n"])),
    Block("sigma", lambda d: d["m"]),
    Block("sigma_full", lambda d: d["n"]),
    Block("filter", lambda d: d["order"] * d["m"]),
)
#: The scalars of the constant block ``scalars``, in :meth:`L1Design.packed
#: <adaptive_ies.control.l1.L1Design.packed>`'s order: adaptation gain, Theta and sigma bounds,
#: projection boundary layer, filter damping, and the law (1: piecewise-constant, 0: projection).
SCALARS = ("gain", "theta_max", "sigma_max", "eps", "zeta", "law")
#: its run constants (L1Design.packed): the scalars, the bandwidths, P B_m, B_m, the piecewise
#: gain, B_m^+, the projection centres and the predictor's input
CONSTANTS = (
    Block("scalars", lambda d: len(SCALARS)),
    Block("omega", lambda d: d["m"]),
    Block("PB", lambda d: d["n"] * d["m"]),
    Block("B_m", lambda d: d["n"] * d["m"]),
    Block("pwc", lambda d: d["n"] * d["n"]),
    Block("B_pinv", lambda d: d["m"] * d["n"]),
    Block("centres", lambda d: d["m"] * d["n"] + d["m"]),
    # 1: the predictor integrates the applied adaptive share u_ad + (u - u_cmd) (L1Settings.predictor_input)
    Block("input", lambda d: 1),
)
SIZES = ("order",)
#: its slots of ``I`` relative to its first (``lb``)
SLOTS = law_slots(SIZES, STATES, CONSTANTS)
_Z, _ZN, _OUT, _ORD = SLOTS.z, SLOTS.zn, SLOTS.out, SLOTS.size["order"]
_THETA, _SIGMA, _SFULL, _FILTER = (SLOTS.state[name] for name in ("theta", "sigma", "sigma_full", "filter"))
_LS, _LW, _LPB, _LBM, _LPW, _LBP, _LTC, _LIN = (SLOTS.const[b.name] for b in CONSTANTS)
_GAIN, _TMAX, _SMAX, _EPS, _ZETA, _LAW = (SCALARS.index(name) for name in ("gain", "theta_max", "sigma_max", "eps",
                                                                          "zeta", "law"))


@jit
def l1_input_at(z, W, I, lb):
    """Add the L1 augmentation's input ``u_ad`` (the filter's output) to ``u`` in ``W``."""
    m, order = I[M_], I[lb + _ORD]
    chi, o_u = I[lb + _Z] + I[lb + _FILTER], I[O_U]
    for a in range(m):
        W[o_u + a] += z[chi + order * a]


@jit
def l1_rhs_at(Am, z, zl, W, I, dtk, out, row, lb):
    """The L1 augmentation's states (Hovakimyan & Cao) into ``out[row, zl:]`` (``zl``: where they start in ``z``), ``x = z[:n]``:

    * predictor ``dxhat/dt = A_m xhat + f + B_m (u_ad + Thetahat x + sigmahat)`` (``f`` the
      reference model's forcing), with the piecewise law ``A_m xhat + f + B_m u_ad + sigmahat_full``;
      with the predictor on the applied input (``L1Settings.predictor_input = "applied"``) ``u_ad``
      is the applied adaptive share ``u_ad + du``, ``du = u - u_cmd`` the actuators' shortfall in
      ``W[O_DU:]`` (the continuous loop writes it at each stage, the online controller holds the
      last interval's ``u_applied - u_cmd``);
    * projection law ``dThetahat_a/dt = Gamma Proj(Thetahat_a, -(xtilde^T P B_m)_a x)``,
      ``dsigmahat_a/dt = Gamma Proj(sigmahat_a, -(xtilde^T P B_m)_a)``, ``xtilde = xhat - x``, each
      row and entry on its ball around the centres; with the piecewise law the estimates are held
      (set at the samples, :func:`l1_sample_at`);
    * the filter ``u_ad = C(s) v``, ``v = -(Thetahat x + sigmahat)``: per input
      ``omega/(s + omega)`` or ``omega^2/(s^2 + 2 zeta omega s + omega^2)`` (DC gain 1).
    """
    n, m, order = I[N_], I[M_], I[lb + _ORD]
    th, sg, sf, chi = zl + I[lb + _THETA], zl + I[lb + _SIGMA], zl + I[lb + _SFULL], zl + I[lb + _FILTER]
    o_ls, o_lw, o_pb, o_bm, o_tc = I[lb + _LS], I[lb + _LW], I[lb + _LPB], I[lb + _LBM], I[lb + _LTC]
    piecewise = W[o_ls + _LAW] != 0.0
    applied = W[I[lb + _LIN]] != 0.0
    o_du = I[O_DU]
    reference_rhs(Am, z, zl, W, I, dtk, out, row, zl)
    for i in range(n):
        s = z[sf + i]
        for a in range(m):
            eta = 0.0
            if not piecewise:  # the piecewise law's estimate enters as sigmahat_full
                eta = z[sg + a]
                for j in range(n):
                    eta += z[th + a * n + j] * z[j]
            u_ad = z[chi + order * a]
            if applied:  # the share the actuators applied: the shortfall is not the plant's uncertainty
                u_ad += W[o_du + a]
            s += W[o_bm + i * m + a] * (u_ad + eta)
        out[row, zl + i] += s
    gamma, tmax, smax, eps = W[o_ls + _GAIN], W[o_ls + _TMAX], W[o_ls + _SMAX], W[o_ls + _EPS]
    for a in range(m):
        if piecewise:
            for j in range(n):
                out[row, th + a * n + j] = 0.0
            out[row, sg + a] = 0.0
            continue
        s = 0.0
        for i in range(n):
            s += (z[zl + i] - z[i]) * W[o_pb + i * m + a]
        for j in range(n):
            out[row, th + a * n + j] = -s * z[j]
        out[row, sg + a] = -s
        projection_block(z, th, out[row], th, W, o_tc, 1, n, a * n, (a + 1) * n, tmax, eps)
        if smax > 0.0:
            projection_block(z, sg, out[row], sg, W, o_tc + m * n, 1, m, a, a + 1, smax, eps)
        for j in range(n):
            out[row, th + a * n + j] *= gamma
        out[row, sg + a] *= gamma if smax > 0.0 else 0.0  # sigma_max = 0: no sigmahat
    for i in range(n):
        out[row, sf + i] = 0.0
    zeta = W[o_ls + _ZETA]
    for a in range(m):
        v = -z[sg + a]
        for j in range(n):
            v -= z[th + a * n + j] * z[j]
        w = W[o_lw + a]
        if order == 1:
            out[row, chi + a] = w * (v - z[chi + a])
        else:
            c = chi + 2 * a
            out[row, c] = z[c + 1]
            out[row, c + 1] = w * w * (v - z[c]) - 2.0 * zeta * w * z[c + 1]


@jit
def l1_shortfall_at(W, I, F, lb):
    """``du = u - u_cmd`` into ``W[O_DU:]`` for an L1 predictor on the applied input (the continuous
    loop, after the actuators' limits): zero without an actuator model, where ``u = u_cmd``."""
    if W[I[lb + _LIN]] == 0.0:
        return
    o_u, o_uc, o_du = I[O_U], I[O_UC], I[O_DU]
    limited = F[CLIP] != 0 or F[LAG] != 0  # else u_cmd is not kept, and u is the command
    for a in range(I[M_]):
        W[o_du + a] = W[o_u + a] - W[o_uc + a] if limited else 0.0


@njit(cache=True)
def l1_sample_at(x, xh, xho, I, W, lb):
    """The piecewise-constant L1 law at a sample: ``sigmahat_full = -Phi(T_s)^-1 e^{A_m T_s} (xhat - x)``
    and ``sigmahat = B_m^+ sigmahat_full`` into the L1 states ``xh[xho:]`` (layout of :func:`l1_rhs_at`).
    Returns False (and changes nothing) with the projection law."""
    if W[I[lb + _LS] + _LAW] == 0.0:
        return False
    n, m = I[N_], I[M_]
    sg, sf = xho + I[lb + _SIGMA], xho + I[lb + _SFULL]
    o_pw, o_bp = I[lb + _LPW], I[lb + _LBP]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += W[o_pw + i * n + j] * (xh[xho + j] - x[j])
        xh[sf + i] = acc
    for a in range(m):
        acc = 0.0
        for i in range(n):
            acc += W[o_bp + a * n + i] * xh[sf + i]
        xh[sg + a] = acc
    return True


@jit
def _input_hook(z, W, I, F, lb):
    """Hook ``"input"``: :func:`l1_input_at`."""
    l1_input_at(z, W, I, lb)


@jit
def _rhs_hook(Am, z, W, I, F, dtk, out, row, lb):
    """Hook ``"rhs"`` (the continuous loop): the shortfall, then :func:`l1_rhs_at`."""
    l1_shortfall_at(W, I, F, lb)
    l1_rhs_at(Am, z, I[lb + _Z], W, I, dtk, out, row, lb)


@jit
def _sample_hook(k, t, z, I, F, W, keep, oex, lb):
    """Hook ``"sample"`` (the continuous loop): :func:`l1_sample_at`, then its outputs (its states) in
    ``oex[k]`` when ``keep``; True when a state changed."""
    zl = I[lb + _Z]
    changed = l1_sample_at(z, z, zl, I, W, lb)
    if keep:
        c = I[lb + _OUT]
        for j in range(I[lb + _ZN]):
            oex[k, c + j] = z[zl + j]
    return changed


#: ``[controller]`` keys of ``kind = "l1"``: their types and the :class:`~adaptive_ies.control.l1.L1Settings`
#: field each sets (``gamma`` is the adaptation gain, ``q_lyap`` the predictor's Q)
SCENARIO_KEYS = {
    "bandwidth": ("number|vector", "bandwidth"), "filter_order": ("int", "filter_order"), "zeta": ("number", "zeta"),
    "gamma": ("number", "gain"), "theta_max": ("number", "theta_max"), "sigma_max": ("number", "sigma_max"),
    "eps": ("number", "eps"), "law": ("str", "law"), "sample_period": ("number", "sample_period"),
    "q_lyap": ("number|vector", "q_lyap"), "lipschitz": ("number", "lipschitz"),
    "predictor_input": ("str", "predictor_input"),
}


def _from_kind(keys: dict[str, Any], plant: Any, tracker: Any, reference: Any, basis: Any) -> Any:
    """The L1 controller of ``kind = "l1"`` from its keys (:data:`SCENARIO_KEYS`)."""
    # the design layer, imported only when a scenario builds an L1 controller
    from ..control.l1 import L1Settings
    from ..control.mrac import l1_controller

    settings = L1Settings(**{SCENARIO_KEYS[k][1]: v for k, v in keys.items()})
    return l1_controller(plant, settings, tracker=tracker, reference=reference, basis=basis)


def _condition(design: Any) -> tuple[str, str, dict[str, Any]]:
    """The L1 design condition ``||G||_L1 L < 1`` (Hovakimyan & Cao, Sec. 2.1) of ``adaptive-ies check``:
    :func:`~adaptive_ies.control.l1.check_l1_condition`'s numbers and verdict."""
    from ..control.l1 import check_l1_condition  # the design layer, imported only when checked

    c = check_l1_condition(design)
    return "l1_condition", "L1 design condition", {"norm": c.norm, "lipschitz": c.lipschitz, "value": c.value,
                                                   "passed": c.passed, "message": c.message}


def _none_constants(d: Dims) -> np.ndarray:
    """The constants of a run without L1 in a batch with it: no gain, no filter, and finite
    projection bounds (never reached)."""
    out = np.zeros(total(CONSTANTS, d))
    at = offsets(CONSTANTS, d)["scalars"]
    for name, value in (("theta_max", 1.0), ("sigma_max", 1.0), ("eps", 0.1)):
        out[at + SCALARS.index(name)] = value
    return out


# ------------------------------------------------------------------ its online form
# The online controller (adaptive_ies.online.kernel.step_core) keeps the block ``l1`` =
# ``[x; L1 states]`` at int(C[cb]): the measured state at the last call, then the states at
# ``I[lb + z] = n`` (the online layout). It integrates the block over each good interval by DOPRI5
# over the hook "online_rhs", ``x`` linear between the measurements; during a fault the states are
# frozen, and the first good call after it restarts the predictor at the measurement.


@jit
def _online_rhs(Am, z, W, I, F, dtk, out, row, lb):
    """Hook ``"online_rhs"``: :func:`l1_rhs_at` over ``z = [x; L1 states]``, the shortfall ``du`` of
    the interval just ended held in ``W[O_DU:]``."""
    l1_rhs_at(Am, z, I[lb + _Z], W, I, dtk, out, row, lb)


@jit
def _online_sample(S, th, C, I, F, W, t, x, new, advanced, lb, cb):
    """Hook ``"online_sample"``: the measurement into the block, the predictor restarted at it when no
    good interval led to this call (the first call, or the first good one after a fault), then the
    piecewise law (:func:`l1_sample_at`)."""
    n, at = I[N_], int(C[cb])
    zl = at + I[lb + _Z]
    for j in range(n):
        S[at + j] = x[j]
        if not advanced:
            S[zl + j] = x[j]
    l1_sample_at(x, S, zl, I, W, lb)


@jit
def _online_input(S, C, I, F, W, lb, cb):
    """Hook ``"online_input"``: :func:`l1_input_at` over the block."""
    l1_input_at(S[int(C[cb]):], W, I, lb)


def _online_outputs(blocks: Any, d: Dims) -> dict[str, np.ndarray]:
    """Its outputs (:data:`STATES`, as copies) from its online block, after the measured state."""
    return split(STATES, blocks["l1"][d["n"]:], d)


def _rearm(blocks: Any, x_good: np.ndarray, d: Dims) -> None:
    """At the supervisor's rearm the predictor restarts at the last good measurement (its input was
    off and its states frozen while the nominal controller acted)."""
    n = d["n"]
    blocks["l1"][n:2 * n] = x_good


L1 = Law(
    name="l1",
    title="L1 augmentation",
    sizes=SIZES,
    constants=CONSTANTS,
    states=STATES,
    # the online controller keeps the measured state at the last call before the L1 states
    online=(Block("l1", lambda d: d["n"] + total(STATES, d)),),
    checkpoint_sizes=(Block("l1", lambda d: total(STATES, d)),),
    # its states follow the measured state in its online block, which "online_rhs" integrates
    online_z=lambda d: d["n"],
    online_outputs=_online_outputs,
    rearm=_rearm,
    outputs=STATES,
    output_prefix="l1_",
    # a driver without L1 rebinds these to stubs (its hooks call them)
    stubs=("l1_input_at", "l1_shortfall_at", "l1_rhs_at"),
    attribute="l1",
    in_fmu=True,
    samples=True,
    period=lambda design: float(design.settings.sample_period) if design.settings.law == "piecewise" else None,
    sizes_of=lambda design: (int(design.settings.filter_order),),
    none_constants=_none_constants,
    # the predictor starts at the plant's state, the estimates and the filter at zero
    initial=lambda x0, d: np.hstack([x0, np.zeros((x0.shape[0], total(STATES, d) - d["n"]))]),
    hooks={"input": _input_hook, "rhs": _rhs_hook, "sample": _sample_hook, "online_rhs": _online_rhs,
           "online_sample": _online_sample, "online_input": _online_input},
    kind="l1",
    scenario_keys={key: kind for key, (kind, _) in SCENARIO_KEYS.items()},
    from_kind=_from_kind,
    condition=_condition,
)
