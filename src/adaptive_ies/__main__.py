"""``python -m adaptive_ies`` runs the command line."""

from .cli import entry

entry()
