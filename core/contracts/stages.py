"""The stage base classes every plugin derives from, and what each stage takes and gives.

A stage class carries, as class attributes, its registered ``name``, a one-line ``summary``
(shown by ``recon plugins``) and a pydantic ``Params`` model whose defaults reproduce the seed
paper. The core validates the pipeline file's ``params`` against ``Params`` (unknown keys are
errors) and constructs the stage as ``cls(params, ctx)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Iterable, NamedTuple, Optional

import numpy as np
import torch
from torch import nn

from .errors import ShapeError
from .features import Feature, FeatureSpec
from .nodes import Strict


class Params(Strict):
    """Base of every plugin's parameters: a typo in a parameter is an error, not a default."""


@dataclass(frozen=True)
class BuildContext:
    """What a stage may know when it is built: the pipeline's data section and its input."""

    views: tuple[str, ...]
    image_size: int
    resolution: int
    input: Optional[FeatureSpec] = None


class Stage:
    """Common class attributes of all stages."""

    stage: ClassVar[str]
    name: ClassVar[str]
    summary: ClassVar[str] = ""
    Params: ClassVar[type[Params]] = Params
    # Parameters the stage no longer has, each with the one value under which it built what it
    # builds now. Checkpoints store every parameter, defaults included, so a pipeline stored
    # before a parameter went away still loads where it gives that value (the key is dropped);
    # any other value is refused by name.
    retired: ClassVar[dict[str, Any]] = {}

    @classmethod
    def nested_stages(cls, params: dict[str, Any]) -> Iterable[tuple[tuple, str]]:
        """Nested stage specs inside ``params``: ``(key path inside params, stage name)``.

        Each names a ``{type, params}`` mapping that the core resolves through the registry
        (as a composite loss does for its terms).
        """
        return ()


class Encoder(Stage, nn.Module):
    """Images ``[B, V, 3, H, W]`` to per-view features: pooled ``[B, V, F]`` or maps ``[B, V, C, h, w]``."""

    stage = "encoder"
    out_spec: FeatureSpec
    # An encoder that also reads the views' silhouettes ``[B, V, H, W]`` (a visual hull, say)
    # sets this; the reconstructor then passes ``masks=`` and refuses a batch without them.
    uses_masks: ClassVar[bool] = False

    def forward(self, images: torch.Tensor, masks: Optional[torch.Tensor] = None) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError

    def encode(self, images: torch.Tensor, masks: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``forward`` with what this encoder reads besides the images: every caller's one way in."""
        if not self.uses_masks:
            return self(images)
        if masks is None:
            raise ShapeError(f"encoder {self.name!r} reads the views' masks, but none were given")
        return self(images, masks=masks)


class FusionOutput(NamedTuple):
    fused: torch.Tensor
    weights: Optional[torch.Tensor]  # [B, V] (or [B, V, ...]) fusion weights, for inspection
    # Intermediate predictions the fuser supervises itself (see Fuser.auxiliary_losses), or None.
    aux: Optional[dict[str, Any]] = None


class Fuser(Stage, nn.Module):
    """Per-view features to one: a vector ``[B, F]`` or a volume ``[B, C, D, D, D]``."""

    stage = "fuser"
    takes: ClassVar[frozenset[str]]
    out_spec: FeatureSpec
    # Whether the fuser serves any subset of the views it was built for, e.g. at inference.
    any_views: ClassVar[bool] = True
    # A fuser that relates the views to the grid sets this; it is then passed ``cameras=``, the
    # batch's cameras ``[B, V, CAMERA_DIM]`` (None where the batch has none: the five views' table).
    uses_cameras: ClassVar[bool] = False

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:  # pragma: no cover
        raise NotImplementedError

    def auxiliary_losses(self, aux: dict[str, Any], target: torch.Tensor) -> dict[str, torch.Tensor]:
        """Weighted loss terms for ``aux`` (what forward returned there) against the target grids
        ``[B, R, R, R]``; training adds them to the pipeline's loss. A fuser that returns ``aux``
        defines this."""
        raise NotImplementedError(f"fuser {self.name!r} returns aux predictions but defines no loss for them")

    def bound(self, out: FusionOutput, resolution: int) -> Optional[torch.Tensor]:
        """Logits ``[B, R, R, R]`` that the decoder's are capped at (the model's logits are the
        voxelwise minimum of the two), or None for no cap: e.g. a hull that a prediction stays
        inside whatever the decoder learns."""
        return None


class Decoder(Stage, nn.Module):
    """The fused feature to occupancy logits ``[B, R, R, R]``."""

    stage = "decoder"
    takes: ClassVar[frozenset[str]]
    resolution: int

    def forward(self, fused: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError


class Loss(Stage, nn.Module):
    """Logits and targets ``[B, R, R, R]`` to a scalar."""

    stage = "loss"

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError

    def breakdown(self, logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The total and its terms (for logs); a composite reports each term."""
        total = self(logits, target)
        return total, {self.name: total.detach()}


class PostProcessor(Stage):
    """One step of the post-processing chain, on a batch of numpy grids ``[B, R, R, R]``.

    ``takes``/``gives`` are ``"probabilities"`` (float in [0, 1]) or ``"occupancy"`` (bool).
    """

    stage = "postproc"
    takes: ClassVar[str]
    gives: ClassVar[str]

    def __init__(self, params: Params, ctx: BuildContext):
        self.params = params
        self.ctx = ctx

    def __call__(self, grids: np.ndarray, threshold: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{self.name}({self.params!r})"


class DatasetSource(Stage):
    """Where a pipeline's samples come from (``data.source``).

    Built as ``cls(params, data)`` with the pipeline's whole ``data`` section (views, image size,
    resolution, augmentation), the way model stages get a :class:`BuildContext`. A source knows
    where its data lives by default, makes sure it is there and fits the pipeline, and opens a
    split as a torch ``Dataset`` whose items follow the batch contract of ``collate_views``.
    """

    stage = "dataset"

    def __init__(self, params: Params, data: Any):  # data: the pipeline's DataSpec
        self.params = params
        self.data = data

    @classmethod
    def view_names(cls, params: Params) -> Optional[tuple[str, ...]]:
        """The view names this source gives, in order, when they are its own; ``None``: any of the
        five conventions views that its datasets hold."""
        return None

    def default_root(self) -> Path:  # pragma: no cover - abstract
        """The dataset folder when neither ``--data`` nor ``data.root`` names one."""
        raise NotImplementedError

    def prepare(self, root: Path, progress: bool = True) -> Path:  # pragma: no cover - abstract
        """Make sure the data is at ``root`` and fits the pipeline; a :class:`DataError` says what is wrong."""
        raise NotImplementedError

    def open(self, root: Path, split: str, augment: bool = False, load_points: bool = False) -> Any:  # pragma: no cover
        """One split (train, val or test) as a torch ``Dataset`` of items in the batch contract."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{self.name}({self.params!r})"


# The stage of each base class, in data-flow order.
STAGE_BASES: dict[str, type[Stage]] = {
    "dataset": DatasetSource,
    "encoder": Encoder,
    "fuser": Fuser,
    "decoder": Decoder,
    "loss": Loss,
    "postproc": PostProcessor,
}


__all__ = [
    "BuildContext", "DatasetSource", "Decoder", "Encoder", "Feature", "FeatureSpec", "FusionOutput", "Fuser", "Loss",
    "Params", "PostProcessor", "STAGE_BASES", "Stage",
]
