"""Gaussian smoothing of the predicted probabilities (before thresholding)."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field
from scipy import ndimage

from recon.core import Params, PostProcessor, hookimpl


class GaussianParams(Params):
    sigma: float = Field(1.0, gt=0, description="in voxels")
    mode: Literal["constant", "nearest", "reflect"] = Field(
        "constant", description="outside the grid: empty by default"
    )


class Gaussian(PostProcessor):
    name = "gaussian"
    summary = "Gaussian smoothing of the probabilities (sigma in voxels)"
    Params = GaussianParams
    takes = gives = "probabilities"

    def __call__(self, grids: np.ndarray, threshold: float) -> np.ndarray:
        s = self.params.sigma
        return ndimage.gaussian_filter(grids.astype(np.float32, copy=False), sigma=(0, s, s, s), mode=self.params.mode)


@hookimpl
def recon_stages():
    return [Gaussian]
