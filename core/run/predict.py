"""The model's output for a batch, and its probabilities over a split: what training's validation,
evaluation, reconstruction and bench share."""

from __future__ import annotations

from typing import Callable, Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader

from ..config.schema import PipelineSpec
from ..contracts.errors import PipelineError
from ..contracts.geometry import ViewError, view_symmetries
from ..model.reconstructor import ReconOutput
from .device import Precision
from .loader import to_device
from .stops import raise_if_stopped


def forward(model: torch.nn.Module, batch: dict, precision: Precision) -> ReconOutput:
    """The model's output for a batch on the precision's device, in that precision (training's
    or inference's), logits as float32."""
    bare = getattr(model, "module", model)  # a DDP wrapper runs the forward; the stages live inside it
    masks = batch.get("masks") if getattr(bare.encoder, "uses_masks", False) else None
    with precision.autocast():
        out = model(batch["images"], batch["views"], masks=masks, cameras=batch.get("cameras"))
    return out._replace(logits=out.logits.float())


@torch.inference_mode()
def predict(
    model: torch.nn.Module,
    loader: DataLoader,
    precision: Precision,
    views: Sequence[str] | None = None,
    symmetries: bool = False,
) -> Iterator[tuple[dict, np.ndarray, ReconOutput]]:
    """``(batch, probabilities [B, R, R, R] float32 numpy, the model's output on the device)`` for
    each batch, on the precision's device.

    ``views`` keeps only those views of each batch (evaluation by number of views);
    ``symmetries`` averages the probabilities over the views' symmetries (:func:`turned_probabilities`).
    """
    model.eval()
    for batch in loader:
        raise_if_stopped()
        batch = to_device(batch, precision.device)
        if views is not None:
            batch = select_views(batch, views)
        probs, out = probabilities(lambda b: forward(model, b, precision), batch, symmetries)
        yield batch, probs.cpu().numpy(), out


def probabilities(
    run: Callable[[dict], ReconOutput], batch: dict, symmetries: bool = False
) -> tuple[torch.Tensor, ReconOutput]:
    """The probabilities ``[B, R, R, R]`` of ``run`` (a batch to the model's output) on ``batch``,
    averaged over the views' symmetries if asked (:func:`turned_probabilities`), and the output on
    the batch as given: the one place evaluation, reconstruction and bench turn or do not."""
    if symmetries:
        return turned_probabilities(run, batch)
    out = run(batch)
    return torch.sigmoid(out.logits.float()), out


def turned_probabilities(run: Callable[[dict], ReconOutput], batch: dict) -> tuple[torch.Tensor, ReconOutput]:
    """The probabilities ``[B, R, R, R]`` of ``run`` (a batch to the model's output) averaged over
    every turn of the cube that maps the batch's views onto themselves
    (``recon.core.contracts.geometry.view_symmetries``: 8 for the five views), each turned back, and the
    output on the batch as given (the first turn is the identity).

    Each turn shows the model another scene of the same kind, seen by the same cameras, so the
    average is test-time augmentation with no resampling: the views are only reordered and
    flipped. The model runs once per turn.
    """
    turns = view_symmetries(tuple(batch["views"]))
    first, total = None, 0.0
    for turn in turns:
        turned = dict(batch)
        for key in ("images", "masks"):
            if torch.is_tensor(batch.get(key)):
                turned[key] = turn.views(batch[key].transpose(0, 1)).transpose(0, 1)
        out = run(turned)
        if first is None:
            first = out
        total = total + turn.ungrid(torch.sigmoid(out.logits.float()))
    return total / len(turns), first


# Batch entries with a view axis beside the images: masks, and a dataset source's cameras.
PER_VIEW_KEYS = ("masks", "cameras", "renderings")


def select_views(batch: dict, views: Sequence[str]) -> dict:
    index = [list(batch["views"]).index(v) for v in views]
    out = dict(batch, views=tuple(views), images=batch["images"][:, index])
    for key in PER_VIEW_KEYS:
        if torch.is_tensor(batch.get(key)):
            out[key] = batch[key][:, index]
    return out


def turns(spec: PipelineSpec) -> int:
    """How many turns of the views each prediction averages over: with ``eval.symmetries``, the
    views' symmetries (which they must have), else 1."""
    if not spec.eval.symmetries:
        return 1
    try:
        return len(view_symmetries(tuple(spec.data.views)))
    except ViewError as e:
        raise PipelineError(f"eval.symmetries: {e}; set it to false for these views") from e
