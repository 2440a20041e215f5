"""A contract test parametrized over every registered stage plugin, built with default params
(a dataset source on a tiny dataset in its own layout)."""

import numpy as np
import pytest
import torch

from recon.core import (
    CAMERA_DIM,
    BuildContext,
    DatasetSource,
    FeatureSpec,
    build_stage,
    collate_views,
    get_registry,
    load_pipeline,
)
from recon.core.contracts.features import PER_VIEW
from recon.core.data.sources import build_source

from r2n2_fixture import build_fixture

VIEWS = ("front", "left", "right", "back", "top")
CTX = BuildContext(views=VIEWS, image_size=32, resolution=16)
SAMPLE_SPECS = {
    "pooled": FeatureSpec("pooled", 16),
    "spatial": FeatureSpec("spatial", 8, (8, 8)),
    "volumetric": FeatureSpec("volumetric", 4, (8,)),
    "vector": FeatureSpec("vector", 16),
    "volume": FeatureSpec("volume", 4, (8,)),
}


def entries(stage):
    return [pytest.param(e, id=e.name) for e in get_registry()[stage].entries()]


def default_params(entry):
    # Pretrained weights are never in a test machine's cache: every stage's `weights` takes "none".
    return {"weights": "none"} if "weights" in entry.cls.Params.model_fields else {}


def sample(spec: FeatureSpec, batch=2, views=len(VIEWS)):
    return torch.randn(spec.expected_shape(batch, views), requires_grad=True)


def assert_backward(out: torch.Tensor, module: torch.nn.Module, inputs: torch.Tensor):
    if not out.requires_grad:  # a non-learned stage (a silhouette encoder, say) passes no gradient
        assert not any(p.requires_grad for p in module.parameters())
        return
    out.float().square().mean().backward()
    trainable = [p for p in module.parameters() if p.requires_grad]
    assert all(p.grad is not None for p in trainable), "a trainable parameter got no gradient"
    if trainable or inputs.grad is not None:
        grads = [p.grad for p in trainable] + ([inputs.grad] if inputs.grad is not None else [])
        assert all(torch.isfinite(g).all() for g in grads)


@pytest.mark.parametrize("entry", entries("encoder"))
def test_encoder_contract(entry):
    encoder = build_stage("encoder", {"type": entry.name, "params": default_params(entry)}, CTX)
    images = torch.randn(2, len(VIEWS), 3, 32, 32, requires_grad=True)
    masks = (torch.rand(2, len(VIEWS), 32, 32) > 0.5).float()
    out = encoder.encode(images, masks)  # the reconstructor's way in
    encoder.out_spec.check(out, f"encoder {entry.name}", len(VIEWS))
    assert encoder.out_spec.kind in PER_VIEW
    assert_backward(out, encoder, images)


def fuser_cases():
    for e in get_registry()["fuser"].entries():
        for kind in sorted(e.cls.takes):
            yield pytest.param(e, kind, id=f"{e.name}-{kind}")


@pytest.mark.parametrize("entry, kind", list(fuser_cases()))
def test_fuser_contract(entry, kind):
    spec = SAMPLE_SPECS[kind]
    fuser = build_stage(
        "fuser", {"type": entry.name, "params": default_params(entry)}, BuildContext(VIEWS, 32, 16, spec)
    )
    features = sample(spec)
    out = fuser(features, VIEWS)
    fuser.out_spec.check(out.fused, f"fuser {entry.name}", len(VIEWS))
    assert fuser.out_spec.kind not in PER_VIEW
    if out.weights is not None:
        assert out.weights.shape[:2] == (2, len(VIEWS))
    assert_backward(out.fused, fuser, features)
    if fuser.any_views:
        subset = ("top", "front")
        out = fuser(sample(spec, views=2), subset)
        fuser.out_spec.check(out.fused, f"fuser {entry.name} on two views", 2)


def decoder_cases():
    for e in get_registry()["decoder"].entries():
        for kind in sorted(e.cls.takes):
            yield pytest.param(e, kind, id=f"{e.name}-{kind}")


# A decoder's volume comes from its fuser at the output resolution: one channel, like a carved hull.
DECODER_INPUTS = {**SAMPLE_SPECS, "volume": FeatureSpec("volume", 1, (16,))}


