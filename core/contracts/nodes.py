"""The generic nodes of every pipeline file: strict models, and the ``{type, params}`` stage."""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator


def _counts(annotation: Any) -> bool:
    """Whether a field of this annotation holds whole numbers (int, Optional[int], list[int], ...)."""
    if annotation is int:
        return True
    args = typing.get_args(annotation)
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType, list, tuple, set, frozenset):
        return any(_counts(a) for a in args if a is not type(None) and a is not Ellipsis)
    return origin is typing.Annotated and _counts(args[0])


def _has_bool(value: Any) -> bool:
    return isinstance(value, bool) or (isinstance(value, (list, tuple)) and any(isinstance(v, bool) for v in value))


class Strict(BaseModel):
    """A section of a pipeline file, or a plugin's parameters: a typo is an error, not a default,
    every float is a finite number (``nan``, ``inf`` or ``1e400`` are refused), and a whole number
    is not ``true`` or ``false`` (which Python reads as 1 and 0) - in plugins' parameters too."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=(), allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans_for_numbers(cls, value: Any, info) -> Any:
        field = cls.model_fields.get(info.field_name)
        if field is not None and _has_bool(value) and _counts(field.annotation) and not _allows_bool(field.annotation):
            raise ValueError(f"expected a whole number, not {str(value).lower()}")
        return value


def _allows_bool(annotation: Any) -> bool:
    return annotation is bool or any(_allows_bool(a) for a in typing.get_args(annotation))


class StageSpec(Strict):
    """A ``{type, params}`` stage: a registered plugin and its parameters."""

    type: str = Field(description="a registered plugin name (see `recon plugins`)")
    params: dict[str, Any] = Field(default_factory=dict)
