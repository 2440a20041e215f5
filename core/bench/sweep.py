"""Cost against scale: ``recon bench --sweep resolution=32,64,128`` or ``--sweep views=1,2,3,5,8``.

Each point is the pipeline built anew with the swept setting changed, and timed as ``recon
reconstruct`` runs it (batch norms folded, channels-last) on one random sample: its time, the
peak memory of those runs, and its arithmetic (PyTorch's FLOP count). A point the pipeline cannot
take says why instead, so a sweep over every shipped pipeline shows where each one stops.

- ``resolution``: the output grid. Every explicit ``resolution`` of a stage scales with it, so a
  pipeline keeps its design's ratios (recon_lift_cpu lifts at half its output side at every point).
- ``views``: the number of views, for a pipeline whose fuser takes any number. On the five views'
  table it takes up to five (the pipeline's first, then the table's others); a pipeline of a
  camera rig (``data.rig``) takes the rig's first k views, the rig grown to k where it has fewer,
  and one of a dataset's own views (R2N2's) the r2n2 rig's, through the cameras that
  ``recon.core.data.rigs.example_cameras`` gives.
"""

from __future__ import annotations

import gc
from dataclasses import dataclass
from typing import Any, Optional

import torch

from ..config.data import RigSpec
from ..config.loader import load_pipeline
from ..contracts.errors import PipelineError, ReconError
from ..contracts.geometry import VIEW_NAMES
from ..model.builder import build_model
from ..run.device import inference_precision, pick_device
from .model import for_inference, random_init, random_inputs
from .roofline import flops
from .timing import peak_memory, wall_seconds

AXES = ("resolution", "views")


@dataclass(frozen=True)
class Sweep:
    axis: str
    values: tuple[int, ...]


def whole_numbers(text: str) -> tuple[int, ...]:
    """``1,2,3``: whole numbers from 1, separated by commas; none where any of them is not one."""
    try:
        numbers = tuple(int(v) for v in text.split(","))
    except ValueError:
        return ()
    return numbers if numbers and min(numbers) >= 1 else ()


def view_counts(text: Optional[str], most: int) -> list[int]:
    """A bench script's ``--views 1,3,8``: numbers of views from 1 to ``most``, all of them where
    ``text`` is none; anything else raises PipelineError saying what is allowed."""
    if text is None:
        return list(range(1, most + 1))
    counts = whole_numbers(text)
    if not counts or max(counts) > most:
        raise PipelineError(f"--views {text}: give numbers of views from 1 to {most}, separated by commas "
                            f"(e.g. --views 1,{most})")
    return list(counts)


def parse_sweep(text: str) -> Sweep:
    """``AXIS=V1,V2,...`` (``--sweep``), checked."""
    axis, sep, values = text.partition("=")
    if not sep or axis not in AXES:
        raise PipelineError(f"--sweep {text}: give AXIS=V1,V2,... with AXIS one of {', '.join(AXES)} "
                            "(e.g. --sweep resolution=32,64,128 or --sweep views=1,2,3,5)")
    numbers = whole_numbers(values)
    if not numbers:
        raise PipelineError(f"--sweep {text}: the values of {axis} must be whole numbers from 1, separated by commas "
                            f"(e.g. {axis}=" + ("32,64,128)" if axis == "resolution" else "1,2,3,5)"))
    return Sweep(axis, numbers)


def resolution_overrides(spec, resolution: int) -> list[str]:
    """The ``--set`` overrides that take ``spec`` to an output grid of ``resolution``."""
    base = spec.data.resolution
    sets = [f"data.resolution={resolution}"]
    for key in ("encoder", "fuser", "decoder"):
        side = getattr(spec.model, key).params.get("resolution")
        if isinstance(side, int):
            if side * resolution % base:
                raise PipelineError(f"model.{key}.params.resolution {side} at {base}^3 is no whole side at "
                                    f"{resolution}^3")
            sets.append(f"model.{key}.params.resolution={side * resolution // base}")
    return sets


