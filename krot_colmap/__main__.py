"""``python -m krot_colmap`` runs the command line."""

from .cli import entrypoint

entrypoint()
