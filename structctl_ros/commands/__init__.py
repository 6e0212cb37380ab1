"""Subcommands of the ``structctl`` CLI; each module exposes ``add_parser`` and ``run``."""
