"""``recon bench``: where a pipeline's time goes, as ratios measured in one process.

Every figure is a median over repeats after warm-up, and each is set beside the bare encoder on
the same images, so the ratios hold from machine to machine better than the seconds do. Models
are built with random initialisation: weights do not change speed, and bench runs offline.

The data side is timed on a small dataset generated in a temporary folder at the pipeline's
image size and resolution: generation samples/s, and the loader's samples/s (the pipeline's batch
size, two workers) set beside the training step's. Peak memory is per phase: the resident set
(Linux's VmHWM, reset before each phase) on the CPU, the allocator's peak on CUDA.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any, Callable, Optional

import torch

from ..config.loader import load_pipeline
from ..contracts.errors import PipelineError
from ..data.rigs import example_cameras
from ..model.builder import build_loss, build_model, build_postproc
from ..model.inference import optimise_for_inference
from ..run.device import Precision, fast_layout, inference_precision, make_optimizer, pick_device, training_precision
from ..run.predict import probabilities, turns
from .roofline import achieved, flops, machine_peak
from .timing import peak_memory, wall_seconds

# Samples in the generated dataset that the loader is timed on: a few batches after warm-up.
DATA_SAMPLES = 48


def _scramble_batchnorm(module: torch.nn.Module) -> None:
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for bn in module.modules():
            if isinstance(bn, torch.nn.modules.batchnorm._BatchNorm) and bn.track_running_stats:
                bn.running_mean.copy_(torch.randn(bn.num_features, generator=g) * 0.1)
                bn.running_var.copy_(torch.rand(bn.num_features, generator=g) + 0.5)


@dataclass(frozen=True)
class Side:
    """What a model reads beside the images of a random batch: the views' masks and cameras."""

    masks: torch.Tensor
    cameras: Optional[torch.Tensor]

    def of(self, n: int) -> dict[str, Optional[torch.Tensor]]:
        """The keyword arguments of the model for the first ``n`` samples."""
        return {"masks": self.masks[:n], "cameras": None if self.cameras is None else self.cameras[:n]}


def random_inputs(spec, batch: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, Side]:
    """A random sample ``[1, V, 3, S, S]``, a random batch, and what the model reads beside them (seed 0)."""
    views, size = len(spec.data.views), spec.data.image_size
    g = torch.Generator().manual_seed(0)
    one = torch.randn(1, views, 3, size, size, generator=g)
    many = torch.randn(batch, views, 3, size, size, generator=g)
    masks = (torch.rand(batch, views, size, size, generator=g) > 0.5).float()
    cameras = example_cameras(spec.data, batch)
    return one.to(device), many.to(device), Side(masks.to(device), None if cameras is None else cameras.to(device))


def random_init(spec):
    for stage in (spec.model.encoder, spec.model.fuser, spec.model.decoder):
        if "weights" in stage.params:  # random initialisation: the convention for every `weights`
            stage.params["weights"] = "none"
    return spec


