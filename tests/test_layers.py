"""The shared layers: the same results as PyTorch's, by faster kernels."""

import copy

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from recon.core import (
    BuildContext,
    Conv3d,
    FeatureSpec,
    PipelineError,
    UpsamplingSequential,
    build_stage,
)
from recon.core.model import layers


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last_3d])
@pytest.mark.parametrize("out_channels, kernel, padding", [(3, 3, 1), (1, 3, 1), (1, 3, 0), (1, 1, 0), (2, 5, 2)])
def test_conv3d_agrees_with_pytorchs_with_its_gradients(batch, layout, out_channels, kernel, padding):
    # A batch of one takes oneDNN; one output channel of a 3x3x3 "same" convolution, its depth taps.
    conv = Conv3d(4, out_channels, kernel, padding=padding)
    x = torch.randn(batch, 4, 5, 6, 7).to(memory_format=layout).requires_grad_()
    got, expected = conv(x), F.conv3d(x, conv.weight, conv.bias, padding=padding)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    g = torch.randn_like(expected)
    params = [x, conv.weight, conv.bias]
    for a, b in zip(torch.autograd.grad((got * g).sum(), params), torch.autograd.grad((expected * g).sum(), params)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def _freed_memory_holding_nan() -> None:
    for n in (1 << 12, 1 << 14, 1 << 16, 1 << 18, 1 << 20):
        for dtype in (torch.bfloat16, torch.float32):
            torch.full((n,), float("nan"), dtype=dtype)  # freed at once, its NaN left for the next to take


@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last_3d])
def test_conv3d_trains_in_float32_where_the_cpus_bfloat16_backward_is_wrong(layout):
    # oneDNN's bfloat16 weight gradient reads unwritten memory for a stride-1 kernel deeper than a
    # 2-deep input (torch 2.14.1): with freed memory holding NaN, nn.Conv3d's gradient had NaN in
    # every try. Recon's Conv3d runs that case in float32: its gradient is float32's, finite.
    conv = Conv3d(16, 16, 3, padding=1).to(memory_format=layout)
    x = torch.randn(4, 16, 2, 4, 4).to(memory_format=layout)
    g = torch.randn(4, 16, 2, 4, 4)
    expected = torch.autograd.grad((F.conv3d(x, conv.weight, conv.bias, padding=1) * g).sum(), conv.weight)[0]
    for _ in range(5):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = conv(x)
        _freed_memory_holding_nan()
        got = torch.autograd.grad((out * g).sum(), conv.weight)[0]
        assert torch.isfinite(got).all(), "NaN in the weight gradient"
        torch.testing.assert_close(got, expected)


@pytest.mark.parametrize("depth, stride, grad", [
    (4, 1, True),  # deep enough for the kernel
    (1, 1, True),  # one deep: oneDNN's gradient is right
    (2, 2, True),  # strided: right
    (2, 1, False),  # no backward to go wrong
])
def test_conv3d_stays_in_bfloat16_where_its_backward_is_right(depth, stride, grad):
    conv = Conv3d(4, 4, 3, stride=stride, padding=1)
    with torch.set_grad_enabled(grad), torch.autocast("cpu", dtype=torch.bfloat16):
        assert conv(torch.randn(2, 4, depth, 4, 4)).dtype == torch.bfloat16


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last_3d])
@pytest.mark.parametrize("bias", [True, False])
def test_upsampled_conv3d_is_the_convolution_of_the_upsampled_input(batch, layout, bias):
    conv = Conv3d(5, 4, 3, padding=1, bias=bias)
    x = torch.randn(batch, 5, 3, 4, 6).to(memory_format=layout).requires_grad_()
    expected = conv(F.interpolate(x, scale_factor=2, mode="nearest"))
    got = layers.upsampled_conv3d(x, conv)
    assert got.shape == (batch, 4, 6, 8, 12)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert got.is_contiguous(memory_format=layout)
    g = torch.randn_like(expected)
    params = [x, conv.weight] + ([conv.bias] if bias else [])
    for a, b in zip(torch.autograd.grad((got * g).sum(), params), torch.autograd.grad((expected * g).sum(), params)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def _count_fusions(monkeypatch) -> list:
    calls = []
    real = layers.upsampled_conv3d
    monkeypatch.setattr(layers, "upsampled_conv3d", lambda x, conv: calls.append(conv) or real(x, conv))
    return calls


@pytest.mark.parametrize("modules, fused", [
    ([nn.Upsample(scale_factor=2, mode="nearest"), Conv3d(3, 2, 3, padding=1), nn.ReLU()], 1),
    ([nn.Upsample(scale_factor=(2, 2, 2)), nn.Conv3d(3, 2, 3, padding=1, bias=False), nn.BatchNorm3d(2),
      nn.Upsample(scale_factor=2), Conv3d(2, 1, 3, padding=1)], 2),
    ([nn.Upsample(scale_factor=2, mode="trilinear"), Conv3d(3, 2, 3, padding=1)], 0),
    ([nn.Upsample(scale_factor=4), Conv3d(3, 2, 3, padding=1)], 0),
    ([nn.Upsample(scale_factor=2), Conv3d(3, 2, 3, padding=2, dilation=2)], 0),
    ([nn.Upsample(scale_factor=2), Conv3d(3, 2, 1)], 0),
])
def test_upsampling_sequential_fuses_only_what_it_computes_exactly(monkeypatch, modules, fused):
    plain = nn.Sequential(*modules).eval()
    fast = UpsamplingSequential(*modules).eval()
    calls = _count_fusions(monkeypatch)
    x = torch.randn(2, 3, 4, 4, 4)
    torch.testing.assert_close(fast(x), plain(x), rtol=1e-5, atol=1e-5)
    assert len(calls) == fused
    assert list(fast.state_dict()) == list(plain.state_dict())  # checkpoints do not change


def test_the_papers_decoder_upsamples_by_phases(monkeypatch):
    ctx = BuildContext(views=("front",), image_size=32, resolution=32, input=FeatureSpec("vector", 16))
    decoder = build_stage("decoder", {"type": "conv3d", "params": {"hidden": 32, "channels": [8, 4, 2]}}, ctx).eval()
    calls = _count_fusions(monkeypatch)
    assert decoder(torch.randn(2, 16)).shape == (2, 32, 32, 32)
    assert len(calls) == 2  # both x2 upsamplings (8^3 -> 16^3 -> 32^3)


def test_the_papers_decoder_with_shuffle_reads_the_last_doubling_as_children(monkeypatch):
    ctx = BuildContext(views=("front",), image_size=32, resolution=32, input=FeatureSpec("vector", 16))
    params = {"hidden": 32, "channels": [8, 4, 2], "upsample": "shuffle"}
    decoder = build_stage("decoder", {"type": "conv3d", "params": params}, ctx).eval()
    calls = _count_fusions(monkeypatch)
    last = decoder.conv[-1]
    assert last.out_channels == 8
    # Only the first child (offset 0, 0, 0) on: the logits are 1 at even indices and 0 elsewhere.
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([1.0] + [0.0] * 7))
    logits = decoder(torch.randn(2, 16))
    assert logits.shape == (2, 32, 32, 32)
    assert (logits[:, ::2, ::2, ::2] == 1).all() and logits.sum() == 2 * 16**3
    assert len(calls) == 1  # one x2 upsampling (8^3 -> 16^3); the children make 32^3


