"""The views' silhouettes as one-channel maps: the non-learned input of a visual hull.

The maps are resampled to the grid as ``recon.core.contracts.geometry.visual_hull`` resamples masks (a
pixel is object where more than half of its area is), so lifting them at that grid and taking
the minimum over views is that hull exactly.
"""

from __future__ import annotations

from typing import Literal, Optional

import numpy as np
import torch
from pydantic import Field

from recon.core import BuildContext, Encoder, FeatureSpec, Params, denormalize, hookimpl, resize_mask


class SilhouetteParams(Params):
    source: Literal["mask", "image"] = Field(
        "mask", description="mask: the dataset's masks; image: segment each image against its border colour"
    )
    size: Optional[int] = Field(None, ge=1, description="side of the maps; default: data.resolution")
    tolerance: float = Field(0.1, gt=0, description="image source: RGB distance (0-1 units) from the background colour")


def segment(images: torch.Tensor, tolerance: float) -> torch.Tensor:
    """Object masks ``[N, H, W]`` of normalised images ``[N, 3, H, W]``: pixels farther than
    ``tolerance`` from the median colour of the image's border.

    A simple rule: right on flat backgrounds, and a reference for how much a real segmenter
    must do on the textured ones.
    """
    rgb = denormalize(images)
    border = torch.cat([rgb[..., 0, :], rgb[..., -1, :], rgb[..., 1:-1, 0], rgb[..., 1:-1, -1]], dim=-1)
    background = border.median(dim=-1).values[..., None, None]
    return (rgb - background).norm(dim=1) > tolerance


class SilhouetteEncoder(Encoder):
    name = "silhouette"
    summary = "the views' masks (or a background rule on the images) as 0/1 maps; no parameters"
    Params = SilhouetteParams
    uses_masks = True

    def __init__(self, params: SilhouetteParams, ctx: BuildContext):
        super().__init__()
        self.source, self.tolerance = params.source, params.tolerance
        # Segmenting the images needs no masks, so such a pipeline also runs on a user's photos.
        self.uses_masks = params.source == "mask"
        self.size = params.size or ctx.resolution
        self.out_spec = FeatureSpec("spatial", 1, (self.size, self.size))

    def forward(self, images: torch.Tensor, masks: Optional[torch.Tensor] = None) -> torch.Tensor:
        b, v = images.shape[:2]
        if self.source == "image":
            masks = segment(images.flatten(0, 1), self.tolerance).unflatten(0, (b, v))
        flat = masks.detach().cpu().numpy().reshape(b * v, *masks.shape[-2:])
        maps = np.stack([resize_mask(m, self.size) for m in flat]).astype(np.float32)
        return torch.from_numpy(maps).to(images.device).reshape(b, v, 1, self.size, self.size)


@hookimpl
def recon_stages():
    return [SilhouetteEncoder]
