"""One registry per stage, filled through pluggy from the built-ins and the installed packages.

Third-party packages are found through the entry-point group ``recon.plugins``. A package that
fails to import gives a warning naming it, and the rest still loads; ``RECON_STRICT_PLUGINS=1``
makes that an error and ``RECON_DISABLE_PLUGIN_AUTOLOAD=1`` skips entry points altogether.
"""

from __future__ import annotations

import difflib
import fnmatch
import importlib
import importlib.metadata as metadata
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional

import pluggy

from ..contracts.errors import PluginError
from ..contracts.stages import STAGE_BASES, Stage
from . import hookspecs
from .builtins import BUILTIN_PLUGINS

STRICT_ENV = "RECON_STRICT_PLUGINS"
DISABLE_AUTOLOAD_ENV = "RECON_DISABLE_PLUGIN_AUTOLOAD"


def recon_version() -> str:
    """recon's version as installed (its distribution's metadata)."""
    try:
        return metadata.version("recon")
    except metadata.PackageNotFoundError:
        return "0+unknown"


@dataclass(frozen=True)
class Source:
    """The distribution a plugin comes from."""

    package: str
    version: str

    def __str__(self) -> str:
        return f"{self.package} {self.version}"


@dataclass(frozen=True)
class PluginEntry:
    stage: str
    name: str
    cls: type
    source: Source

    @property
    def summary(self) -> str:
        return getattr(self.cls, "summary", "")


@dataclass(frozen=True)
class PipelineEntry:
    name: str
    path: Path
    source: Source


