"""Pipeline files: reading (YAML or JSON), ``base:`` inheritance, ``--set`` overrides, and the
two-pass validation (the strict top-level schema, then each stage's own ``Params`` after the
registry lookup). Every error names the file and the key path, the bad value, and what would be
right. Names resolve only through the registry: a pipeline file never names an import path.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence

import yaml
from pydantic import BaseModel, ValidationError

from ..contracts.errors import PipelineError, PluginError
from ..registry import Registry, get_registry, suggest
from .schema import PipelineSpec

PIPELINE_SUFFIXES = (".yaml", ".yml", ".json")


def _display(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def read_pipeline_file(path: Path) -> dict[str, Any]:
    """Parse one pipeline file into a mapping (no validation)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise PipelineError(f"cannot read pipeline file {_display(path)}: {e.strerror or e}") from e
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as e:
        raise PipelineError(f"{_display(path)} is not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {e}") from e
    if not isinstance(data, dict):
        raise PipelineError(f"{_display(path)} must hold a mapping at the top level (got {type(data).__name__})")
    return data


def _merge(base: dict, top: dict) -> dict:
    """Deep-merge ``top`` over ``base``; lists and scalars in ``top`` replace those in ``base``.

    A stage given another ``type`` replaces the base's stage whole: its params belong to the old type.
    """
    out = copy.deepcopy(base)
    for key, value in top.items():
        old = out.get(key)
        retyped = (
            isinstance(value, dict) and isinstance(old, dict) and value.get("type", old.get("type")) != old.get("type")
        )
        if isinstance(value, dict) and isinstance(old, dict) and not retyped:
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def locate(name_or_path: str | Path, registry: Registry, relative_to: Optional[Path] = None) -> Path:
    """A pipeline file from a path or a registered pipeline name."""
    p = Path(name_or_path)
    candidates = [p] if p.is_absolute() or relative_to is None else [relative_to / p, p]
    for c in candidates:
        if c.is_file():
            return c
    if p.suffix in PIPELINE_SUFFIXES or "/" in str(name_or_path):
        raise PipelineError(f"pipeline file {name_or_path} does not exist")
    try:
        return registry.pipeline(str(name_or_path)).path
    except PluginError as e:
        raise PipelineError(str(e)) from e