def bench(pipeline: str, overrides: list[str] = (), repeats: int = 5, batch: int = 8,
          precision: Optional[str] = None, train: bool = True, device: str = "cpu", optimise: bool = True,
          compile: bool = False, data: bool = True, against: str | None = None,
          second: bool = True) -> dict[str, Any]:
    """Every figure of ``recon bench`` for ``pipeline``: inference in ``precision`` (default: the
    pipeline's eval.precision) beside its bare encoder, the same in a ``second`` precision (float32
    beside a reduced one, the device's reduced one beside float32), the roofline, and training in
    its own precision (train.amp)."""
    spec = random_init(load_pipeline(pipeline, list(overrides)))
    dev = pick_device(device)
    model = build_model(spec).to(dev)
    chosen = inference_precision(precision or spec.eval.precision, dev)
    one, many, side = random_inputs(spec, batch, dev)
    out: dict[str, Any] = {
        "pipeline": spec.name,
        "device": str(dev),
        "views": len(spec.data.views),
        "image_size": spec.data.image_size,
        "resolution": spec.data.resolution,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "precision": chosen.record(),
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    net, folds = for_inference(model, many, tuple(spec.data.views), side, optimise)
    out.update({"optimised": optimise, **folds})
    out.update(_bench_inference(spec, net, one, many, side, chosen, repeats, dev, compile))
    out.update(_bench_precisions(spec, net, one, many, side, chosen, out, repeats, dev, second))
    if against:
        out.update(_bench_against(spec, net, against, one, many, side, chosen, repeats, dev, optimise))
    trainable = [p for p in model.parameters() if p.requires_grad]
    if train and trainable:
        out.update(_bench_training(spec, model, many, side, training_precision(spec.train, dev),
                                   max(2, repeats // 2), dev))
    if data:
        out.update(_bench_data(spec, out.get("train_samples_s")))
    return out


def _time_model(spec, net, one, many, side: Side, precision: Precision, repeats: int, device) -> dict[str, float]:
    """The bare encoder and the model on one sample and on the batch, in ``precision``."""
    views = tuple(spec.data.views)

    def run_model(x):
        return net(x, views, **side.of(len(x)))

    def run_encoder(x):
        return net.encoder.encode(x, side.masks[: len(x)])

    with torch.inference_mode(), precision.autocast():
        return {
            "encoder_s": wall_seconds(lambda: run_encoder(one), repeats, device=device),
            "model_s": wall_seconds(lambda: run_model(one), repeats, device=device),
            "batch_encoder_s": wall_seconds(lambda: run_encoder(many), max(2, repeats // 2), warmup=1, device=device),
            "batch_model_s": wall_seconds(lambda: run_model(many), max(2, repeats // 2), warmup=1, device=device),
        }


def _bench_inference(spec, net, one, many, side, precision: Precision, repeats, device, compile) -> dict[str, Any]:
    views = tuple(spec.data.views)
    chain = build_postproc(spec)
    threshold = spec.eval.threshold if isinstance(spec.eval.threshold, float) else 0.5
    out: dict[str, Any] = {}
    if compile:
        start = time.perf_counter()
        compiled = torch.compile(net)
        try:
            with torch.inference_mode(), precision.autocast():
                compiled(one, views, **side.of(1))
            net, out["compile_s"] = compiled, time.perf_counter() - start
        except Exception as e:  # dynamo's errors have no common base; the figures then stay eager
            out["compile_error"] = f"{type(e).__name__}: {str(e).strip().splitlines()[0]}"

    def full(x):  # as evaluation and `recon reconstruct` run it, over the declared turns
        batch = {"images": x, "views": views, **side.of(len(x))}
        probs, _ = probabilities(lambda b: net(b["images"], views, masks=b["masks"], cameras=b["cameras"]), batch,
                                 spec.eval.symmetries)
        return chain(probs.cpu().numpy(), threshold)

    with peak_memory(device) as peak:
        times = _time_model(spec, net, one, many, side, precision, repeats, device)
        with torch.inference_mode(), precision.autocast():
            full1 = wall_seconds(lambda: full(one), repeats, device=device)
    batch = len(many)
    out.update(
        {
            **times,
            "model_postproc_s": full1,
            "turns": turns(spec),
            "model_over_encoder": times["model_s"] / times["encoder_s"],
            "model_postproc_over_encoder": full1 / times["encoder_s"],
            "throughput_samples_s": batch / times["batch_model_s"],
            "encoder_throughput_samples_s": batch / times["batch_encoder_s"],
            "batch_model_over_encoder": times["batch_model_s"] / times["batch_encoder_s"],
            "peak_memory_inference_mib": peak["mib"],
        }
    )
    return out


def second_precision(chosen: Precision) -> Precision:
    """What inference in ``chosen`` is timed beside: float32 beside a reduced precision; beside
    float32, the device's reduced one (auto's choice on CUDA, bfloat16 on a CPU)."""
    if chosen.dtype is not None:
        return inference_precision("float32", chosen.device)
    return inference_precision("auto" if chosen.device.type == "cuda" else "bfloat16", chosen.device)


TIMES = ("encoder_s", "model_s", "batch_encoder_s", "batch_model_s")


def _bench_precisions(spec, net, one, many, side, chosen: Precision, figures: dict[str, Any], repeats,
                      device, second: bool) -> dict[str, Any]:
    """The model in ``chosen`` (``figures``) and, if ``second``, in :func:`second_precision`, timed in
    this process, each beside the machine's peak in its precision: the roofline, and the reduced
    precision's speed-up."""
    timed = [chosen] + ([second_precision(chosen)] if second else [])
    times = {chosen.name: {k: figures[k] for k in TIMES}}
    for precision in timed[1:]:
        times[precision.name] = _time_model(spec, net, one, many, side, precision, repeats, device)
    views = tuple(spec.data.views)
    two = torch.cat([one, one])  # counted on two samples: the counter misses the oneDNN call a batch of one takes
    with torch.inference_mode():
        encoder_gflop = flops(lambda: net.encoder.encode(two, side.masks[:2])) / 2e9
        model_gflop = flops(lambda: net(two, views, **side.of(2))) / 2e9
    peaks = {p.name: machine_peak(p.dtype, device) for p in timed}
    fractions = {
        name: {
            f"{part}_{at}": achieved(gflop, n, t[f"{prefix}{part}_s"], peaks[name])
            for part, gflop in (("encoder", encoder_gflop), ("model", model_gflop))
            for at, n, prefix in (("one_sample", 1, ""), ("batch", len(many), "batch_"))
        }
        for name, t in times.items()
    }
    out: dict[str, Any] = {
        "precisions": times,
        "roofline": {"peak": peaks, "encoder_gflop": encoder_gflop, "model_gflop": model_gflop,
                     "achieved": fractions},
    }
    if second:
        reduced, full = sorted(timed, key=lambda p: p.dtype is None)  # the reduced one first
        out["second_precision"] = timed[1].record()
        out["reduced_speedup"] = {
            "precision": reduced.name,
            "one_sample": times[full.name]["model_s"] / times[reduced.name]["model_s"],
            "batch": times[full.name]["batch_model_s"] / times[reduced.name]["batch_model_s"],
            "encoder_one_sample": times[full.name]["encoder_s"] / times[reduced.name]["encoder_s"],
        }
    return out


def for_inference(model, images, views, side: Side, optimise: bool) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The model as `recon reconstruct` runs it (``optimise``) or as trained, and what folding did."""
    model.eval()
    if not optimise:
        return model, {}
    # A copy, so training is timed on the model as the trainer has it. Fresh statistics are
    # nearly an identity, which would hide a wrong fold: they are scrambled first.
    _scramble_batchnorm(model)
    done = optimise_for_inference(model, images, views, **side.of(len(images)))
    return done.model, {
        "folded_batchnorms": done.folded,
        "fold_bn_max_abs_diff": done.max_abs_diff,
        "fold_undone": done.undone,
    }


def _bench_against(spec, net, other: str, one, many, side, chosen: Precision, repeats, device,
                   optimise) -> dict[str, Any]:
    """Another pipeline's model on the same images, prepared alike and in float32 as published,
    timed beside this one's in ``chosen`` and in float32."""
    views = tuple(spec.data.views)
    other_spec = random_init(load_pipeline(other, [f"data.image_size={spec.data.image_size}"]))
    if tuple(other_spec.data.views) != views:
        raise PipelineError(
            f"bench --against {other}: it takes the views {', '.join(other_spec.data.views)}, "
            f"{spec.name} takes {', '.join(views)}; the two must read the same images"
        )
    rival, _ = for_inference(build_model(other_spec).to(device), many, views, side, optimise)

    def mine():
        return net(one, views, **side.of(1))

    with torch.inference_mode():
        with chosen.autocast():
            ours = wall_seconds(mine, repeats, device=device)
        ours_float32 = ours if chosen.dtype is None else wall_seconds(mine, repeats, device=device)
        theirs = wall_seconds(lambda: rival(one, views, **side.of(1)), repeats, device=device)
        # The arithmetic of each, so a ratio of times can be read against the ratio of work:
        # counted on two samples, since the counter does not see the oneDNN call that a batch of
        # one takes in recon's Conv3d.
        two = torch.cat([one, one])
        work = [flops(lambda m=m: m(two, views, **side.of(2))) / 2 for m in (net, rival)]
    return {
        "against": other_spec.name,
        "against_resolution": other_spec.data.resolution,
        "against_parameters": sum(p.numel() for p in rival.parameters()),
        "against_s": theirs,
        "against_model_s": ours,
        "against_model_float32_s": ours_float32,
        "against_over_model": theirs / ours,
        "against_over_model_float32": theirs / ours_float32,
        "model_gflops": work[0] / 1e9,
        "against_gflops": work[1] / 1e9,
    }


def alternate(runs: dict[str, Callable[[], Any]], repeats: int, rounds: int) -> dict[str, float]:
    """Each run's median wall time over ``rounds`` rounds that time the runs in turn: on a noisy
    machine two things timed one after the other differ by more than many changes do."""
    times = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            times[name].append(wall_seconds(run, repeats, warmup=1))
    return {name: statistics.median(t) for name, t in times.items()}


def training_step(
    spec,
    model,
    images: torch.Tensor,
    target: torch.Tensor,
    masks=None,
    autocast=nullcontext(),
    device: torch.device = torch.device("cpu"),
    cameras=None,
) -> tuple[Callable[[], None], torch.optim.Optimizer]:
    """One optimizer step as the trainer takes it (the pipeline's loss plus the fuser's own terms),
    on a fixed batch, and its optimizer."""
    views = tuple(spec.data.views)
    loss_fn = build_loss(spec).to(device)
    optimizer = make_optimizer(
        [p for p in model.parameters() if p.requires_grad], spec.train.optimizer, spec.train.lr, spec.train.weight_decay
    )
    fast_layout(model, device)  # as the trainer lays the model out
    model.train()

    def step():
        optimizer.zero_grad(set_to_none=True)
        with autocast:
            out = model(images, views, masks=masks, cameras=cameras)
            loss = loss_fn(out.logits, target) + sum(model.auxiliary_losses(out, target).values())
        loss.backward()
        optimizer.step()

    return step, optimizer


def random_target(spec, batch: int, device: torch.device = torch.device("cpu")) -> torch.Tensor:
    return (torch.rand(batch, *(spec.data.resolution,) * 3) > 0.8).float().to(device)


def random_views(spec, batch: int) -> torch.Tensor:
    """A random batch of the pipeline's views, ``[B, V, 3, S, S]``, the same on every call (seed 0),
    so the variants of a timed comparison read the same input."""
    size = spec.data.image_size
    return torch.randn(batch, len(spec.data.views), 3, size, size, generator=torch.Generator().manual_seed(0))


def print_step_times(
    pipeline: str, batch: int, threads: int, rounds: int, times: dict[str, float], base: str, against: str
) -> None:
    """Each timed variant's training step, and its ratio to the ``base`` variant's (``against`` names it)."""
    print(f"{pipeline}, a training step at batch {batch}, {threads} thread(s), median of {rounds} rounds:")
    for name, t in times.items():
        print(f"  {name}: {t * 1e3:.0f} ms, {t / times[base]:.2f}x {against}")


def _bench_training(spec, model, images, side: Side, precision: Precision, repeats, device) -> dict[str, Any]:
    step, optimizer = training_step(spec, model, images, random_target(spec, images.shape[0], device), side.masks,
                                    precision.autocast(), device, cameras=side.cameras)

    def encoder_step():
        model.zero_grad(set_to_none=True)
        with precision.autocast():
            feats = model.encoder.encode(images, side.masks)
        feats.float().mean().backward()

    with peak_memory(device) as peak:
        enc = wall_seconds(encoder_step, repeats, warmup=1, device=device)
        full = wall_seconds(step, repeats, warmup=1, device=device)
        # The update alone, on the last step's gradients: the part of a step that grows with the
        # parameters, not with the images (the encoder's among them).
        update = wall_seconds(optimizer.step, repeats, warmup=1, device=device)
    return {
        "train_precision": precision.name,
        "train_step_s": full,
        "encoder_fwd_bwd_s": enc,
        "train_step_over_encoder": full / enc,
        "optimizer_step_s": update,
        "train_samples_s": images.shape[0] / full,
        "peak_memory_training_mib": peak["mib"],
    }


def _bench_data(spec, train_samples_s: float | None) -> dict[str, Any]:
    """Generation and loading of a small dataset at the pipeline's sizes, in a temporary folder."""
    from ..data.generator import generate_dataset
    from .loader import bench_loader

    with tempfile.TemporaryDirectory(prefix="recon-bench-") as tmp:
        start = time.perf_counter()
        generate_dataset(tmp, spec.data, progress=False, samples=DATA_SAMPLES)
        generation = DATA_SAMPLES / (time.perf_counter() - start)
        loader = bench_loader(tmp, batch_size=spec.train.batch_size, workers=2)
    out = {
        "generation_samples_s": generation,
        "loader_samples_s": loader,
        "loader_workers": 2,
        "loader_batch": spec.train.batch_size,
    }
    if train_samples_s:
        out["loader_over_training"] = loader / train_samples_s
    return out
