"""Checkpoints that describe themselves and load anywhere.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts, so it loads with
``torch.load(..., weights_only=True)`` (a pickle that would run code is refused, never executed)
on a machine with no GPU. It carries the resolved pipeline, so nothing else is needed to rebuild
the model, and the plugin versions it was made with.
"""

from __future__ import annotations

import pickle
import random
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from ..config.loader import load_pipeline_dict
from ..config.schema import PipelineSpec
from ..contracts.errors import CheckpointError, ReconError
from ..model.builder import build_model
from ..model.reconstructor import Reconstructor
from ..registry import get_registry
from .files import write_atomically

FORMAT = "recon-checkpoint"
# 2: epochs are numbered from 1 in a run's state ("best" epoch) as on screen and in metrics.jsonl; 1 counted from 0.
VERSION = 2
# What a checkpoint cannot do without: the pipeline that rebuilds the model, and its weights.
REQUIRED = ("pipeline", "model")


def plugin_versions(spec: PipelineSpec) -> dict[str, str]:
    """``{stage.name: "package version"}`` for every stage the pipeline uses."""
    registry = get_registry()
    return {f"{stage}.{s.type}": str(registry[stage].get(s.type).source) for _, stage, s in spec.stage_specs()}


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), *map(float, np_state[2:])],
        "python": list(random.getstate()[1]) + [random.getstate()[2]],
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), int(pos), int(has_gauss), float(gauss)))
    *internal, gauss_next = state["python"]
    random.setstate((3, tuple(int(x) for x in internal), gauss_next))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | Path, *, spec: PipelineSpec, model: torch.nn.Module, **extra: Any) -> Path:
    """Write atomically (a temporary file, then a rename), so an interruption never leaves half a file.

    ``extra`` holds the training state: optimizer, scheduler, scaler, rng, epoch, metrics, threshold...
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = getattr(model, "module", model)  # DDP / compiled wrappers store under .module
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "pipeline": spec.model_dump(mode="json"),
        "plugins": plugin_versions(spec),
        "model": module.state_dict(),
        **extra,
    }
    _atomic_save(payload, path)
    return path


def _atomic_save(payload: dict[str, Any], path: Path) -> None:
    write_atomically(path, lambda f: torch.save(payload, f))


def _not_a_file(path: Path) -> CheckpointError:
    if not path.is_dir():
        return CheckpointError(f"checkpoint {path} does not exist")
    # A run folder, or its checkpoints/ folder: name what would be right.
    inside = sorted(path.glob("*.pt")) or sorted(path.glob("checkpoints/*.pt"))
    if not inside:
        return CheckpointError(f"checkpoint {path} is a folder, not a checkpoint file, and holds no checkpoint (*.pt)")
    best = [p for p in inside if p.name == "best.pt"]
    return CheckpointError(
        f"checkpoint {path} is a folder, not a checkpoint file; the checkpoints in it: {', '.join(map(str, inside))}"
        + (f" (give the file, e.g. {best[0]}: best.pt holds the weights a run kept)" if best else "")
    )


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint's dict on the CPU, refusing anything that is not a recon checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise _not_a_file(path)
    with path.open("rb") as f:
        magic = f.read(4)
    # torch.save writes a zip archive; older ones a bare pickle (protocol 2+ starts with 0x80).
    if magic[:4] != b"PK\x03\x04" and magic[:1] != b"\x80":
        raise CheckpointError(f"{path} is not a checkpoint: it is neither a torch zip archive nor a pickle")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"{path} is not a recon checkpoint: it holds objects that a safe load refuses (it was not "
            f"executed): {str(e).splitlines()[0]}"
        ) from e
    except Exception as e:
        raise CheckpointError(f"{path} is not a readable checkpoint: {type(e).__name__}: {e}") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a recon checkpoint (no '{FORMAT}' marker)")
    if payload.get("version", 0) > VERSION:
        raise CheckpointError(f"{path} was written by a newer recon (checkpoint version {payload['version']})")
    missing = [key for key in REQUIRED if not isinstance(payload.get(key), dict)]
    if missing:
        raise CheckpointError(
            f"{path} has recon's checkpoint marker but no {' and no '.join(repr(k) for k in missing)} entry "
            f"(it holds {', '.join(map(repr, payload)) or 'nothing'}): it is damaged or was not written by recon; "
            "a checkpoint needs the pipeline and the model's weights"
        )
    return payload


def counts_from_zero(payload: dict[str, Any]) -> int:
    """1 for a checkpoint of version 1, whose run (its state, its metrics.jsonl) numbers epochs from 0;
    0 for one that numbers them from 1, as the screen does."""
    return int(payload.get("version", 1) < 2)


def stored_pipeline(payload: dict[str, Any], path: str | Path) -> PipelineSpec:
    """The pipeline a checkpoint was made with."""
    return load_pipeline_dict(payload["pipeline"], origin=f"the pipeline stored in {path}")


def without_pretrained(spec: PipelineSpec) -> PipelineSpec:
    """``spec`` with every stage's ``weights`` parameter set to ``none`` (the convention for
    pretrained weights): for a model whose weights come from a checkpoint, so no weight file is
    needed."""
    raw = spec.model_dump(mode="json")
    for stage in raw["model"].values():
        if "weights" in stage["params"]:
            stage["params"]["weights"] = "none"
    return load_pipeline_dict(raw, origin=f"pipeline '{spec.name}'")


def fitting_weights(path: str | Path, model: torch.nn.Module, what: str) -> dict[str, Any]:
    """The checkpoint at ``path``, its weights checked name by name and shape by shape against
    ``model``'s (which may live on the meta device: only shapes are compared), so that a misfit is
    told before a dataset is made or an epoch is trained."""
    payload = read_checkpoint(path)
    theirs, ours = payload["model"], model.state_dict()
    missing = [key for key in ours if key not in theirs]
    unexpected = [key for key in theirs if key not in ours]
    reshaped = [f"{key} {tuple(theirs[key].shape)} for {tuple(value.shape)}" for key, value in ours.items()
                if key in theirs and tuple(theirs[key].shape) != tuple(value.shape)]
    if missing or unexpected or reshaped:
        made_by = payload["pipeline"].get("name", "?")
        kinds = ((missing, "missing"), (unexpected, "unexpected"), (reshaped, "of another shape"))
        problems = [f"{len(found)} {label} (e.g. {', '.join(found[:3])})" for found, label in kinds if found]
        raise CheckpointError(f"{what}: the weights in {path} (pipeline '{made_by}') do not fit this pipeline's "
                              f"model: {'; '.join(problems)}; start from a checkpoint of the same model")
    return payload


def update_checkpoint(path: str | Path, **fields: Any) -> None:
    """Add or replace entries of a checkpoint, atomically."""
    payload = read_checkpoint(path)
    payload.update(fields)
    _atomic_save(payload, Path(path))


def load_model(path: str | Path,
               payload: Optional[dict[str, Any]] = None) -> tuple[PipelineSpec, Reconstructor, dict[str, Any]]:
    """Rebuild the model from a checkpoint alone: ``(spec, model in eval mode, payload)``."""
    payload = payload or read_checkpoint(path)
    spec = stored_pipeline(payload, path)
    try:
        model = build_model(without_pretrained(spec))
        model.load_state_dict(payload["model"])
    except ReconError:
        raise
    except RuntimeError as e:
        raise CheckpointError(f"the weights in {path} do not fit its own pipeline: {e}") from e
    return spec, model.eval(), payload
