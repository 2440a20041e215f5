"""The hookspecs, the per-stage registries filled through pluggy, and building a stage by name. Internal:
plugins reach these names through :mod:`recon.core`."""

from recon.core.registry.build import build_stage
from recon.core.registry.hookspecs import ENTRY_POINT_GROUP, hookimpl, hookspec
from recon.core.registry.registry import (PipelineEntry, PluginEntry, Registry, Source, discover, get_registry,
                                          reset_registry, suggest)

__all__ = [
    "ENTRY_POINT_GROUP", "PipelineEntry", "PluginEntry", "Registry", "Source", "build_stage", "discover",
    "get_registry", "hookimpl", "hookspec", "reset_registry", "suggest",
]
