"""JSON Schema of pipeline files, with every registered plugin's parameters.

Each stage's ``params`` is constrained by ``if type == NAME then params: <NAME's Params schema>``,
so editors can complete and check a pipeline file against the plugins installed here.
"""

from __future__ import annotations

from typing import Any

from ..registry import Registry, get_registry
from .schema import PipelineSpec


def _stage_schema(stage: str, registry: Registry) -> dict[str, Any]:
    entries = registry[stage].entries()
    return {
        "type": "object",
        "required": ["type"],
        "properties": {"type": {"enum": [e.name for e in entries]}, "params": {"type": "object"}},
        "additionalProperties": False,
        "allOf": [
            {
                "if": {"properties": {"type": {"const": e.name}}},
                "then": {"properties": {"params": e.cls.Params.model_json_schema()}},
            }
            for e in entries
        ],
    }


def pipeline_json_schema(registry: Registry | None = None) -> dict[str, Any]:
    registry = registry or get_registry()
    schema = PipelineSpec.model_json_schema()
    props = schema["properties"]
    props["base"] = {"type": "string", "description": "a pipeline name or path this file extends"}
    props["model"] = {
        "type": "object",
        "additionalProperties": False,
        "required": ["encoder", "fuser", "decoder"],
        "properties": {s: _stage_schema(s, registry) for s in ("encoder", "fuser", "decoder")},
    }
    props["loss"] = _stage_schema("loss", registry)
    props["postproc"] = {"type": "array", "items": _stage_schema("postproc", registry)}
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "recon pipeline"
    return schema
