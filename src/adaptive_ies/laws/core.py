"""The loop's own slots: what every law's compiled hooks may read, below the simulation layer.

The int layout vector ``I`` starts with the run's sizes (``N_`` .. ``Q_``) and the work vector's
block starts of the loop itself (``O_R`` .. ``O_PAR``, laid out by
:func:`adaptive_ies.simulation.equations.layout`; see the comment there), then ``W_SIZE``; the
added laws' slots follow (:func:`adaptive_ies.laws.registry.slot_table`). The flag vector ``F``
starts with the loop's own flags (:data:`CORE_FLAGS`), then one per registered law. A law's
module reads these names; the numbers are written only here.
"""

from __future__ import annotations

from .._lazy import njit

__all__ = ["CORE_FLAGS", "PARAMS", "reference_rhs"]

N_, M_, P_, PP_, K_, Q_ = range(6)
(O_R, O_XI, O_U, O_PHIP, O_GE, O_W, O_TG, O_R0, O_RS, O_F0, O_FS, O_W0, O_WS, O_UC, O_DU, O_EA, O_XC, O_X0, O_XS,
 O_LO, O_HI, O_RATE, O_TAU, O_TL, O_TP, O_L, O_BR, O_PB, O_GD, O_E0, O_RAD, O_PAR, W_SIZE) = range(6, 39)
#: the loop's own flags, first in ``F`` (each registered law's follows, :data:`adaptive_ies.laws.registry.NAMES`)
CORE_FLAGS = ("has_nl", "adaptive", "same_basis", "has_d", "leaky", "clip", "emod", "deadzone", "proj", "crm", "aug",
              "lag")
#: the scalars of the loop's own constants at ``O_PAR`` (Modifications.packed's order): the
#: e-modification gain and the projection boundary layer
PARAMS = ("e_mod", "proj_eps")
MU, EPS = (PARAMS.index(name) for name in ("e_mod", "proj_eps"))
HAS_NL, ADAPTIVE, SAME_BASIS, HAS_D, LEAKY, CLIP, EMOD, DEADZONE, PROJ, CRM, AUG, LAG = range(len(CORE_FLAGS))

# the loop's compiled terms a law's hooks may call (as the loop's own equations do)
jit = njit(cache=True, forceinline=True, no_cfunc_wrapper=True)


@jit
def reference_rhs(Am, z, zo, W, I, dtk, out, row, o0):
    """``out[row, o0:o0+n] = A_m x_r + f``, ``x_r = z[zo:zo+n]``, forcing linear over the interval: ``f = f0 + dtk fs``."""
    n, o_f0, o_fs = I[N_], I[O_F0], I[O_FS]
    for i in range(n):
        s = W[o_f0 + i] + dtk * W[o_fs + i]
        for j in range(n):
            s += Am[i, j] * z[zo + j]
        out[row, o0 + i] = s
