"""RangeStratifiedConv2d against per-band plain convs, and fold_into_conv exactness."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from polarstream.nn import (BandAffineConv2d, BandConv2d, RangeStratifiedBatchNorm2d,
                            RangeStratifiedConv2d, band_conv, dense_band_conv, fold_into_conv)
from devices import DEVICES


def reference(conv, x):
    """Band s of the output = a plain conv of the whole map with kernel s, cut to band s."""
    s, k = conv.num_strata, conv.kernel_size
    band = x.shape[3] // s
    outs = [F.conv2d(x, conv.weight[i], None if conv.bias is None else conv.bias[i], padding=k // 2)
            [..., i * band:(i + 1) * band] for i in range(s)]
    return torch.cat(outs, dim=3)


LAYOUTS = [torch.contiguous_format, torch.channels_last]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("memory_format", LAYOUTS)
@pytest.mark.parametrize("kernel_size,strata,bias", [(3, 4, True), (3, 1, False), (1, 2, True),
                                                      (5, 3, True)])
def test_matches_per_band_convs_in_the_input_layout(seed, device, memory_format, kernel_size,
                                                    strata, bias):
    conv = RangeStratifiedConv2d(3, 5, kernel_size, strata, bias=bias).double().to(device)
    x = torch.randn(2, 3, 6, 4 * strata, dtype=torch.float64, device=device)
    x = x.contiguous(memory_format=memory_format)
    y = conv(x)
    torch.testing.assert_close(y, reference(conv, x))
    assert y.is_contiguous(memory_format=memory_format)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("memory_format", LAYOUTS)
def test_band_conv_is_the_stratified_conv_with_its_weight_stored_grouped(seed, device,
                                                                         memory_format):
    conv = RangeStratifiedConv2d(4, 3, 3, 4).double().to(device)
    band = BandConv2d(conv).to(memory_format=memory_format)
    assert tuple(band.weight.shape) == (12, 4, 3, 3) and tuple(band.bias.shape) == (12,)
    x = torch.randn(2, 4, 5, 16, dtype=torch.float64, device=device)
    x = x.contiguous(memory_format=memory_format)
    with torch.no_grad():
        y = band(x)
        torch.testing.assert_close(y, conv(x), rtol=1e-12, atol=1e-12)
    assert y.is_contiguous(memory_format=memory_format)
    with pytest.raises(ValueError, match=r"W divisible by num_strata=4"):
        band(x[..., :15])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("memory_format", LAYOUTS)
@pytest.mark.parametrize("kernel_size,strata,bias", [(3, 8, True), (3, 1, False), (1, 2, True),
                                                      (5, 3, True)])
def test_dense_band_conv_is_the_grouped_band_conv(seed, device, memory_format, kernel_size,
                                                  strata, bias):
    """The GPU's form (one dense conv, then each band's columns of its own kernel) gives the
    grouped conv's result in the input's layout, on every device."""
    conv = RangeStratifiedConv2d(4, 3, kernel_size, strata, bias=bias).double().to(device)
    band = BandConv2d(conv).to(memory_format=memory_format)
    x = torch.randn(2, 4, 5, 4 * strata, dtype=torch.float64, device=device)
    x = x.contiguous(memory_format=memory_format)
    with torch.no_grad():
        dense = dense_band_conv(x, band.weight, band.bias, strata)
        torch.testing.assert_close(dense, band_conv(x, band.weight, band.bias, strata),
                                   rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(dense, reference(conv, x), rtol=1e-12, atol=1e-12)
    assert dense.is_contiguous(memory_format=memory_format)
    with pytest.raises(ValueError, match=r"x must be \[B, 4, H, W\]"):
        dense_band_conv(x[:, :3], band.weight, band.bias, strata)


@pytest.mark.parametrize("memory_format", LAYOUTS)
def test_gradcheck_and_compile(seed, memory_format):
    conv = RangeStratifiedConv2d(2, 3, 3, 2).double()
    x = torch.randn(1, 2, 4, 6, dtype=torch.float64).contiguous(memory_format=memory_format)
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(conv, (x,))
    compiled = torch.compile(conv, fullgraph=True)
    torch.testing.assert_close(compiled(x), reference(conv, x))


def trained_norm(c, s, relu, device):
    norm = RangeStratifiedBatchNorm2d(c, s, relu=relu).double().to(device)
    with torch.no_grad():
        norm.weight.copy_(torch.rand(s, c) + 0.5)
        norm.bias.copy_(torch.randn(s, c))
        norm.running_mean.copy_(torch.randn(s, c))
        norm.running_var.copy_(torch.rand(s, c) + 0.1)
    return norm.eval()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("relu", [False, True])
def test_fold_plain_and_stratified_conv_is_exact(seed, device, relu):
    s, c = 4, 6
    norm = trained_norm(c, s, relu, device)
    x = torch.randn(2, 3, 5, 16, dtype=torch.float64, device=device)
    convs = (nn.Conv2d(3, c, 3, padding=1).double().to(device),
             nn.Conv2d(3, c, 1, bias=False).double().to(device),
             nn.Conv2d(3, c, (3, 5), stride=(1, 2), padding=(1, 2)).double().to(device),
             RangeStratifiedConv2d(3, c, 3, s).double().to(device))
    for conv in convs:
        before = [t.clone() for t in conv.parameters()]
        folded = fold_into_conv(conv, norm)
        expected = BandAffineConv2d if isinstance(conv, nn.Conv2d) else (nn.Sequential if relu else RangeStratifiedConv2d)
        assert isinstance(folded, expected)
        with torch.no_grad():
            torch.testing.assert_close(folded(x), norm(conv(x)), rtol=1e-12, atol=1e-12)
            channels_last = x.contiguous(memory_format=torch.channels_last)
            torch.testing.assert_close(folded(channels_last), norm(conv(x)), rtol=1e-12, atol=1e-12)
        for a, b in zip(before, conv.parameters()):
            assert torch.equal(a, b)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_folded_shared_conv_in_low_precision(seed, device, dtype):
    s, c = 4, 8
    norm = trained_norm(c, s, True, device)
    conv = nn.Conv2d(5, c, 3, padding=1).to(device)
    x = torch.randn(2, 5, 6, 32, device=device)
    with torch.no_grad():
        expected = norm(conv(x))
        folded = fold_into_conv(conv, norm).to(dtype)
        got = folded(x.to(dtype))
    assert got.dtype == dtype
    tol = 1e-5 if dtype == torch.float32 else 5e-2
    torch.testing.assert_close(got.float(), expected, rtol=tol, atol=tol)
    # the per-band buffers are kept in the statistics' dtype, rounded through the conv's dtype
    reference = fold_into_conv(conv, norm)
    for name in ("scale", "shift", "zero_mean", "unit_invstd"):
        buffer = getattr(folded, name)
        assert buffer.dtype == torch.float32 and buffer.device == got.device
        assert torch.equal(buffer, getattr(reference, name).to(dtype).float())


def test_fold_rejects_unsupported():
    norm = trained_norm(4, 2, False, "cpu")
    with pytest.raises(TypeError, match="nn.Conv2d or RangeStratifiedConv2d"):
        fold_into_conv(nn.Linear(3, 4), norm)
    with pytest.raises(RuntimeError, match="divisible|divide"):
        fold_into_conv(nn.Conv2d(3, 4, 3, padding=0), norm)(torch.randn(1, 3, 4, 9))
    with pytest.raises(ValueError, match="output channels"):
        fold_into_conv(nn.Conv2d(3, 5, 3, padding=1), norm)
    with pytest.raises(ValueError, match="strata"):
        fold_into_conv(RangeStratifiedConv2d(3, 4, 3, 4), norm)
    with pytest.raises(ValueError, match="running statistics"):
        fold_into_conv(nn.Conv2d(3, 4, 3, padding=1), RangeStratifiedBatchNorm2d(4, 2, track_running_stats=False))
    with pytest.raises(ValueError, match="divisible"):
        RangeStratifiedConv2d(3, 4, 3, 4)(torch.randn(1, 3, 4, 10))
