"""A Griffe extension for the docs build: the package's docstrings use Sphinx's inline roles.

The docstrings are numpy-style and were written to read well in ``help()``, where roles such as
``:class:`~adaptive_ies.online.controller.OnlineController``` are common. Markdown has no roles,
so they would show as literal text; this extension turns each into inline code (the short name
where the role has ``~``, as Sphinx shows it) wrapped in an *optional* mkdocs-autorefs reference:
it links to the object's entry in the API reference where there is one, and stays plain code
(without a warning) where there is none, such as a private helper. A reStructuredText ``::`` that
opens a literal block becomes a plain colon (the indented block after it is code in Markdown too).
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):`(~?)([^`]+)`")
_LITERAL = re.compile(r"(?<=\S)::$", re.MULTILINE)


_EXPLICIT = re.compile(r"^(.*?)\s*<([^>]+)>$")


def _code(match: re.Match) -> str:
    tilde, target = match.groups()
    explicit = _EXPLICIT.match(target)
    if explicit:  # :meth:`title <target>`
        title, target = explicit.groups()
    else:
        title = target.rsplit(".", 1)[-1] if tilde else target
    title = html.escape(title)
    if not target.startswith("adaptive_ies."):
        return f"<code>{title}</code>"
    return f'<autoref identifier="{html.escape(target)}" optional><code>{title}</code></autoref>'


def convert(text: str) -> str:
    """The docstring ``text`` with its Sphinx roles as inline code."""
    return _LITERAL.sub(":", _ROLE.sub(_code, text))


class SphinxRoles(griffe.Extension):
    """Rewrite the Sphinx roles of every docstring Griffe loads."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = convert(obj.docstring.value)
