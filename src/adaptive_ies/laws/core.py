"""The loop's own slots: what every law's compiled hooks may read, below the simulation layer.

The int layout vector ``I`` starts with the run's sizes (``N_`` .. ``Q_``) and the work vector's
block starts of the loop itself (``O_R`` .. ``O_PAR``, laid out by
:func:`adaptive_ies.simulation.equations.layout`; see the comment there), then ``W_SIZE``; the
added laws' slots follow (:func:`adaptive_ies.laws.registry.slot_table`). The flag vector ``F``
starts with the loop's own flags (:data:`CORE_FLAGS`), then one per registered law. A law's
module reads these names; the numbers are written only here.
"""

from __future__ import annotations

__all__ = ["CORE_FLAGS"]

N_, M_, P_, PP_, K_, Q_ = range(6)
(O_R, O_XI, O_U, O_PHIP, O_GE, O_W, O_TG, O_R0, O_RS, O_F0, O_FS, O_W0, O_WS, O_UC, O_DU, O_EA, O_XC, O_X0, O_XS,
 O_LO, O_HI, O_RATE, O_TAU, O_TL, O_TP, O_L, O_BR, O_PB, O_GD, O_E0, O_RAD, O_PAR, W_SIZE) = range(6, 39)
#: the loop's own flags, first in ``F`` (each registered law's follows, :data:`adaptive_ies.laws.registry.NAMES`)
CORE_FLAGS = ("has_nl", "adaptive", "same_basis", "has_d", "leaky", "clip", "emod", "deadzone", "proj", "crm", "aug",
              "lag")
HAS_NL, ADAPTIVE, SAME_BASIS, HAS_D, LEAKY, CLIP, EMOD, DEADZONE, PROJ, CRM, AUG, LAG = range(len(CORE_FLAGS))
