"""What the added adaptive laws do at the samples: each law's sample-time work, at its slots.

Each law's equations are in its own module of :mod:`adaptive_ies.laws`: concurrent learning's
(:mod:`adaptive_ies.laws.concurrent`: the sample offered to the history stack, ``cl_sample_at``;
the sampled law's exact flow, ``cl_flow_at``) and the L1 augmentation's (:mod:`adaptive_ies.laws.l1`:
the piecewise-constant law, ``l1_sample_at``). :func:`law_sample` runs every registered law's hook
``"sample"`` (the continuous loop); :func:`cl_sample`, :func:`cl_flow` and :func:`l1_sample` are
those functions at the laws' slots, which the online controller calls.
"""

from __future__ import annotations

from .._lazy import njit

from ..laws.concurrent import COUNT, MIN_SV, RANK, RING_COUNT, cl_flow_at, cl_sample_at  # noqa: F401  (re-exported)
from ..laws.l1 import l1_sample_at
from .equations import LB_CL, LB_L1, sample_hooks

__all__ = ["COUNT", "MIN_SV", "RANK", "RING_COUNT", "cl_flow", "cl_sample", "l1_sample", "law_sample"]

jit = njit(cache=True)


@jit
def cl_sample(t, x, s, so, xi, xio, th, tho, I, W, D, do):
    """:func:`adaptive_ies.laws.concurrent.cl_sample_at` at the law's slots: offer the sample at time
    ``t`` to the history stack (``x`` the state, ``s[so:]`` the nominal model's integral, ``xi[xio:]``
    the regressor, ``Theta = th[tho:]``, storage ``D[do:]``); True when the stack changed."""
    return cl_sample_at(t, x, s, so, xi, xio, th, tho, I, W, D, do, LB_CL)


@jit
def cl_flow(th, tho, dt, I, W, D, do):
    """:func:`adaptive_ies.laws.concurrent.cl_flow_at` at the law's slots: the concurrent term's exact
    flow over ``dt`` with the stack fixed (the sampled law)."""
    cl_flow_at(th, tho, dt, I, W, D, do, LB_CL)


@jit
def l1_sample(x, xh, xho, I, W):
    """:func:`adaptive_ies.laws.l1.l1_sample_at` at L1's slots (the online controller)."""
    return l1_sample_at(x, xh, xho, I, W, LB_L1)


@jit
def law_sample(k, t, z, I, F, W, keep, oex):
    """The added laws at sample ``k`` of the continuous loop (``W`` holds ``xi`` there): each
    registered law's hook ``"sample"``, which stores its outputs in ``oex[k]`` when ``keep``.
    Returns True when a state or the stack changed (the driver then evaluates ``dz/dt`` again)."""
    return sample_hooks(k, t, z, I, F, W, keep, oex)
