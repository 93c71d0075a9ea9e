"""Subcommands of ``capillary``: one module per top-level command (see ``taichi_capillary.cli``).

Helpers shared by the command modules live in ``_common``.
"""
