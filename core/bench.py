"""``recon bench``: where a pipeline's time goes, as ratios measured in one process.

Every figure is a median over repeats after warm-up, and each is set beside the bare encoder on
the same images, so the ratios hold from machine to machine better than the seconds do. Models
are built with random initialisation: weights do not change speed, and bench runs offline.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time
from contextlib import nullcontext
from typing import Any, Callable

import torch

from .config.loader import load_pipeline
from .engine.device import fast_layout
from .model.builder import build_loss, build_model, build_postproc


def median_seconds(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench(pipeline: str, overrides: list[str] = (), repeats: int = 5, batch: int = 8,
          channels_last: bool = False, bfloat16: bool = False, train: bool = True) -> dict[str, Any]:
    spec = load_pipeline(pipeline, list(overrides))
    for stage in (spec.model.encoder, spec.model.fuser, spec.model.decoder):
        if "weights" in stage.params:  # random initialisation: the convention for every `weights`
            stage.params["weights"] = "none"
    model = build_model(spec)
    chain = build_postproc(spec)
    views, size = tuple(spec.data.views), spec.data.image_size
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bfloat16 else nullcontext()
    g = torch.Generator().manual_seed(0)
    one = torch.randn(1, len(views), 3, size, size, generator=g)
    many = torch.randn(batch, len(views), 3, size, size, generator=g)
    masks = (torch.rand(batch, len(views), size, size, generator=g) > 0.5).float()
    threshold = spec.eval.threshold if isinstance(spec.eval.threshold, float) else 0.5

    def run_model(x):
        return model(x, views, masks=masks[: len(x)])

    def run_encoder(x):
        return model.encoder(x, masks=masks[: len(x)]) if model.encoder.uses_masks else model.encoder(x)

    def full(x):
        logits = run_model(x).logits
        return chain(torch.sigmoid(logits.float()).numpy(), threshold)

    out: dict[str, Any] = {"pipeline": spec.name, "views": len(views), "image_size": size,
                           "resolution": spec.data.resolution, "batch": batch, "threads": torch.get_num_threads(),
                           "parameters": sum(p.numel() for p in model.parameters())}
    model.eval()
    with torch.inference_mode(), autocast:
        enc1 = median_seconds(lambda: run_encoder(one), repeats)
        mod1 = median_seconds(lambda: run_model(one), repeats)
        full1 = median_seconds(lambda: full(one), repeats)
        encb = median_seconds(lambda: run_encoder(many), max(2, repeats // 2), warmup=1)
        modb = median_seconds(lambda: run_model(many), max(2, repeats // 2), warmup=1)
    out.update({
        "encoder_s": enc1, "model_s": mod1, "model_postproc_s": full1,
        "model_over_encoder": mod1 / enc1, "model_postproc_over_encoder": full1 / enc1,
        "throughput_samples_s": batch / modb, "encoder_throughput_samples_s": batch / encb,
        "batch_model_over_encoder": modb / encb, "peak_rss_inference_mib": peak_rss_mib(),
    })
    trainable = [p for p in model.parameters() if p.requires_grad]
    if train and trainable:
        out.update(_bench_training(spec, model, many, masks, views, autocast, max(2, repeats // 2)))
    return out


def _bench_training(spec, model, images, masks, views, autocast, repeats) -> dict[str, Any]:
    loss_fn = build_loss(spec)
    target = (torch.rand(images.shape[0], *(spec.data.resolution,) * 3) > 0.8).float()
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    fast_layout(model, torch.device("cpu"))  # as the trainer lays the model out
    model.train()

    def step():
        optimizer.zero_grad(set_to_none=True)
        with autocast:
            loss = loss_fn(model(images, views, masks=masks).logits, target)
        loss.backward()
        optimizer.step()

    def encoder_step():
        model.zero_grad(set_to_none=True)
        with autocast:
            feats = model.encoder(images, masks=masks) if model.encoder.uses_masks else model.encoder(images)
        feats.float().mean().backward()

    enc = median_seconds(encoder_step, repeats, warmup=1)
    full = median_seconds(step, repeats, warmup=1)
    return {"train_step_s": full, "encoder_fwd_bwd_s": enc, "train_step_over_encoder": full / enc,
            "train_samples_s": images.shape[0] / full, "peak_rss_training_mib": peak_rss_mib()}


def _print_table(result: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table("measure", "value", title=f"recon bench: {result['pipeline']} "
                  f"({result['views']} views, {result['image_size']} px, {result['resolution']}^3, "
                  f"{result['threads']} threads)")
    rows = [
        ("inference, 1 sample: model / bare encoder", f"{result['model_over_encoder']:.3f}x "
         f"({result['model_s'] * 1e3:.1f} ms / {result['encoder_s'] * 1e3:.1f} ms)"),
        ("  with post-processing / bare encoder", f"{result['model_postproc_over_encoder']:.3f}x"),
        (f"throughput, batch {result['batch']}", f"{result['throughput_samples_s']:.2f} samples/s "
         f"({result['batch_model_over_encoder']:.3f}x the encoder's time)"),
        ("peak RSS after inference", f"{result['peak_rss_inference_mib']:.0f} MiB"),
    ]
    if "train_step_s" in result:
        rows += [
            ("training step / encoder fwd+bwd", f"{result['train_step_over_encoder']:.3f}x "
             f"({result['train_step_s']:.3f} s / {result['encoder_fwd_bwd_s']:.3f} s)"),
            ("training samples/s", f"{result['train_samples_s']:.2f}"),
            ("peak RSS after training steps", f"{result['peak_rss_training_mib']:.0f} MiB"),
        ]
    for row in rows:
        table.add_row(*row)
    Console().print(table)


def run_bench(args: argparse.Namespace) -> int:
    result = bench(args.pipeline, args.overrides, repeats=args.repeats, batch=args.batch,
                   channels_last=args.channels_last, bfloat16=args.bfloat16, train=not args.no_train)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_table(result)
    return 0


def register(sub) -> None:
    from .cli import add_set_arg

    p = sub.add_parser("bench", help="time a pipeline against its bare encoder, in one process")
    p.add_argument("--pipeline", default="enhanced_pix2vox")
    add_set_arg(p)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--channels-last", action="store_true")
    p.add_argument("--bfloat16", action="store_true", help="bfloat16 autocast on the CPU")
    p.add_argument("--no-train", action="store_true", help="skip the training-step figures")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_bench)
