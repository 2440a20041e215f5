"""The assembled model: encoder -> fuser -> decoder, with the view names travelling along."""

from __future__ import annotations

from typing import Any, NamedTuple, Optional, Sequence

import torch
from torch import nn

from ..contracts.errors import ShapeError
from ..contracts.geometry import ViewError, check_views
from ..contracts.stages import Decoder, Encoder, Fuser


class ReconOutput(NamedTuple):
    logits: torch.Tensor  # [B, R, R, R]
    weights: Optional[torch.Tensor]  # the fuser's weights per view, [B, V] (or None)
    aux: Optional[dict[str, Any]] = None  # the fuser's self-supervised predictions, for training


class Reconstructor(nn.Module):
    """Maps images ``[B, V, 3, H, W]`` and their view names to occupancy logits ``[B, R, R, R]``."""

    def __init__(self, encoder: Encoder, fuser: Fuser, decoder: Decoder, views: Sequence[str]):
        super().__init__()
        self.encoder, self.fuser, self.decoder = encoder, fuser, decoder
        self.views = tuple(views)
        self.resolution = decoder.resolution

    def check_views(self, views: Optional[Sequence[str]]) -> tuple[str, ...]:
        """The views of a batch, refused where this model's fuser cannot serve them."""
        if views is None:
            return self.views
        try:
            views = check_views(views)
        except ViewError as e:
            raise ShapeError(str(e)) from e
        if views != self.views and not self.fuser.any_views:
            raise ShapeError(
                f"fuser {self.fuser.name!r} serves exactly the views it was trained on, in order: "
                f"{', '.join(self.views)} (got {', '.join(views)}); use a fuser such as view_attention, "
                "mean or max for other view sets"
            )
        return views

    def forward(self, images: torch.Tensor, views: Optional[Sequence[str]] = None, masks: Optional[torch.Tensor] = None,
                cameras: Optional[torch.Tensor] = None) -> ReconOutput:
        """``cameras`` ``[B, V, CAMERA_DIM]``: the views' cameras, for a fuser that reads them; None
        for the conventions' five views, whose cameras are their table's."""
        views = self.check_views(views)
        if images.ndim != 5 or images.shape[2] != 3 or images.shape[1] != len(views):
            raise ShapeError(
                f"images must be [B, V, 3, H, W] with V = {len(views)} ({', '.join(views)}), "
                f"got {list(images.shape)}"
            )
        features = self.encoder.encode(images, masks)
        fused = self.fuser(features, views, cameras=cameras) if self.fuser.uses_cameras else self.fuser(features, views)
        logits = self.decoder(fused.fused)
        bound = self.fuser.bound(fused, logits.shape[-1])
        if bound is not None:
            logits = torch.minimum(logits, bound.to(logits.dtype))
        return ReconOutput(logits, fused.weights, fused.aux)

    def auxiliary_losses(self, out: ReconOutput, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """The fuser's own loss terms for ``out`` against target grids ``[B, R, R, R]`` (none: {})."""
        return self.fuser.auxiliary_losses(out.aux, target) if out.aux is not None else {}
