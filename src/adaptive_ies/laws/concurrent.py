"""Concurrent learning (Chowdhary & Johnson) declared as a law of the loop.

Its equations are :func:`~adaptive_ies.simulation.equations.concurrent_rhs`,
:func:`~adaptive_ies.simulation.equations.nominal_integral_rhs` (between the samples) and
:func:`~adaptive_ies.simulation.laws.cl_sample`, :func:`~adaptive_ies.simulation.laws.cl_flow`
(at the samples); its design is :mod:`adaptive_ies.control.concurrent`. Sizes: the history
stack's length ``P``, the derivative window ``win`` and the adapted columns ``qa``.
"""

from __future__ import annotations

from .base import Block, Law, total

__all__ = ["CONCURRENT", "STORAGE", "COUNTERS", "SCALARS"]

#: The history stack's storage (the continuous loop's work vector, the online controller's state):
#: six counters (points in the ring, points in the stack, the last recorded row, rank, minimum
#: singular value, changed at the last sample), the ring of the last ``win`` samples ``(t, x - s,
#: xi)``, the stack's regressors ``Z`` and targets ``Y``, the last recorded regressor, the moments
#: ``G``, ``H``, the eigen-solver's matrix and work, its eigenvalues, the offered sample's ``xi_a``
#: and ``y``, the Savitzky-Golay derivative, and ``G``'s eigen-decomposition ``lam``, ``V``.
#: the counters at the start of the storage, by name
COUNTERS = ("ring_count", "count", "last_row", "rank", "min_sv", "changed")
#: the scalars of the constant block ``scalars`` (ConcurrentLaw.packed's order): the concurrent
#: term's gain, the recording threshold and the rank tolerance
SCALARS = ("gain", "record_threshold", "rank_rtol")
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

CONCURRENT = Law(
    name="cl",
    title="concurrent learning",
    sizes=("P", "win", "qa"),
    # ConcurrentLaw.packed: gain, recording threshold, rank tolerance; Savitzky-Golay coefficients;
    # adapted columns; the target maps; the nominal model (A_r, B_r, D_r, E_r)
    constants=(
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
    ),
    storage=STORAGE,
    states=(Block("s", lambda d: d["n"]),),  # the nominal model's integral
    online=(Block("cl_s", lambda d: d["n"]), Block("cl", lambda d: total(STORAGE, d))),
    checkpoint_sizes=(Block("stack", lambda d: total(STORAGE, d)),),
    # one number per sample each (shape (): the result holds a vector (N,))
    outputs=(Block("rank", lambda d: 1, lambda d: ()), Block("min_sv", lambda d: 1, lambda d: ()),
             Block("count", lambda d: 1, lambda d: ())),
    output_prefix="stack_",
    stubs=("concurrent_rhs", "nominal_integral_rhs"),
    attribute="concurrent",
    samples=True,
    sizes_of=lambda design: tuple(design.sizes),
)
