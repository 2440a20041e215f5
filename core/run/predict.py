"""The model's output for a batch, and its probabilities over a split: what training's validation,
evaluation, reconstruction and bench share."""

from __future__ import annotations

from typing import Callable, Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader

from ..config.schema import PipelineSpec
from ..contracts.cameras import turned_cameras
from ..contracts.errors import PipelineError
from ..contracts.geometry import UPRIGHT_TURNS, view_symmetries, without_camera
from ..contracts.lifting import table_view
from ..model.reconstructor import ReconOutput
from ..registry import get_registry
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
    the turns of the cube that keep up up, each turned back, and the output on the batch as
    given (the first turn is the identity). The model runs once per turn.

    Each turn shows the model another scene of the same kind, so the average is test-time
    augmentation with no resampling. The conventions' views are reordered and flipped, seen by the
    same cameras (``recon.core.contracts.geometry.view_symmetries``: 8 for the five views); any
    other views keep their images (flipped left to right for a mirror) and have their cameras
    turned instead (:func:`recon.core.contracts.cameras.turned_cameras`), which only a model whose
    fuser reads the cameras follows (:func:`turns` holds a pipeline to that).
    """
    views, cameras = tuple(batch["views"]), batch.get("cameras")
    # The views' own cameras decide, not their names: a dataset may call its own cameras "front".
    by_cameras = (tuple(table_view(cameras[:, i]) for i in range(len(views))) != views if torch.is_tensor(cameras)
                  else bool(without_camera(views)))
    if by_cameras and not torch.is_tensor(cameras):
        raise PipelineError(f"eval.symmetries: views {', '.join(views)} are none of the conventions' and the batch "
                            "has no cameras to turn")
    chosen = UPRIGHT_TURNS if by_cameras else view_symmetries(views)
    first, total = None, 0.0
    for turn in chosen:
        turned = dict(batch)
        if by_cameras:
            turned["cameras"] = turned_cameras(cameras, turn)
        for key in ("images", "masks"):
            if torch.is_tensor(batch.get(key)):
                if not by_cameras:
                    turned[key] = turn.views(batch[key].transpose(0, 1)).transpose(0, 1)
                elif turn.mirrors:
                    turned[key] = batch[key].flip(-1)
        out = run(turned)
        if first is None:
            first = out
        total = total + turn.ungrid(torch.sigmoid(out.logits.float()))
    return total / len(chosen), first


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
    views' symmetries where they are the conventions' views, the 8 turns of the cameras where the
    fuser reads cameras, else it is refused; without it, 1."""
    if not spec.eval.symmetries:
        return 1
    views = tuple(spec.data.views)
    if not without_camera(views):
        return len(view_symmetries(views))
    fuser = spec.model.fuser.type
    if not get_registry()["fuser"].get(fuser).cls.uses_cameras:
        raise PipelineError(
            f"eval.symmetries: view {without_camera(views)[0]!r} is none of the conventions' five, so a turn must turn "
            f"the cameras, and fuser {fuser!r} does not read them; set it to false for these views")
    return len(UPRIGHT_TURNS)
