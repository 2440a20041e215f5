"""The generic nodes of every pipeline file: strict models, and the ``{type, params}`` stage."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class Strict(BaseModel):
    """A section of a pipeline file, or a plugin's parameters: a typo is an error, not a default, and
    every float is a finite number (``nan``, ``inf`` or ``1e400`` are refused, in plugins' parameters too)."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=(), allow_inf_nan=False)


class StageSpec(Strict):
    """A ``{type, params}`` stage: a registered plugin and its parameters."""

    type: str = Field(description="a registered plugin name (see `recon plugins`)")
    params: dict[str, Any] = Field(default_factory=dict)
