"""The L1 augmentation (Hovakimyan & Cao) declared as a law of the loop.

Its equations are :func:`~adaptive_ies.simulation.equations.l1_input`,
:func:`~adaptive_ies.simulation.equations.l1_rhs` (between the samples) and
:func:`~adaptive_ies.simulation.laws.l1_sample` (the piecewise-constant law at the samples); its
design is :mod:`adaptive_ies.control.l1`. Size: the low-pass filter's ``order`` (1 or 2).
"""

from __future__ import annotations

import numpy as np

from .base import Block, Dims, Law, total

__all__ = ["L1", "STATES"]

#: The L1 states in ``z``: the predictor ``xhat``, the estimates ``Thetahat`` (m n, row-major) and
#: ``sigmahat``, the piecewise law's full ``sigmahat`` and the filter (order states per input).
STATES = (
    Block("xhat", lambda d: d["n"]),
    Block("theta", lambda d: d["m"] * d["n"], lambda d: (d["m"], d["n"])),
    Block("sigma", lambda d: d["m"]),
    Block("sigma_full", lambda d: d["n"]),
    Block("filter", lambda d: d["order"] * d["m"]),
)

L1 = Law(
    name="l1",
    title="L1 augmentation",
    sizes=("order",),
    # L1Design.packed: gain, Theta and sigma bounds, projection eps, filter damping, law; the
    # bandwidths, P B_m, B_m, the piecewise gain, B_m^+, the projection centres and the predictor's input
    constants=(
        Block("scalars", lambda d: 6),
        Block("omega", lambda d: d["m"]),
        Block("PB", lambda d: d["n"] * d["m"]),
        Block("B_m", lambda d: d["n"] * d["m"]),
        Block("pwc", lambda d: d["n"] * d["n"]),
        Block("B_pinv", lambda d: d["m"] * d["n"]),
        Block("centres", lambda d: d["m"] * d["n"] + d["m"]),
        # 1: the predictor integrates the applied adaptive share u_ad + (u - u_cmd) (L1Settings.predictor_input)
        Block("input", lambda d: 1),
    ),
    states=STATES,
    # the online controller keeps the measured state at the last call before the L1 states
    online=(Block("l1", lambda d: d["n"] + total(STATES, d)),),
    checkpoint_sizes=(Block("l1", lambda d: total(STATES, d)),),
    outputs=STATES,
    output_prefix="l1_",
    stubs=("l1_input", "l1_shortfall", "l1_rhs"),
    attribute="l1",
    in_fmu=True,
    samples=True,
    sizes_of=lambda design: (int(design.settings.filter_order),),
    none_constants=lambda d: _none_constants(d),
    # the predictor starts at the plant's state, the estimates and the filter at zero
    initial=lambda x0, d: np.hstack([x0, np.zeros((x0.shape[0], total(STATES, d) - d["n"]))]),
)


def _none_constants(d: Dims) -> np.ndarray:
    """The constants of a run without L1 in a batch with it: no gain, no filter, and finite
    projection bounds (never reached)."""
    out = np.zeros(total(L1.constants, d))
    out[1:4] = (1.0, 1.0, 0.1)  # Theta and sigma bounds, projection eps: the scalars of L1Design.packed
    return out
