"""The names of the Lightning subcommands (``torchik fit | validate | test | predict``), importable without
Lightning, so that ``torchik --help`` lists them without importing it."""

from __future__ import annotations

__all__ = ["SUBCOMMANDS"]

SUBCOMMANDS: tuple[str, ...] = ("fit", "validate", "test", "predict")
"""The subcommands :func:`torchik.lightning.cli.main` runs."""
