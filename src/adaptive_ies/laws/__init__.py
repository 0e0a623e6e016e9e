"""The added adaptive laws of the loop, each declared once in its own module.

:mod:`~adaptive_ies.laws.base` holds the declaration (:class:`~adaptive_ies.laws.base.Block`,
:class:`~adaptive_ies.laws.base.Law`), :mod:`~adaptive_ies.laws.core` the loop's own slots and flags,
:mod:`~adaptive_ies.laws.registry` the ordered list of laws (one module each) and what is derived
from it. See the how-to "Add an adaptive law".
"""
