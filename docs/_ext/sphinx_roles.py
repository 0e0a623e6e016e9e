"""A Griffe extension for the docs build: the package's docstrings use Sphinx's inline roles.

The docstrings are numpy-style and were written to read well in ``help()``, where roles such as
``:class:`~adaptive_ies.online.controller.OnlineController``` are common. Markdown has no roles,
so they would show as literal text; this extension turns each into inline code (the short name
where the role has ``~``, as Sphinx shows it), and a reStructuredText ``::`` that opens a literal
block into a plain colon (the indented block after it is code in Markdown too).
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):`(~?)([^`]+)`")
_LITERAL = re.compile(r"(?<=\S)::$", re.MULTILINE)


def _code(match: re.Match) -> str:
    tilde, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if tilde else target}`"


def convert(text: str) -> str:
    """The docstring ``text`` with its Sphinx roles as inline code."""
    return _LITERAL.sub(":", _ROLE.sub(_code, text))


class SphinxRoles(griffe.Extension):
    """Rewrite the Sphinx roles of every docstring Griffe loads."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = convert(obj.docstring.value)
