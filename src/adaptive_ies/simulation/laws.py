"""What the added adaptive laws do at the samples of the continuous loop.

Each law's sample-time work is in its own module of :mod:`adaptive_ies.laws`, as its hook
``"sample"`` (concurrent learning's sample offered to the history stack,
:func:`~adaptive_ies.laws.concurrent.cl_sample_at`; the L1 augmentation's piecewise-constant law,
:func:`~adaptive_ies.laws.l1.l1_sample_at`); :func:`law_sample` runs every registered law's hook.
"""

from __future__ import annotations

from .._lazy import njit
from .equations import sample_hooks

__all__ = ["law_sample"]

jit = njit(cache=True)


@jit
def law_sample(k, t, z, I, F, W, keep, oex):
    """The added laws at sample ``k`` of the continuous loop (``W`` holds ``xi`` there): each
    registered law's hook ``"sample"``, which stores its outputs in ``oex[k]`` when ``keep``.
    Returns True when a state or the stack changed (the driver then evaluates ``dz/dt`` again)."""
    return sample_hooks(k, t, z, I, F, W, keep, oex)
