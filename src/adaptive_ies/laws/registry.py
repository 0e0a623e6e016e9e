"""The registry of the loop's added laws, and everything positional derived from their declarations.

:data:`LAWS` is the ordered list of :class:`~adaptive_ies.laws.base.Law` declarations; its order
is the order of their blocks in every layout. From it this module derives the slots of the int
layout vector ``I`` (:func:`slot_table`: for each law where its states start in ``z``, where its
outputs start, its sizes, its states' offsets within its block, its constants' offsets in the
work vector and its storage's), the sizes of each layout, the result splitting
(:func:`~adaptive_ies.laws.base.split`). Adding a law: declare it in its own module and append it here.
"""

from __future__ import annotations

from typing import Any

from .base import Law, LawSlots, law_slots, split  # noqa: F401  (split: re-exported)
from .concurrent import CONCURRENT
from .hedging import HEDGING
from .l1 import L1

__all__ = ["LAWS", "NAMES", "LawSlots", "slot_table", "law_dims", "split", "by_name"]

#: The added laws, in the order of their blocks in every layout.
LAWS: tuple[Law, ...] = (CONCURRENT, L1, HEDGING)
#: Their names (flags and keywords).
NAMES: tuple[str, ...] = tuple(law.name for law in LAWS)


def by_name(name: str) -> Law:
    """The registered law called ``name``."""
    for law in LAWS:
        if law.name == name:
            return law
    raise KeyError(f"no adaptive law {name!r} is registered (known: {', '.join(NAMES)})")


def slot_table(start: int) -> tuple[dict[str, LawSlots], int, int]:
    """Every law's :class:`LawSlots` numbered from ``start``, the slot of the outputs' width and the
    length of ``I``.

    Each law's slots are contiguous, in the registry's order, and the outputs' width comes last:
    appending a law leaves every existing slot's number as it was (compiled code of the other
    laws stays valid).
    """
    at, slots = start, {}
    for law in LAWS:
        slots[law.name] = law_slots(law.sizes, law.states, law.constants, law.storage, at)
        at = slots[law.name].end
    return slots, at, at + 1


def law_dims(law: Law, n: int, m: int, p: int, k: int, sizes: Any) -> dict[str, int]:
    """:meth:`Law.dims` with ``q = m + p + n + 1 + k``."""
    return law.dims(n, m, p, k, m + p + n + 1 + k, sizes)