def _env_flag(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() not in ("", "0", "false", "no")


def suggest(name: str, candidates: Iterable[str]) -> Optional[str]:
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return close[0] if close else None


def _available(entries: Iterable[PluginEntry | PipelineEntry]) -> str:
    by_source: dict[Source, list[str]] = {}
    for e in entries:
        by_source.setdefault(e.source, []).append(e.name)
    return ", ".join(f"{', '.join(sorted(names))} ({src})" for src, names in by_source.items()) or "none"


class StageRegistry:
    """The plugins of one stage, by name."""

    def __init__(self, stage: str, base: type[Stage]):
        self.stage = stage
        self.base = base
        self._entries: dict[str, PluginEntry] = {}
        self._aliases: dict[str, str] = {}  # a plugin's former name -> its name

    def add(self, entry: PluginEntry) -> None:
        for name in (entry.name, *getattr(entry.cls, "aliases", ())):
            old = self._entries.get(name) or self._entries.get(self._aliases.get(name, ""))
            if old is not None:
                raise PluginError(
                    f"two {self.stage} plugins are named {name!r}: {old.cls.__module__}.{old.cls.__qualname__} "
                    f"({old.source}) and {entry.cls.__module__}.{entry.cls.__qualname__} ({entry.source}); "
                    "uninstall one or rename it"
                )
        self._entries[entry.name] = entry
        for alias in getattr(entry.cls, "aliases", ()):
            self._aliases[alias] = entry.name

    def get(self, name: str, where: str = "") -> PluginEntry:
        if name in self._aliases:
            new = self._aliases[name]
            warnings.warn(f"{self.stage} {name!r}" + (f" at {where}" if where else "") + f" is now called {new!r}; "
                          "the old name still works and will be removed in a later release", FutureWarning,
                          stacklevel=2)
            name = new
        try:
            return self._entries[name]
        except KeyError:
            pass
        hint = suggest(str(name), self._entries)
        lines = [f"unknown {self.stage} {name!r}" + (f" at {where}" if where else "")]
        lines.append(
            ("  did you mean " + repr(hint) + "?  " if hint else "  ")
            + "available: "
            + _available(self._entries.values())
        )
        raise PluginError("\n".join(lines))

    def names(self, pattern: str = "*") -> list[str]:
        return sorted(n for n in self._entries if fnmatch.fnmatchcase(n, pattern))

    def entries(self, pattern: str = "*") -> list[PluginEntry]:
        return [self._entries[n] for n in self.names(pattern)]

    def __contains__(self, name: str) -> bool:
        return name in self._entries


class Registry:
    """All stage registries and the named pipelines."""

    def __init__(self) -> None:
        self.stages: dict[str, StageRegistry] = {s: StageRegistry(s, b) for s, b in STAGE_BASES.items()}
        self.pipelines: dict[str, PipelineEntry] = {}

    def __getitem__(self, stage: str) -> StageRegistry:
        return self.stages[stage]

    def entries(self, stage: str | None = None, pattern: str = "*") -> list[PluginEntry]:
        stages = [stage] if stage else list(self.stages)
        return [e for s in stages for e in self.stages[s].entries(pattern)]

    def add_stage_class(self, cls: type, source: Source) -> None:
        stage = next((s for s, base in STAGE_BASES.items() if isinstance(cls, type) and issubclass(cls, base)), None)
        if stage is None:
            raise PluginError(
                f"{getattr(cls, '__qualname__', cls)!r} from {source} is not a recon stage: derive it from one of "
                + ", ".join(b.__name__ for b in STAGE_BASES.values())
            )
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name:
            raise PluginError(f"{stage} class {cls.__qualname__} from {source} has no `name`")
        self.stages[stage].add(PluginEntry(stage, name, cls, source))

    def add_pipeline(self, name: str, path: Path, source: Source) -> None:
        old = self.pipelines.get(name)
        if old is not None:
            raise PluginError(f"two pipelines are named {name!r}: {old.path} ({old.source}) and {path} ({source})")
        self.pipelines[name] = PipelineEntry(name, Path(path), source)

    def pipeline(self, name: str) -> PipelineEntry:
        try:
            return self.pipelines[name]
        except KeyError:
            pass
        hint = suggest(name, self.pipelines)
        raise PluginError(
            f"{name!r} is neither a file nor a named pipeline\n  "
            + (f"did you mean {hint!r}?  " if hint else "")
            + "available: "
            + _available(self.pipelines.values())
        )


def _entry_points() -> list[metadata.EntryPoint]:
    return list(metadata.entry_points(group=hookspecs.ENTRY_POINT_GROUP))


def _load_entry_points(pm: pluggy.PluginManager, sources: dict[str, Source]) -> None:
    strict = _env_flag(STRICT_ENV)
    seen: set[str] = set()
    for ep in _entry_points():
        dist = ep.dist
        source = Source(dist.name if dist else "unknown package", dist.version if dist else "?")
        key = f"{source.package}:{ep.name}"
        if key in seen:  # the same distribution visible twice on sys.path
            continue
        seen.add(key)
        try:
            plugin = ep.load()
            pm.register(plugin, name=key)
        except Exception as e:  # a broken third-party package must not take recon down
            message = f"recon plugin {ep.name!r} from package {source} failed to load: {type(e).__name__}: {e}"
            if strict:
                raise PluginError(f"{message} (unset {STRICT_ENV} to skip it with a warning)") from e
            warnings.warn(f"{message}; skipped it (set {STRICT_ENV}=1 to make this an error)", stacklevel=2)
            continue
        sources[key] = source


def discover(autoload: bool | None = None) -> Registry:
    """Build a fresh registry from the built-ins and, unless disabled, the entry points."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    recon_source = Source("recon", recon_version())
    sources: dict[str, Source] = {}
    for module_name in BUILTIN_PLUGINS:
        pm.register(importlib.import_module(module_name), name=module_name)
        sources[module_name] = recon_source
    if autoload is None:
        autoload = not _env_flag(DISABLE_AUTOLOAD_ENV)
    if autoload:
        _load_entry_points(pm, sources)

    registry = Registry()
    for impl in pm.hook.recon_stages.get_hookimpls():
        for cls in impl.function() or ():
            registry.add_stage_class(cls, sources[impl.plugin_name])
    for impl in pm.hook.recon_pipelines.get_hookimpls():
        for name, path in (impl.function() or {}).items():
            registry.add_pipeline(name, Path(path), sources[impl.plugin_name])
    return registry


_REGISTRY: Optional[Registry] = None


def get_registry() -> Registry:
    """The process-wide registry, discovered on first use."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = discover()
    return _REGISTRY


def reset_registry() -> None:
    """Forget the discovered registry (after installing a plugin, or in tests)."""
    global _REGISTRY
    _REGISTRY = None
