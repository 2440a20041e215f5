"""The shapes that pass between stages, so the builder can check that neighbours fit.

Per-view kinds (what an encoder gives, what a fuser takes) keep the view axis ``V``; fused kinds
(what a fuser gives, what a decoder takes) have none.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

import torch

from .errors import ShapeError

Feature = Literal["pooled", "spatial", "volumetric", "vector", "volume"]

_LAYOUT: dict[str, tuple[str, str]] = {
    "pooled": ("pooled per-view vectors", "[B, V, F]"),
    "spatial": ("per-view feature maps", "[B, V, C, h, w]"),
    "volumetric": ("per-view volumes", "[B, V, C, D, D, D]"),
    "vector": ("a fused vector", "[B, F]"),
    "volume": ("a fused volume", "[B, C, D, D, D]"),
}
PER_VIEW: frozenset[str] = frozenset({"pooled", "spatial", "volumetric"})


def describe_kind(kind: str) -> str:
    words, layout = _LAYOUT[kind]
    return f"{words} {layout}"


@dataclass(frozen=True)
class FeatureSpec:
    """A stage's output: its kind, channels (``F`` or ``C``) and spatial size (``h, w`` or ``D``)."""

    kind: Feature
    channels: int
    size: Optional[tuple[int, ...]] = None

    def describe(self) -> str:
        words, layout = _LAYOUT[self.kind]
        dims = {"F": self.channels, "C": self.channels}
        if self.size:
            dims.update(zip(("h", "w") if self.kind == "spatial" else ("D",), self.size))
        for key, value in dims.items():
            layout = layout.replace(f" {key},", f" {value},").replace(f" {key}]", f" {value}]")
        return f"{words} {layout}"

    def expected_shape(self, batch: int, views: int) -> tuple[int, ...]:
        lead = (batch, views) if self.kind in PER_VIEW else (batch,)
        if self.kind in ("pooled", "vector"):
            return lead + (self.channels,)
        size = self.size or ()
        if self.kind == "spatial" and len(size) == 1:
            size = size * 2
        if self.kind in ("volumetric", "volume") and len(size) == 1:
            size = size * 3
        return lead + (self.channels,) + tuple(size)

    def check(self, tensor: torch.Tensor, where: str, views: int) -> None:
        """Raise :class:`ShapeError` naming ``where`` when ``tensor`` does not have this shape."""
        expected = self.expected_shape(tensor.shape[0] if tensor.ndim else 0, views)
        if tuple(tensor.shape) != expected:
            raise ShapeError(
                f"{where} gave a tensor of shape {list(tensor.shape)}, but it declares "
                f"{self.describe()} (expected {list(expected)} for this batch)"
            )
