"""The one build of the full reference model: shapes and the paper's layer sizes."""

import pytest
import torch
from torch import nn

from recon.core import build_model, load_pipeline
from recon.core.contracts.errors import PluginError, ShapeError


@pytest.fixture(scope="module")
def reference():
    spec = load_pipeline("enhanced_pix2vox", ["model.encoder.params.weights=none"])
    return build_model(spec).eval()


def test_maps_five_224px_views_to_64_cubed_logits(reference):
    with torch.no_grad():
        out = reference(torch.randn(2, 5, 3, 224, 224))
    assert out.logits.shape == (2, 64, 64, 64)
    assert out.weights.shape == (2, 5)
    assert torch.allclose(out.weights.sum(1), torch.ones(2))


def test_paper_layer_sizes(reference):
    mlp = [m for m in reference.fuser.mlp if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in mlp] == [(2048, 512), (512, 5)]
    assert any(isinstance(m, nn.Dropout) and m.p == 0.5 for m in reference.fuser.mlp)
    fc = [m for m in reference.decoder.fc if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in fc] == [(2048, 2048), (2048, 8 * 8 * 8 * 32)]
    convs = [m for m in reference.decoder.conv if isinstance(m, nn.Conv3d)]
    assert [(c.in_channels, c.out_channels) for c in convs] == [(32, 16), (16, 8), (8, 4), (4, 1)]
    assert sum(isinstance(m, nn.Upsample) for m in reference.decoder.conv) == 3
    assert sum(isinstance(m, nn.BatchNorm3d) for m in reference.decoder.conv) == 3
    assert reference.encoder.out_spec.channels == 2048


def test_attention_fuser_refuses_other_views(reference):
    with pytest.raises(ShapeError, match="serves exactly the views it was trained on"):
        reference(torch.randn(1, 4, 3, 64, 64), views=("front", "left", "right", "back"))
    with pytest.raises(ShapeError, match=r"images must be \[B, V, 3, H, W\] with V = 5"):
        reference(torch.randn(1, 4, 3, 64, 64))


def test_offline_without_cached_weights_says_what_to_do(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    spec = load_pipeline("enhanced_pix2vox")
    with pytest.raises(PluginError) as e:
        build_model(spec)
    message = str(e.value)
    assert "resnet50-0676ba61.pth" in message and str(tmp_path) in message
    assert "model.encoder.params.weights=none" in message


def test_weights_from_a_state_dict_file(tmp_path):
    import torchvision

    net = torchvision.models.resnet18(weights=None)
    torch.save(net.state_dict(), tmp_path / "r18.pth")
    spec = load_pipeline(
        "enhanced_pix2vox_cpu", [f"model.encoder.params.weights={tmp_path / 'r18.pth'}"]
    )
    model = build_model(spec)
    assert torch.equal(model.encoder.body[0].weight, net.conv1.weight)
