"""The hookspecs, the per-stage registries filled through pluggy, and building a stage by name. Internal:
plugins reach these names through :mod:`recon.core`."""

from .build import build_stage
from .hookspecs import ENTRY_POINT_GROUP, hookimpl, hookspec
from .registry import PipelineEntry, PluginEntry, Registry, Source, discover, get_registry, reset_registry, suggest

__all__ = [
    "ENTRY_POINT_GROUP", "PipelineEntry", "PluginEntry", "Registry", "Source", "build_stage", "discover",
    "get_registry", "hookimpl", "hookspec", "reset_registry", "suggest",
]