def views_overrides(spec, count: int) -> list[str]:
    """The ``--set`` overrides that give ``spec`` ``count`` views."""
    # Training's draws of k and validation's, not timed here.
    sets = [f"data.{name}=null" for name in ("train_views", "val_views") if getattr(spec.data, name) is not None]
    rig = spec.data.rig
    if rig.type == "orthographic5" and all(v in VIEW_NAMES for v in spec.data.views):
        order = list(spec.data.views) + [v for v in VIEW_NAMES if v not in spec.data.views]
        if count > len(order):
            raise PipelineError(f"{spec.name} reads the five views' table ({', '.join(VIEW_NAMES)}), so at most "
                                f"{len(order)} views; more take a camera rig (data.rig, as recon_lift_r2n2_cpu's)")
        return sets + [f"data.views=[{', '.join(order[:count])}]"]
    if rig.type == "orthographic5":  # a dataset's own views (R2N2's): the r2n2 rig's cameras, as example_cameras
        rig = RigSpec(type="r2n2", views=max(count, rig.count))
    elif count > rig.count:
        sets.append(f"data.rig.views={count}")
        rig = rig.model_copy(update={"views": count})
    return sets + [f"data.views=[{', '.join(rig.view_names()[:count])}]"]


def _check_any_views(spec, model) -> None:
    if not model.fuser.any_views:
        raise PipelineError(
            f"--sweep views: {spec.name}'s fuser {model.fuser.name!r} serves only the {len(spec.data.views)} views it "
            f"is built for ({', '.join(spec.data.views)}); a views sweep needs a fuser that takes any number"
        )


def sweep(pipeline: str, overrides: list[str], axis: str, values: tuple[int, ...], *, repeats: int = 5,
          precision: Optional[str] = None, device: str = "cpu") -> dict[str, Any]:
    """Each point's time, peak memory and FLOPs per sample, or why the pipeline cannot take it."""
    dev = pick_device(device)
    spec = random_init(load_pipeline(pipeline, list(overrides)))
    chosen = inference_precision(precision or spec.eval.precision, dev)
    if axis == "views":
        _check_any_views(spec, build_model(spec))
    at = resolution_overrides if axis == "resolution" else views_overrides
    points = []
    for value in values:
        try:
            point_spec = random_init(load_pipeline(pipeline, list(overrides) + at(spec, value)))
            points.append({axis: value, **_point(point_spec, chosen, repeats, dev)})
        except ReconError as e:
            points.append({axis: value, "error": str(e)})
        except (RuntimeError, MemoryError) as e:
            if "memory" not in str(e).lower():
                raise
            points.append({axis: value, "error": f"out of memory on {dev}: {str(e).splitlines()[0]}"})
        gc.collect()
    return {"pipeline": spec.name, "axis": axis, "device": str(dev), "threads": torch.get_num_threads(),
            "precision": chosen.record(), "points": points}


def _point(spec, precision, repeats: int, device: torch.device) -> dict[str, Any]:
    """One sample through the model as `recon reconstruct` runs it: seconds, peak memory, GFLOP."""
    model = build_model(spec).to(device)
    views = tuple(spec.data.views)
    one, two, side = random_inputs(spec, 2, device)
    net, _ = for_inference(model, two, views, side, optimise=True)
    with peak_memory(device) as peak, torch.inference_mode(), precision.autocast():
        seconds = wall_seconds(lambda: net(one, views, **side.of(1)), repeats, warmup=1, device=device)
    with torch.inference_mode():  # on two samples: the counter misses the oneDNN call that a batch of one takes
        gflop = flops(lambda: net(two, views, **side.of(2))) / 2e9
    return {"model_s": seconds, "peak_memory_mib": peak["mib"], "gflop": gflop, "gflop_s": gflop / seconds,
            "parameters": sum(p.numel() for p in model.parameters()), "output_resolution": net.resolution}