def test_shuffle_needs_a_doubling():
    ctx = BuildContext(views=("front",), image_size=32, resolution=8, input=FeatureSpec("vector", 16))
    with pytest.raises(PipelineError, match="upsample 'shuffle' needs a resolution above base 8"):
        build_stage("decoder", {"type": "conv3d", "params": {"upsample": "shuffle"}}, ctx)


def test_fast_layout_trains_batch_norm_on_a_contiguous_copy_to_the_same_results():
    # fast_layout's convolutions give channels-last outputs; its batch norms normalise contiguous
    # copies (PyTorch's CPU backward is far slower on channels-last) and hand channels-last on.
    from recon.core.run.device import fast_layout

    torch.manual_seed(0)
    plain = nn.Sequential(nn.Conv3d(2, 4, 3, padding=1), nn.BatchNorm3d(4), nn.ReLU(), nn.Conv3d(4, 1, 1))
    laid_out = fast_layout(fast_layout(copy.deepcopy(plain), torch.device("cpu")), torch.device("cpu"))
    assert len(laid_out[1]._forward_pre_hooks) == len(laid_out[1]._forward_hooks) == 1  # laid out once
    seen = []
    laid_out[1].register_forward_hook(lambda m, args, out: seen.append((args[0], out)))
    x = torch.randn(3, 2, 5, 6, 7)
    for train in (True, False):
        plain.train(train), laid_out.train(train)
        got, expected = laid_out(x), plain(x)
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        normalised, out = seen.pop()
        assert normalised.is_contiguous() == train  # eval mode: no copy
        assert out.is_contiguous(memory_format=torch.channels_last_3d) and not out.is_contiguous()
        if train:
            g = torch.randn_like(expected)
            for a, b in zip(torch.autograd.grad((got * g).sum(), list(laid_out.parameters())),
                            torch.autograd.grad((expected * g).sum(), list(plain.parameters()))):
                torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(laid_out[1].running_var, plain[1].running_var)


@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last_3d])
def test_upsampled_is_interpolate_with_its_gradient_handed_back_in_the_inputs_layout(layout):
    from recon.core.model.functional import upsampled

    leaf = torch.randn(2, 3, 4, 5, 6).to(memory_format=layout).requires_grad_()
    x = leaf * 1  # not a leaf, so its hook sees the gradient as upsampling's backward hands it on
    skip = torch.randn(2, 2, 8, 10, 12).to(memory_format=layout)
    got = upsampled(x)
    expected = F.interpolate(leaf, scale_factor=2, mode="trilinear")
    torch.testing.assert_close(got, expected)
    reaching = []
    got.grad_fn.next_functions[0][0].register_prehook(lambda grads: reaching.append(grads[0]))
    g = torch.randn(2, 5, 8, 10, 12).to(memory_format=layout)
    (torch.cat([got, skip], dim=1) * g).sum().backward()
    assert reaching[0].is_contiguous(memory_format=layout)  # not the concatenation's channel slice
    torch.testing.assert_close(leaf.grad, torch.autograd.grad((torch.cat([expected, skip], 1) * g).sum(), leaf)[0])
