"""Pix2Vox-A and Pix2Vox-F: the paper's layer shapes and parameter counts, one training step each at
CPU size, the context-aware fusion over any views, and numerically safe logits."""

import pytest
import torch
from torch import nn

from recon.core import (
    BuildContext,
    FeatureSpec,
    build_loss,
    build_model,
    build_stage,
    load_pipeline,
)
from recon.core.contracts.errors import PluginError
from recon.core.run.device import fast_layout

VIEWS = ("front", "left", "right", "back", "top")
NO_WEIGHTS = "model.encoder.params.weights=none"


def build(name, *overrides):
    return build_model(load_pipeline(name, [NO_WEIGHTS, *overrides]))


@pytest.fixture(scope="module")
def paper_models():
    return {name: build(name).eval() for name in ("pix2vox_f", "pix2vox_a")}


def count(module):
    return sum(p.numel() for p in module.parameters())


# The paper's 7.41M and 114.24M count the frozen VGG16-bn layers too (2,918,976 parameters);
# without them the models hold 4.52M and 111.33M.
@pytest.mark.parametrize("name, paper, exact", [("pix2vox_f", 7.41e6, 7_436_307), ("pix2vox_a", 114.24e6, 114_244_467)])
def test_parameter_counts_match_the_paper_counting_the_frozen_vgg(paper_models, name, paper, exact):
    model = paper_models[name]
    assert count(model.encoder.vgg) == 2_918_976
    assert count(model) == exact
    assert count(model) == pytest.approx(paper, rel=0.005)


def widths(modules, kind):
    return [(m.in_channels, m.out_channels) for m in modules if isinstance(m, kind)]


def test_paper_layer_sizes(paper_models):
    f, a = paper_models["pix2vox_f"], paper_models["pix2vox_a"]
    assert widths(a.encoder.head, nn.Conv2d) == [(512, 512), (512, 512), (512, 256)]
    assert [c.kernel_size for c in a.encoder.head if isinstance(c, nn.Conv2d)] == [(3, 3), (3, 3), (1, 1)]
    assert widths(f.encoder.head, nn.Conv2d) == [(512, 512), (512, 256), (256, 128)]
    assert widths(a.encoder.decoder, nn.ConvTranspose3d) == [(2048, 512), (512, 128), (128, 32), (32, 8)]
    assert widths(f.encoder.decoder, nn.ConvTranspose3d) == [(256, 128), (128, 64), (64, 32), (32, 8)]
    assert widths(a.encoder.to_volume, nn.ConvTranspose3d) == [(8, 1)]
    for model in (f, a):
        assert model.encoder.out_spec == FeatureSpec("volumetric", 9, (32,))
        assert widths(model.fuser.modules(), nn.Conv3d) == [(9, 16), (16, 8), (8, 4), (4, 2), (2, 1)]
    assert widths(a.decoder.modules(), nn.Conv3d) == [(1, 32), (32, 64), (64, 128)]
    assert [(m.in_features, m.out_features) for m in a.decoder.fc if isinstance(m, nn.Linear)] == [
        (8192, 2048),
        (2048, 8192),
    ]
    assert widths(a.decoder.modules(), nn.ConvTranspose3d) == [(128, 64), (64, 32), (32, 1)]
    assert count(f.decoder) == 0
    assert widths(fuser(multiscale=True).score, nn.Conv3d) == [(30, 1)]


def test_one_224px_sample_through_pix2vox_a_has_the_papers_shapes(paper_models):
    model = paper_models["pix2vox_a"]
    shapes = {}
    for name in ("vgg", "head"):
        getattr(model.encoder, name).register_forward_hook(lambda m, i, o, name=name: shapes.update({name: o.shape}))
    with torch.no_grad():
        volumes = model.encoder(torch.randn(1, 5, 3, 224, 224))
        fused = model.fuser(volumes, VIEWS)
        logits = model.decoder(fused.fused)
    assert shapes == {"vgg": (5, 512, 28, 28), "head": (5, 256, 8, 8)}
    assert volumes.shape == (1, 5, 9, 32, 32, 32)
    assert 0 <= volumes[:, :, -1].min() and volumes[:, :, -1].max() <= 1  # the coarse volume: probabilities
    assert fused.fused.shape == (1, 1, 32, 32, 32) and fused.weights.shape == (1, 5, 32, 32, 32)
    assert logits.shape == (1, 32, 32, 32) and torch.isfinite(logits).all()


def test_pix2vox_f_head_at_224px_gives_128_x_4x4(paper_models):
    with torch.no_grad():
        assert paper_models["pix2vox_f"].encoder.head(torch.randn(1, 512, 28, 28)).shape == (1, 128, 4, 4)


@pytest.mark.parametrize("name, freeze", [("pix2vox_f", "false"), ("pix2vox_a", "true")])
def test_trains_one_step_on_cpu_at_64px(name, freeze):
    torch.manual_seed(0)
    spec = load_pipeline(name, [NO_WEIGHTS, "data.image_size=64", f"model.encoder.params.freeze={freeze}"])
    # In the trainer's layout: oneDNN's backward for the few-channel 32^3 convolutions (8 s -> 0.2 s).
    model, loss = fast_layout(build_model(spec).train(), torch.device("cpu")), build_loss(spec)
    assert spec.loss.type == "bce" and spec.train.lr == 1e-3 and spec.data.resolution == 32
    images, target = torch.randn(2, 5, 3, 64, 64), (torch.rand(2, 32, 32, 32) > 0.7).float()
    before = model.encoder.to_volume[0].weight.detach().clone()
    optimizer = torch.optim.Adam(model.parameters(), lr=spec.train.lr)
    value = loss(model(images, VIEWS).logits, target)
    value.backward()
    optimizer.step()
    assert torch.isfinite(value)
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters() if p.requires_grad)
    assert not torch.equal(model.encoder.to_volume[0].weight, before)
    assert all(p.requires_grad == (freeze == "false") for p in model.encoder.vgg.parameters())


