"""Binary morphology on occupancy grids (scipy.ndimage), one grid of the batch at a time."""

from __future__ import annotations

import numpy as np
from pydantic import Field
from scipy import ndimage

from recon.core import Params, PostProcessor, hookimpl


class MorphParams(Params):
    iterations: int = Field(1, ge=1)
    connectivity: int = Field(1, ge=1, le=3, description="1: 6-neighbours, 2: 18, 3: 26")


class ConnectivityParams(Params):
    connectivity: int = Field(1, ge=1, le=3)


class _Morphology(PostProcessor):
    takes = gives = "occupancy"

    def structure(self) -> np.ndarray:
        return ndimage.generate_binary_structure(3, self.params.connectivity)

    def __call__(self, grids: np.ndarray, threshold: float) -> np.ndarray:
        return np.stack([self.apply(g.astype(bool, copy=False)) for g in grids])


class Closing(_Morphology):
    name = "closing"
    summary = "binary closing (dilation then erosion): fills small gaps"
    Params = MorphParams

    def apply(self, g: np.ndarray) -> np.ndarray:
        return ndimage.binary_closing(g, self.structure(), iterations=self.params.iterations)


class Dilation(_Morphology):
    name = "dilation"
    summary = "binary dilation: grows the object by `iterations` voxels"
    Params = MorphParams

    def apply(self, g: np.ndarray) -> np.ndarray:
        return ndimage.binary_dilation(g, self.structure(), iterations=self.params.iterations)


class FillHoles(_Morphology):
    name = "fill_holes"
    summary = "fills cavities not connected to the grid's border"
    Params = ConnectivityParams

    def apply(self, g: np.ndarray) -> np.ndarray:
        return ndimage.binary_fill_holes(g, self.structure())


class LargestComponent(_Morphology):
    name = "largest_component"
    summary = "keeps only the largest connected component"
    Params = ConnectivityParams

    def apply(self, g: np.ndarray) -> np.ndarray:
        labels, n = ndimage.label(g, self.structure())
        if n <= 1:
            return g
        sizes = np.bincount(labels.ravel())[1:]
        return labels == (1 + int(np.argmax(sizes)))


@hookimpl
def recon_stages():
    return [Closing, Dilation, FillHoles, LargestComponent]
