from recon.core.registry.hookspecs import ENTRY_POINT_GROUP, hookimpl, hookspec
from recon.core.registry.registry import PipelineEntry, PluginEntry, Registry, Source, discover, get_registry, reset_registry, suggest

__all__ = [
    "ENTRY_POINT_GROUP", "PipelineEntry", "PluginEntry", "Registry", "Source", "discover", "get_registry",
    "hookimpl", "hookspec", "reset_registry", "suggest",
]