@pytest.mark.parametrize("size", [32, 64, 128])
def test_encoder_serves_views_smaller_than_the_papers(size):
    encoder = build_stage("encoder", {"type": "pix2vox", "params": {"weights": "none"}}, BuildContext(VIEWS, size, 16))
    with torch.no_grad():
        assert encoder(torch.randn(1, 2, 3, size, size)).shape == (1, 2, 9, 16, 16, 16)


def test_adaptive_pooling_equals_the_papers_max_pool_at_224px(paper_models):
    for name, side, kernel in (("pix2vox_a", 24, 3), ("pix2vox_f", 26, 4)):
        pool = next(m for m in paper_models[name].encoder.head if "MaxPoolTo" in type(m).__name__)
        x = torch.randn(1, 4, side, side)
        assert torch.equal(pool(x), nn.functional.max_pool2d(x, kernel))


def fuser(**params):
    ctx = BuildContext(VIEWS, 32, 8, FeatureSpec("volumetric", 9, (8,)))
    return build_stage("fuser", {"type": "context_aware", "params": params}, ctx).eval()


@pytest.mark.parametrize("multiscale", [False, True])
@pytest.mark.parametrize("views", [("top",), ("back", "front"), ("left", "top", "right"), VIEWS])
def test_context_aware_fusion_serves_any_views(views, multiscale):
    torch.manual_seed(0)
    f = fuser(multiscale=multiscale)
    features = torch.rand(2, len(views), 9, 8, 8, 8)
    with torch.no_grad():
        out = f(features, views)
        order = torch.randperm(len(views))
        shuffled = f(features[:, order], tuple(views[i] for i in order))
    assert out.fused.shape == (2, 1, 8, 8, 8)
    assert torch.allclose(out.weights.sum(dim=1), torch.ones(2, 8, 8, 8))
    assert torch.allclose(shuffled.fused, out.fused, atol=1e-6)
    coarse = features[:, :, -1]
    assert (out.fused.squeeze(1) >= coarse.amin(1) - 1e-6).all() and (
        out.fused.squeeze(1) <= coarse.amax(1) + 1e-6
    ).all()
    if len(views) == 1:
        assert torch.allclose(out.fused.squeeze(1), coarse[:, 0])


def test_pix2vox_f_reconstructs_from_fewer_views():
    model = build("pix2vox_f", "data.image_size=32").eval()
    with torch.no_grad():
        out = model(torch.randn(1, 2, 3, 32, 32), ("top", "left"))
    assert out.logits.shape == (1, 32, 32, 32) and out.weights.shape == (1, 2, 32, 32, 32)


@pytest.mark.parametrize("decoder", ["logit", "refiner"])
def test_logits_are_finite_at_certain_probabilities_and_still_learn(decoder):
    d = build_stage("decoder", {"type": decoder}, BuildContext(VIEWS, 32, 16, FeatureSpec("volume", 1, (16,))))
    p = torch.zeros(2, 1, 16, 16, 16)
    p[1] = 1.0
    p.requires_grad_()
    logits = d(p)
    assert torch.isfinite(logits).all() and logits.abs().max() <= 13.82
    target = 1 - p.detach().squeeze(1)  # confidently wrong everywhere
    nn.functional.binary_cross_entropy_with_logits(logits, target).backward()
    assert torch.isfinite(p.grad).all() and (p.grad != 0).all()
    if decoder == "logit":
        assert torch.allclose(torch.sigmoid(logits[0]), torch.full((16, 16, 16), 1e-6), rtol=1e-3)


def test_64_cubed_variant_adds_one_stage_to_decoder_and_refiner():
    model = build("pix2vox_a", "data.resolution=64", "data.image_size=32").eval()
    assert widths(model.encoder.decoder, nn.ConvTranspose3d) == [(2048, 512), (512, 128), (128, 32), (32, 16), (16, 8)]
    assert widths(model.decoder.modules(), nn.Conv3d) == [(1, 16), (16, 32), (32, 64), (64, 128)]
    assert [m.in_features for m in model.decoder.fc if isinstance(m, nn.Linear)] == [8192, 2048]
    with torch.no_grad():
        assert model(torch.randn(1, 1, 3, 32, 32), ("front",)).logits.shape == (1, 64, 64, 64)


def test_offline_without_cached_vgg_weights_says_what_to_do(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    with pytest.raises(PluginError) as e:
        build_model(load_pipeline("pix2vox_f"))
    message = str(e.value)
    assert "vgg16_bn-6c64b313.pth" in message and str(tmp_path) in message
    assert "model.encoder.params.weights=none" in message and "model.encoder.params.freeze=false" in message


def test_vgg_weights_from_a_torchvision_state_dict_are_loaded_and_frozen_by_default(tmp_path):
    import torchvision

    features = torchvision.models.vgg.make_layers(torchvision.models.vgg.cfgs["D"], batch_norm=True)[:27]
    state = {f"features.{k}": v for k, v in features.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(1)  # the classifier of a whole vgg16_bn file is ignored
    torch.save(state, tmp_path / "vgg16_bn.pth")
    ctx = BuildContext(VIEWS, 32, 16)
    encoder = build_stage(
        "encoder", {"type": "pix2vox", "params": {"variant": "F", "weights": str(tmp_path / "vgg16_bn.pth")}}, ctx
    )
    assert torch.equal(encoder.vgg[0].weight, features[0].weight)
    assert not any(p.requires_grad for p in encoder.vgg.parameters())
    assert all(p.requires_grad for p in encoder.head.parameters())
