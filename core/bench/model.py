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
from ..evaluation.evaluate import turns
from ..model.builder import build_loss, build_model, build_postproc
from ..model.inference import optimise_for_inference
from ..run.device import fast_layout, make_optimizer, pick_device
from ..run.predict import probabilities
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


def _inputs(spec, batch: int, device: torch.device):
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
          bfloat16: bool = False, float16: bool = False, train: bool = True,
          device: str = "cpu", optimise: bool = True, compile: bool = False, data: bool = True,
          against: str | None = None) -> dict[str, Any]:
    spec = random_init(load_pipeline(pipeline, list(overrides)))
    dev = pick_device(device)
    model = build_model(spec).to(dev)
    dtype = torch.bfloat16 if bfloat16 else torch.float16 if float16 else None
    autocast = torch.autocast(dev.type, dtype=dtype) if dtype is not None else nullcontext()
    one, many, side = _inputs(spec, batch, dev)
    out: dict[str, Any] = {
        "pipeline": spec.name,
        "device": str(dev),
        "views": len(spec.data.views),
        "image_size": spec.data.image_size,
        "resolution": spec.data.resolution,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "autocast": str(dtype).replace("torch.", "") if dtype else None,
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    net, folds = _for_inference(model, many, tuple(spec.data.views), side, optimise)
    out.update({"optimised": optimise, **folds})
    out.update(_bench_inference(spec, net, one, many, side, autocast, repeats, dev, compile))
    if against:
        out.update(_bench_against(spec, net, against, one, many, side, autocast, repeats, dev, optimise))
    trainable = [p for p in model.parameters() if p.requires_grad]
    if train and trainable:
        out.update(_bench_training(spec, model, many, side, autocast, max(2, repeats // 2), dev))
    if data:
        out.update(_bench_data(spec, out.get("train_samples_s")))
    return out


def _bench_inference(spec, net, one, many, side, autocast, repeats, device, compile) -> dict[str, Any]:
    views = tuple(spec.data.views)
    chain = build_postproc(spec)
    threshold = spec.eval.threshold if isinstance(spec.eval.threshold, float) else 0.5
    out: dict[str, Any] = {}
    if compile:
        start = time.perf_counter()
        compiled = torch.compile(net)
        try:
            with torch.inference_mode():
                compiled(one, views, **side.of(1))
            net, out["compile_s"] = compiled, time.perf_counter() - start
        except Exception as e:  # dynamo's errors have no common base; the figures then stay eager
            out["compile_error"] = f"{type(e).__name__}: {str(e).strip().splitlines()[0]}"

    def run_model(x):
        return net(x, views, **side.of(len(x)))

    def run_encoder(x):
        return net.encoder.encode(x, side.masks[: len(x)])

    def full(x):  # as evaluation and `recon reconstruct` run it, over the declared turns
        batch = {"images": x, "views": views, **side.of(len(x))}
        probs, _ = probabilities(lambda b: net(b["images"], views, masks=b["masks"], cameras=b["cameras"]), batch,
                                 spec.eval.symmetries)
        return chain(probs.cpu().numpy(), threshold)

    with torch.inference_mode(), autocast, peak_memory(device) as peak:
        enc1 = wall_seconds(lambda: run_encoder(one), repeats, device=device)
        mod1 = wall_seconds(lambda: run_model(one), repeats, device=device)
        full1 = wall_seconds(lambda: full(one), repeats, device=device)
        encb = wall_seconds(lambda: run_encoder(many), max(2, repeats // 2), warmup=1, device=device)
        modb = wall_seconds(lambda: run_model(many), max(2, repeats // 2), warmup=1, device=device)
    batch = len(many)
    out.update(
        {
            "encoder_s": enc1,
            "model_s": mod1,
            "model_postproc_s": full1,
            "turns": turns(spec),
            "model_over_encoder": mod1 / enc1,
            "model_postproc_over_encoder": full1 / enc1,
            "throughput_samples_s": batch / modb,
            "encoder_throughput_samples_s": batch / encb,
            "batch_model_over_encoder": modb / encb,
            "peak_memory_inference_mib": peak["mib"],
        }
    )
    return out


def _for_inference(model, images, views, side: Side, optimise: bool) -> tuple[torch.nn.Module, dict[str, Any]]:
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


def _bench_against(spec, net, other: str, one, many, side, autocast, repeats, device, optimise) -> dict[str, Any]:
    """Another pipeline's model on the same images, timed beside this one's, each prepared alike."""
    views = tuple(spec.data.views)
    other_spec = random_init(load_pipeline(other, [f"data.image_size={spec.data.image_size}"]))
    if tuple(other_spec.data.views) != views:
        raise PipelineError(
            f"bench --against {other}: it takes the views {', '.join(other_spec.data.views)}, "
            f"{spec.name} takes {', '.join(views)}; the two must read the same images"
        )
    rival, _ = _for_inference(build_model(other_spec).to(device), many, views, side, optimise)
    with torch.inference_mode(), autocast:
        mine = wall_seconds(lambda: net(one, views, **side.of(1)), repeats, device=device)
        theirs = wall_seconds(lambda: rival(one, views, **side.of(1)), repeats, device=device)
        # The arithmetic of each, so a ratio of times can be read against the ratio of work:
        # counted on two samples, since the counter does not see the oneDNN call that a batch of
        # one takes in recon's Conv3d.
        two = torch.cat([one, one])
        flops = [_flops(lambda m=m: m(two, views, **side.of(2))) / 2 for m in (net, rival)]
    return {
        "against": other_spec.name,
        "against_resolution": other_spec.data.resolution,
        "against_parameters": sum(p.numel() for p in rival.parameters()),
        "against_s": theirs,
        "against_model_s": mine,
        "against_over_model": theirs / mine,
        "model_gflops": flops[0] / 1e9,
        "against_gflops": flops[1] / 1e9,
    }


def _flops(fn: Callable[[], Any]) -> float:
    """Floating-point operations of one call (a multiply-add counts two), by PyTorch's counter."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())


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


def _bench_training(spec, model, images, side: Side, autocast, repeats, device) -> dict[str, Any]:
    step, optimizer = training_step(spec, model, images, random_target(spec, images.shape[0], device), side.masks,
                                    autocast, device, cameras=side.cameras)

    def encoder_step():
        model.zero_grad(set_to_none=True)
        with autocast:
            feats = model.encoder.encode(images, side.masks)
        feats.float().mean().backward()

    with peak_memory(device) as peak:
        enc = wall_seconds(encoder_step, repeats, warmup=1, device=device)
        full = wall_seconds(step, repeats, warmup=1, device=device)
        # The update alone, on the last step's gradients: the part of a step that grows with the
        # parameters, not with the images (the encoder's among them).
        update = wall_seconds(optimizer.step, repeats, warmup=1, device=device)
    return {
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


def print_table(result: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        "measure",
        "value",
        title=f"recon bench: {result['pipeline']} on {result['device']} "
        f"({result['views']} views, {result['image_size']} px, {result['resolution']}^3, "
        f"{result['threads']} threads, autocast {result['autocast'] or 'off'})",
    )
    rows = [
        (
            "inference, 1 sample: model / bare encoder",
            f"{result['model_over_encoder']:.3f}x "
            f"({result['model_s'] * 1e3:.1f} ms / {result['encoder_s'] * 1e3:.1f} ms)",
        ),
        (
            "  with post-processing"
            + (f", averaged over {result['turns']} turns (eval.symmetries)" if result["turns"] > 1 else "")
            + " / bare encoder",
            f"{result['model_postproc_over_encoder']:.3f}x",
        ),
        (
            f"throughput, batch {result['batch']}",
            f"{result['throughput_samples_s']:.2f} samples/s "
            f"({result['batch_model_over_encoder']:.3f}x the encoder's time)",
        ),
        ("peak memory, inference", f"{result['peak_memory_inference_mib']:.0f} MiB"),
    ]
    if result["optimised"]:
        folds = "undone: it changed the output" if result["fold_undone"] else f"{result['folded_batchnorms']}"
        rows.append(
            (
                "inference as `recon reconstruct` runs it: channels-last, batch norms folded (max |change| of logits)",
                f"{folds} ({result['fold_bn_max_abs_diff']:.2e})",
            )
        )
    else:
        rows.append(("inference", "eager, the model as trained (--eager)"))
    if "against_s" in result:
        rows.append(
            (
                f"{result['against']} on the same sample ({result['against_resolution']}^3) / this model",
                f"{result['against_over_model']:.2f}x ({result['against_s'] * 1e3:.1f} ms / "
                f"{result['against_model_s'] * 1e3:.1f} ms)",
            )
        )
        rows.append(
            (
                "  their arithmetic per sample",
                f"{result['against_gflops'] / result['model_gflops']:.2f}x "
                f"({result['against_gflops']:.1f} / {result['model_gflops']:.1f} GFLOP)",
            )
        )
    if "compile_s" in result:
        rows.append(("torch.compile, first call", f"{result['compile_s']:.1f} s"))
    if "compile_error" in result:
        rows.append(("torch.compile failed (eager figures)", result["compile_error"]))
    if "train_step_s" in result:
        rows += [
            (
                "training step / encoder fwd+bwd",
                f"{result['train_step_over_encoder']:.3f}x "
                f"({result['train_step_s']:.3f} s / {result['encoder_fwd_bwd_s']:.3f} s)",
            ),
            (
                "  of it the optimizer's update / encoder fwd+bwd",
                f"{result['optimizer_step_s'] / result['encoder_fwd_bwd_s']:.3f}x ({result['optimizer_step_s']:.3f} s)",
            ),
            ("training samples/s", f"{result['train_samples_s']:.2f}"),
            ("peak memory, training steps", f"{result['peak_memory_training_mib']:.0f} MiB"),
        ]
    if "loader_samples_s" in result:
        rows += [
            (
                f"loader samples/s (batch {result['loader_batch']}, {result['loader_workers']} workers)",
                f"{result['loader_samples_s']:.1f}"
                + (f" ({result['loader_over_training']:.1f}x training)" if "loader_over_training" in result else ""),
            ),
            ("dataset generation samples/s", f"{result['generation_samples_s']:.1f}"),
        ]
    for row in rows:
        table.add_row(*row)
    Console().print(table)
