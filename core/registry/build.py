"""One stage plugin from ``{type, params}``: the registry lookup, then its own ``Params`` validation."""

from __future__ import annotations

from typing import Any, Mapping, Union

from ..contracts.nodes import StageSpec
from ..contracts.stages import Stage
from .registry import get_registry

SpecLike = Union[StageSpec, Mapping[str, Any]]


def build_stage(stage: str, spec: SpecLike, ctx: Any) -> Stage:
    """Build one stage plugin from ``{type, params}``, validating its params.

    ``ctx`` is what the stage is built with: a :class:`BuildContext` for the model stages, the
    pipeline's ``data`` section for a dataset source.
    """
    spec = spec.model_dump() if isinstance(spec, StageSpec) else dict(spec)
    entry = get_registry()[stage].get(spec["type"])
    params = entry.cls.Params.model_validate(spec.get("params") or {})
    return entry.cls(params, ctx)
