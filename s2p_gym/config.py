"""The conventions of every command's typed config, from which the CLI is derived (tyro).

- One dataclass per concept, with a docstring under each field: the flag's help text.
- Optional values are ``X | None = None``, choices ``Literal[...]``, lists ``tuple[T, ...]``.
- A config that belongs to another is a field of it. ``Inline[RunConfig]`` puts its flags at
  the parent's level (``--out``, ``--resume``); a plain field prefixes them with its name
  (``--iql.expectile``), for configs whose names would otherwise clash.
- ``Positional[str]`` is a positional argument (a dataset name) instead of a flag;
  ``Annotated[Positional[str], shown_as("DATASET")]`` names it in the usage line.
"""

from __future__ import annotations

from typing import Annotated, TypeVar

import tyro

__all__ = ["Inline", "Positional", "shown_as"]

_Config = TypeVar("_Config")

Inline = Annotated[_Config, tyro.conf.arg(name="")]
"""A nested config whose flags appear without its field name as prefix."""

Positional = tyro.conf.Positional
"""A field given as a positional argument on the command line."""


def shown_as(metavar: str):
    """Annotation naming a field's value in ``--help`` (``DATASET`` instead of ``STR``)."""
    return tyro.conf.arg(metavar=metavar)
