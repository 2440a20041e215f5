"""The hooks a recon plugin package implements (pluggy project name ``recon``).

A plugin package exposes a module (or object) through the entry-point group ``recon.plugins``;
that module implements any of these hooks, decorated with :data:`hookimpl`.
"""

from __future__ import annotations

import pluggy

PROJECT = "recon"
ENTRY_POINT_GROUP = "recon.plugins"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def recon_stages() -> list[type]:
    """Return stage classes (subclasses of the stage bases in :mod:`recon.core`) to register.

    The stage of each class follows from its base class; its registered name is its ``name``.
    """


@hookspec
def recon_pipelines() -> dict[str, str]:
    """Return named pipelines: a mapping of pipeline name to the path of its YAML or JSON file."""
