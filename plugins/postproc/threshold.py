"""Binarisation ``p >= t``: at the pipeline's declared threshold, a fixed value, or Otsu's per grid."""

from __future__ import annotations

from typing import Literal, Union

import numpy as np
from pydantic import Field

from recon.core import Params, PostProcessor, hookimpl


class ThresholdParams(Params):
    value: Union[float, Literal["eval", "otsu"]] = Field(
        "eval", description="'eval': the pipeline's declared threshold (eval.threshold); 'otsu': per grid"
    )


def _otsu(p: np.ndarray) -> float:
    from skimage.filters import threshold_otsu

    return float(threshold_otsu(p)) if p.min() < p.max() else 0.5


class Threshold(PostProcessor):
    name = "threshold"
    summary = "binarise p >= t (declared, fixed or Otsu)"
    Params = ThresholdParams
    takes, gives = "probabilities", "occupancy"

    def __call__(self, grids: np.ndarray, threshold: float) -> np.ndarray:
        v = self.params.value
        if v == "otsu":
            return np.stack([g >= _otsu(g) for g in grids])
        return grids >= (threshold if v == "eval" else v)


@hookimpl
def recon_stages():
    return [Threshold]