@pytest.mark.parametrize("entry, kind", list(decoder_cases()))
def test_decoder_contract(entry, kind):
    spec = DECODER_INPUTS[kind]
    decoder = build_stage(
        "decoder", {"type": entry.name, "params": default_params(entry)}, BuildContext(VIEWS, 32, 16, spec)
    )
    fused = sample(spec)
    logits = decoder(fused)
    assert logits.shape == (2, decoder.resolution, decoder.resolution, decoder.resolution)
    assert decoder.resolution == 16
    assert_backward(logits, decoder, fused)


@pytest.mark.parametrize("entry", entries("loss"))
def test_loss_contract(entry):
    loss = build_stage("loss", {"type": entry.name, "params": {}}, CTX)
    logits = torch.randn(2, 16, 16, 16, requires_grad=True)
    target = (torch.rand(2, 16, 16, 16) > 0.7).float()
    total, terms = loss.breakdown(logits, target)
    assert total.ndim == 0 and torch.isfinite(total) and terms
    total.backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0
    perfect = (target * 40 - 20).requires_grad_()
    assert loss(perfect, target) < total


@pytest.mark.parametrize("entry", entries("postproc"))
def test_postproc_contract(entry):
    step = build_stage("postproc", {"type": entry.name, "params": {}}, CTX)
    rng = np.random.default_rng(0)
    grids = rng.random((2, 16, 16, 16)).astype(np.float32)
    if step.takes == "occupancy":
        grids = grids > 0.6
    out = step(grids, 0.5)
    assert out.shape == grids.shape
    assert out.dtype == (bool if step.gives == "occupancy" else np.float32)


# A tiny dataset in each built-in source's layout, and the pipeline that reads it: (spec, root).
TINY_DATA = [
    "data.samples=8",
    "data.resolution=16",
    "data.image_size=32",
    "data.points=32",
    "data.num_workers=0",
    "data.split={train: 0.5, val: 0.25, test: 0.25}",
]


def _synthetic(tmp):
    return load_pipeline("enhanced_pix2vox_cpu", TINY_DATA + [f"data.root={tmp}"]), tmp


def _folder(tmp):
    spec, _ = _synthetic(tmp)
    build_source(spec.data).prepare(tmp, progress=False)  # generated by the synthetic source, read by the folder one
    spec = load_pipeline("enhanced_pix2vox_cpu", TINY_DATA + ["data.source={type: folder, params: {root: %s}}" % tmp])
    return spec, tmp


def _r2n2(tmp):
    build_fixture(tmp, per_category=4)
    views = "data.views=[r2n2_00, r2n2_01]"
    return load_pipeline(
        "enhanced_pix2vox_shapenet",
        [f"data.root={tmp}", "data.source.params.views=2", views, "data.image_size=32", "data.num_workers=0"],
    ), tmp


DATASET_FIXTURES = {"synthetic": _synthetic, "folder": _folder, "r2n2_shapenet": _r2n2}


@pytest.mark.parametrize("entry", entries("dataset"))
def test_dataset_contract(entry, tmp_path):
    if entry.name not in DATASET_FIXTURES:
        assert entry.source.package != "recon", f"built-in dataset source {entry.name!r} has no tiny dataset here"
        pytest.skip(f"dataset source {entry.name!r} ({entry.source}) has no tiny dataset in this contract test")
    spec, root = DATASET_FIXTURES[entry.name](tmp_path)
    source = build_source(spec.data)
    assert isinstance(source, DatasetSource) and source.name == entry.name and entry.summary
    assert source.prepare(root, progress=False) == root
    v, s, r = len(spec.data.views), spec.data.image_size, spec.data.resolution
    for split in ("train", "val", "test"):
        dataset = source.open(root, split, augment=split == "train", load_points=True)
        assert len(dataset) > 0, split
        batch = collate_views([dataset[i] for i in range(min(2, len(dataset)))])
        b = len(batch["ids"])
        assert batch["images"].shape == (b, v, 3, s, s) and batch["images"].dtype == torch.float32
        assert batch["masks"].shape == (b, v, s, s)
        assert batch["voxels"].shape == (b, r, r, r)
        assert tuple(batch["views"]) == tuple(spec.data.views) and len(batch["kinds"]) == b
        assert batch["points"].ndim == 3 and batch["points"].shape[0] == b and batch["points"].shape[2] == 3
        assert ((batch["voxels"] == 0) | (batch["voxels"] == 1)).all()
        assert batch["cameras"].shape == (b, v, CAMERA_DIM)  # every view travels with its camera