def _read_with_bases(path: Path, registry: Registry, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    if path.resolve() in chain:
        raise PipelineError(f"pipeline {_display(path)} inherits from itself through `base`")
    data = read_pipeline_file(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise PipelineError(f"`base` in {_display(path)} must be a pipeline name or path (got {base!r})")
    parent = _read_with_bases(locate(base, registry, path.parent), registry, chain + (path.resolve(),))
    return _merge(parent, data)


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``key.path=value`` strings; values are parsed as YAML (``3``, ``0.5``, ``true``, ``[1, 2]``)."""
    raw = copy.deepcopy(raw)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise PipelineError(f"--set expects key.path=value, got {item!r}")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as e:
            raise PipelineError(f"--set {item}: the value is not valid YAML: {e}") from e
        parts = key.strip().split(".")
        node: Any = raw
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise PipelineError(f"--set {item}: {where} is not an index of a list of {len(node)} items")
                if last:
                    node[int(part)] = value
                else:
                    node = node[int(part)]
            elif isinstance(node, dict):
                if last and part == "type" and node.get("type", value) != value:
                    node["params"] = {}  # the old params belong to the old type; set new ones after
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {})
            else:
                raise PipelineError(f"--set {item}: {'.'.join(parts[:depth])} holds a value, not a section")
    return raw


def _path(loc: Sequence[Any]) -> str:
    return ".".join(str(p) for p in loc)


def _fields_at(model: type[BaseModel], loc: Sequence[Any]) -> list[str]:
    """The field names of the (nested) model at ``loc``: candidates for a did-you-mean."""
    current: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        field = getattr(current, "model_fields", {}).get(part)
        if field is None:
            return []
        current = _model_in(field.annotation)
        if current is None:
            return []
    return list(getattr(current, "model_fields", {}))


def _model_in(annotation: Any) -> Optional[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def format_validation(error: ValidationError, model: type[BaseModel], unknown_word: str) -> list[str]:
    """One ``- key: problem (got value)`` line per pydantic error, with did-you-mean for unknown keys."""
    lines = []
    for err in error.errors():
        loc = err["loc"]
        key = _path(loc) or "(top level)"
        if err["type"] == "extra_forbidden":
            hint = suggest(str(loc[-1]), _fields_at(model, loc[:-1]))
            lines.append(f"  - {key}: unknown {unknown_word}" + (f" (did you mean {hint!r}?)" if hint else ""))
        elif err["type"] == "missing":
            lines.append(f"  - {key}: missing")
        elif not loc and err["type"] == "value_error":
            # A check across several settings (a model validator): its message names them.
            lines.append(f"  - {err['ctx']['error']}")
        elif err["type"] == "value_error":  # a validator's own message, without pydantic's "Value error, "
            lines.append(f"  - {key}: {err['ctx']['error']} (got {err['input']!r})")
        else:
            lines.append(f"  - {key}: {err['msg']} (got {err['input']!r})")
    return lines


def _without_retired(params: dict[str, Any], entry, stage: str, where: str) -> dict[str, Any]:
    """``params`` less the stage's retired parameters that give the value it still builds."""
    retired = {k: v for k, v in params.items() if k in entry.cls.retired and k not in entry.cls.Params.model_fields}
    for key, value in retired.items():
        if value != entry.cls.retired[key]:
            raise PipelineError(
                f"{stage} {entry.name!r} at {where}: parameter {key!r} was taken out of recon; "
                f"this pipeline sets it to {value!r}, which this version cannot build (it loads "
                f"only with {entry.cls.retired[key]!r}); use the recon version it was written with"
            )
    return {k: v for k, v in params.items() if k not in retired}


def resolve_stage(stage: str, spec: dict[str, Any], where: str, origin: str, registry: Registry) -> dict[str, Any]:
    """Look ``spec`` (a ``{type, params}`` mapping) up in the ``stage`` registry and validate its params.

    Returns the spec with every parameter spelled out (defaults included), nested stages resolved.
    """
    try:
        entry = registry[stage].get(spec["type"], where=f"{origin}: {where}.type")
    except PluginError as e:
        raise PipelineError(str(e)) from e
    given = _without_retired(spec.get("params") or {}, entry, stage, f"{origin}: {where}.params")
    try:
        params = entry.cls.Params.model_validate(given)
    except ValidationError as e:
        lines = [f"invalid parameters for {stage} {entry.name!r} at {origin}: {where}.params"]
        raise PipelineError("\n".join(lines + format_validation(e, entry.cls.Params, "parameter"))) from e
    resolved = params.model_dump(mode="json")
    for sub_path, sub_stage in entry.cls.nested_stages(resolved):
        node = resolved
        for part in sub_path[:-1]:
            node = node[part]
        sub_where = f"{where}.params." + _path(sub_path)
        # Keep the child's own keys beside type/params (a composite term's weight, say).
        node[sub_path[-1]] = {
            **node[sub_path[-1]],
            **resolve_stage(sub_stage, node[sub_path[-1]], sub_where, origin, registry),
        }
    return {"type": entry.name, "params": resolved}


def validate_pipeline(raw: dict[str, Any], origin: str, registry: Optional[Registry] = None) -> PipelineSpec:
    """The two passes: the top-level schema, then every stage's own parameters."""
    registry = registry or get_registry()
    try:
        spec = PipelineSpec.model_validate(raw)
    except ValidationError as e:
        lines = [f"invalid pipeline at {origin}"] + format_validation(e, PipelineSpec, "key")
        raise PipelineError("\n".join(lines)) from e
    data = spec.model_dump(mode="json")
    for where, stage, _ in spec.stage_specs():
        node: Any = data
        parts = where.split(".")
        for part in parts[:-1]:
            node = node[int(part)] if isinstance(node, list) else node[part]
        last = int(parts[-1]) if isinstance(node, list) else parts[-1]
        node[last] = resolve_stage(stage, node[last], where, origin, registry)
    return PipelineSpec.model_validate(data)


def load_pipeline(name_or_path: str | Path, overrides: Sequence[str] = ()) -> PipelineSpec:
    """A validated pipeline from a registered name or a YAML/JSON file, with ``key.path=value`` overrides.

    Touches neither the network nor weight files.
    """
    registry = get_registry()
    path = locate(name_or_path, registry)
    raw = _read_with_bases(path, registry)
    raw.setdefault("name", path.stem)
    raw = apply_overrides(raw, overrides)
    origin = _display(path) + (f" (with --set {' '.join(overrides)})" if overrides else "")
    return validate_pipeline(raw, origin, registry)


def load_pipeline_dict(raw: dict[str, Any], origin: str = "<pipeline>") -> PipelineSpec:
    """Validate a pipeline given as a mapping (for instance the one stored in a checkpoint)."""
    return validate_pipeline(copy.deepcopy(raw), origin)


def key_paths(node: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping as ``{key.path: value}``, the paths ``--set`` takes: mappings are walked, and
    lists of mappings by index (``postproc.0.params.sigma``); other lists are values."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    out: dict[str, Any] = {}
    for key, value in items:
        path = f"{prefix}{key}"
        if isinstance(value, dict) or (isinstance(value, list) and value and all(isinstance(v, dict) for v in value)):
            out.update(key_paths(value, path + "."))
        else:
            out[path] = value
    return out


def dump_pipeline(spec: PipelineSpec) -> str:
    """The resolved pipeline as YAML, every parameter spelled out."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
