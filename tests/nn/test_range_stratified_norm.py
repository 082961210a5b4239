"""range_stratified_norm against nn.BatchNorm2d / nn.GroupNorm references, band by band."""

import pytest
import torch
import torch.nn.functional as F
from hypothesis import assume, given, settings, strategies as st
from torch import nn
from torch._prims_common import suggest_memory_format

from polarstream import ops
from polarstream.nn import RangeStratifiedBatchNorm2d, RangeStratifiedGroupNorm
from devices import DEVICES, requires_cuda

OPS = torch.ops.polarstream


def bands(x, s):
    return x.chunk(s, dim=3)


def band_view(x, s):
    """[B, C, H, W] -> [B, C * S, H, W / S], channel c * S + s holding band s of channel c."""
    b, c, h, w = x.shape
    return x.view(b, c, h, s, w // s).permute(0, 1, 3, 2, 4).reshape(b, c * s, h, w // s)


def random_module(module, s, c):
    with torch.no_grad():
        module.weight.copy_(torch.rand(s, c) + 0.5)
        module.bias.copy_(torch.randn(s, c))
    return module


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("momentum", [0.1, None])
def test_single_stratum_equals_batchnorm2d(seed, device, momentum):
    c = 6
    ours = random_module(RangeStratifiedBatchNorm2d(c, 1, momentum=momentum), 1, c).double().to(device)
    ref = nn.BatchNorm2d(c, momentum=momentum).double().to(device)
    with torch.no_grad():
        ref.weight.copy_(ours.weight[0])
        ref.bias.copy_(ours.bias[0])
    for step in range(3):
        x = (torch.randn(4, c, 5, 8, dtype=torch.float64, device=device) * 3 + step).requires_grad_()
        x_ref = x.detach().clone().requires_grad_()
        y, y_ref = ours(x), ref(x_ref)
        torch.testing.assert_close(y, y_ref)
        g = torch.randn_like(y)
        y.backward(g)
        y_ref.backward(g)
        torch.testing.assert_close(x.grad, x_ref.grad)
    torch.testing.assert_close(ours.weight.grad[0], ref.weight.grad)
    torch.testing.assert_close(ours.bias.grad[0], ref.bias.grad)
    torch.testing.assert_close(ours.running_mean[0], ref.running_mean)
    torch.testing.assert_close(ours.running_var[0], ref.running_var)
    assert int(ours.num_batches_tracked) == int(ref.num_batches_tracked) == 3
    ours.eval()
    ref.eval()
    x = torch.randn(2, c, 3, 8, dtype=torch.float64, device=device)
    torch.testing.assert_close(ours(x), ref(x))


@pytest.mark.parametrize("device", DEVICES)
def test_single_stratum_equals_groupnorm(seed, device):
    groups, c = 3, 6
    ours = random_module(RangeStratifiedGroupNorm(groups, c, 1), 1, c).double().to(device)
    ref = nn.GroupNorm(groups, c).double().to(device)
    with torch.no_grad():
        ref.weight.copy_(ours.weight[0])
        ref.bias.copy_(ours.bias[0])
    x = torch.randn(3, c, 4, 10, dtype=torch.float64, device=device).requires_grad_()
    x_ref = x.detach().clone().requires_grad_()
    y, y_ref = ours(x), ref(x_ref)
    torch.testing.assert_close(y, y_ref)
    g = torch.randn_like(y)
    y.backward(g)
    y_ref.backward(g)
    torch.testing.assert_close(x.grad, x_ref.grad)
    torch.testing.assert_close(ours.weight.grad[0], ref.weight.grad)
    torch.testing.assert_close(ours.bias.grad[0], ref.bias.grad)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("channels_last", [False, True])
def test_strata_equal_independent_batchnorms(seed, device, channels_last):
    s, c = 4, 5
    ours = random_module(RangeStratifiedBatchNorm2d(c, s), s, c).double().to(device)
    refs = [nn.BatchNorm2d(c).double().to(device) for _ in range(s)]
    for i, r in enumerate(refs):
        with torch.no_grad():
            r.weight.copy_(ours.weight[i])
            r.bias.copy_(ours.bias[i])
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    x = (torch.randn(3, c, 4, 4 * s, dtype=torch.float64, device=device)
         * torch.linspace(0.5, 4, 4 * s, dtype=torch.float64, device=device)).contiguous(memory_format=fmt)
    x.requires_grad_()
    y = ours(x)
    assert y.is_contiguous(memory_format=fmt)
    y_ref = torch.cat([r(band) for r, band in zip(refs, bands(x, s))], dim=3)
    torch.testing.assert_close(y, y_ref)
    g = torch.randn_like(y)
    (gx,) = torch.autograd.grad(y, x, g)
    (gx_ref,) = torch.autograd.grad(y_ref, x, g)
    torch.testing.assert_close(gx, gx_ref)
    for i, r in enumerate(refs):
        torch.testing.assert_close(ours.running_mean[i], r.running_mean)
        torch.testing.assert_close(ours.running_var[i], r.running_var)
    # Band-view identity: BatchNorm2d(C * S) on the band view.
    view_bn = nn.BatchNorm2d(c * s).double().to(device)
    with torch.no_grad():
        view_bn.weight.copy_(ours.weight.t().reshape(-1))
        view_bn.bias.copy_(ours.bias.t().reshape(-1))
    torch.testing.assert_close(band_view(y, s), view_bn(band_view(x, s)))


@pytest.mark.parametrize("device", DEVICES)
def test_group_mode_equals_split_groupnorm(seed, device):
    s, groups, c = 4, 2, 8
    ours = random_module(RangeStratifiedGroupNorm(groups, c, s, relu=True), s, c).double().to(device)
    refs = [nn.GroupNorm(groups, c).double().to(device) for _ in range(s)]
    for i, r in enumerate(refs):
        with torch.no_grad():
            r.weight.copy_(ours.weight[i])
            r.bias.copy_(ours.bias[i])
    x = torch.randn(2, c, 3, 4 * s, dtype=torch.float64, device=device, requires_grad=True)
    y = ours(x)
    y_ref = torch.relu(torch.cat([r(band) for r, band in zip(refs, bands(x, s))], dim=3))
    torch.testing.assert_close(y, y_ref)
    g = torch.randn_like(y)
    torch.testing.assert_close(torch.autograd.grad(y, x, g)[0], torch.autograd.grad(y_ref, x, g)[0])


@pytest.mark.parametrize("device", DEVICES)
def test_zero_variance_band_and_large_means(seed, device):
    s, c = 4, 3
    x = torch.randn(4, c, 6, 16, device=device) + 1e4
    x[..., 4:8] = 7.0  # band 1 constant
    x.requires_grad_()
    weight, bias = torch.rand(s, c, device=device) + 0.5, torch.randn(s, c, device=device)
    y = ops.range_stratified_norm(x, weight, bias, None, None, s, True)
    x64 = x.detach().double().requires_grad_()
    y_ref = torch.cat([F.batch_norm(band, None, None, weight[i].double(), bias[i].double(), True)
                       for i, band in enumerate(bands(x64, s))], dim=3)
    torch.testing.assert_close(y.double(), y_ref, rtol=1e-3, atol=2e-3)
    assert torch.equal(y[..., 4:8], bias[1].view(1, c, 1, 1).expand(4, c, 6, 4))
    g = torch.randn_like(y)
    (gx,) = torch.autograd.grad(y, x, g)
    (gx_ref,) = torch.autograd.grad(y_ref, x64, g.double())
    assert torch.isfinite(gx).all()
    torch.testing.assert_close(gx.double(), gx_ref, rtol=1e-3, atol=2e-3)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_types_match_float32(seed, device, dtype):
    s, c = 2, 4
    x = torch.randn(2, c, 4, 8, device=device).to(dtype)
    weight, bias = torch.rand(s, c, device=device), torch.randn(s, c, device=device)
    y = ops.range_stratified_norm(x, weight, bias, None, None, s, True, relu=True)
    y_ref = ops.range_stratified_norm(x.float(), weight, bias, None, None, s, True, relu=True)
    assert y.dtype == dtype
    torch.testing.assert_close(y.float(), y_ref, rtol=2e-2, atol=2e-2)


@pytest.mark.parametrize("device", DEVICES)
def test_nan_stays_in_its_band_and_empty_input(device):
    x = torch.randn(2, 3, 4, 8, device=device)
    x[0, 1, 2, 5] = float("nan")
    y = ops.range_stratified_norm(x, None, None, None, None, 2, True)
    assert torch.isnan(y[:, 1, :, 4:]).all() and torch.isfinite(y[:, :, :, :4]).all()
    assert torch.isfinite(y[:, [0, 2]]).all()
    rm, rv = torch.zeros(2, 3, device=device), torch.ones(2, 3, device=device)
    empty = ops.range_stratified_norm(x[:0], None, None, rm, rv, 2, True)
    assert empty.shape == (0, 3, 4, 8)
    assert torch.equal(rm, torch.zeros_like(rm)) and torch.equal(rv, torch.ones_like(rv))


def test_noncontiguous_input_and_no_affine(seed):
    big = torch.randn(3, 8, 5, 20, dtype=torch.float64)
    x = big[:, ::2, :, 2:18]
    y = ops.range_stratified_norm(x, None, None, None, None, 4, True)
    y_ref = torch.cat([F.batch_norm(b, None, None, training=True) for b in bands(x, 4)], dim=3)
    torch.testing.assert_close(y, y_ref)


def test_gradcheck(seed):
    s, c = 2, 4
    x = torch.randn(3, c, 3, 6, dtype=torch.float64, requires_grad=True)
    w = (torch.rand(s, c, dtype=torch.float64) + 0.5).requires_grad_()
    b = torch.randn(s, c, dtype=torch.float64, requires_grad=True)
    for mode, groups in (("batch", 1), ("group", 2)):
        for relu in (False, True):
            fn = lambda x_, w_, b_: ops.range_stratified_norm(x_, w_, b_, None, None, s, True,
                                                              mode=mode, num_groups=groups, relu=relu)
            assert torch.autograd.gradcheck(fn, (x, w, b))
    mean = torch.randn(1, s, c, dtype=torch.float64, requires_grad=True)
    invstd = (torch.rand(1, s, c, dtype=torch.float64) + 0.5).requires_grad_()
    apply = lambda *a: OPS.range_stratified_norm_apply(*a, s, True)
    assert torch.autograd.gradcheck(apply, (x, mean, invstd, w, b))


def test_opcheck(seed):
    s, c = 2, 4
    x = torch.randn(2, c, 3, 6, requires_grad=True)
    w, b = torch.rand(s, c, requires_grad=True), torch.randn(s, c, requires_grad=True)
    torch.library.opcheck(OPS.range_stratified_norm_train, (x, w, b, s, c, False, 1e-5, True))
    torch.library.opcheck(OPS.range_stratified_norm_train, (x, None, b, s, 2, True, 1e-5, False))
    mean, invstd = torch.randn(1, s, c), torch.rand(1, s, c) + 0.5
    torch.library.opcheck(OPS.range_stratified_norm_apply, (x, mean, invstd, w, b, s, False))
    xc = x.detach().contiguous(memory_format=torch.channels_last)
    g = torch.randn_like(xc)
    torch.library.opcheck(OPS.range_stratified_norm_backward_reduce, (g, xc, mean, None, s))
    k = torch.randn(1, s, c)
    torch.library.opcheck(OPS.range_stratified_norm_backward_apply, (g, xc, mean, xc, k, k, k, s))


def test_compile_fullgraph_train_and_eval(seed):
    norm = RangeStratifiedBatchNorm2d(4, 2, relu=True)
    eager = RangeStratifiedBatchNorm2d(4, 2, relu=True)
    compiled = torch.compile(norm, fullgraph=True)
    x = torch.randn(2, 4, 3, 8)
    torch.testing.assert_close(compiled(x), eager(x))
    torch.testing.assert_close(norm.running_var, eager.running_var)
    norm.eval()
    eager.eval()
    torch.testing.assert_close(compiled(x), eager(x))


def test_bad_input_names_the_argument():
    x = torch.randn(2, 4, 3, 8)
    with pytest.raises(RuntimeError, match="num_strata must be positive and divide"):
        ops.range_stratified_norm(x, None, None, None, None, 3, True)
    with pytest.raises(RuntimeError, match="weight must be"):
        ops.range_stratified_norm(x, torch.ones(4, 2), None, None, None, 2, True)
    with pytest.raises(ValueError, match="running_mean must be"):
        ops.range_stratified_norm(x, None, None, torch.zeros(4), torch.ones(4), 2, True)
    with pytest.raises(ValueError, match="only used with mode='batch'"):
        ops.range_stratified_norm(x, None, None, torch.zeros(2, 4), torch.ones(2, 4), 2, True,
                                  mode="group")
    with pytest.raises(RuntimeError, match="num_groups must be positive and divide"):
        ops.range_stratified_norm(x, None, None, None, None, 2, True, mode="group", num_groups=3)
    with pytest.raises(ValueError, match="mode must be"):
        ops.range_stratified_norm(x, None, None, None, None, 2, True, mode="layer")
    with pytest.raises(ValueError, match="more than 1 value"):
        RangeStratifiedBatchNorm2d(4, 8)(torch.randn(1, 4, 1, 8))


@requires_cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16, torch.float64])
@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("mode", ["batch", "group"])
@pytest.mark.parametrize("relu", [False, True])
@pytest.mark.parametrize("shape", [(8, 64, 16, 128), (2, 6, 5, 12), (3, 40, 2, 24)])
def test_cuda_matches_cpu(seed, dtype, channels_last, mode, shape, relu):
    """Outputs, gradients and running stats agree. With ReLU only the outputs are compared: values
    within rounding of 0 may fall on either side of the kink, which flips their gradient."""
    s, c = 4, shape[1]
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    # A realistic offset (lidar features sit far from zero): both backends reduce in float64 and
    # round the band statistics alike, so even the weight gradient (a band's sum of dy times the
    # mean's rounding) agrees.
    x = (torch.randn(shape) * 2 + 1e3).to(dtype).contiguous(memory_format=fmt)
    w, b = torch.rand(s, c) + 0.5, torch.randn(s, c)
    groups = 2 if mode == "group" else 1
    results = []
    for device in ("cpu", "cuda"):
        xd = x.to(device).requires_grad_()
        wd, bd = w.to(device).requires_grad_(), b.to(device).requires_grad_()
        rm, rv = (None, None) if mode == "group" else (torch.zeros(s, c, device=device), torch.ones(s, c, device=device))
        y = ops.range_stratified_norm(xd, wd, bd, rm, rv, s, True, mode=mode, num_groups=groups, relu=relu)
        g = torch.ones_like(y) * torch.linspace(-1, 1, shape[3], device=device, dtype=y.dtype)
        grads = () if relu else torch.autograd.grad(y, (xd, wd, bd), g)
        # compared in float64: a float64 result rounded to float32 can differ by an ulp there
        results.append([t.cpu().double() for t in (y, *grads)]
                       + ([] if rm is None else [rm.cpu().double(), rv.cpu().double()]))
        assert y.is_contiguous(memory_format=fmt)
    tol = {torch.float32: 1e-3, torch.float64: 1e-7}.get(dtype, 5e-2)
    for a, b_ in zip(*results):
        torch.testing.assert_close(b_, a, rtol=tol, atol=tol)


# Property tests against a float64 reference written with plain tensor ops.

EPS = {torch.float32: torch.finfo(torch.float32).eps, torch.float64: torch.finfo(torch.float64).eps}


def stratified_reference(x, weight, bias, s, mode, groups, eps, relu, mean=None, var=None):
    """(output, per-element |mean| / std of its statistics, batch mean [S, C], biased var [S, C])
    in float64; `mean`, `var` [S, C] replace the batch statistics (evaluation)."""
    b, c, h, w = x.shape
    xb = x.double().reshape(b, c, h, s, w // s)
    if mean is not None:
        mu = mean.double().cpu().t().reshape(1, c, 1, s, 1)
        sigma2 = var.double().cpu().t().reshape(1, c, 1, s, 1)
    elif mode == "batch":
        mu = xb.mean(dim=(0, 2, 4), keepdim=True)
        sigma2 = ((xb - mu) ** 2).mean(dim=(0, 2, 4), keepdim=True)
    else:
        xg = xb.reshape(b, groups, c // groups, h, s, w // s)
        mu = xg.mean(dim=(2, 3, 5), keepdim=True)
        sigma2 = ((xg - mu) ** 2).mean(dim=(2, 3, 5), keepdim=True)
        mu, sigma2 = (t.expand_as(xg).reshape(xb.shape) for t in (mu, sigma2))
    std = torch.sqrt(sigma2 + eps)
    y = (xb - mu) / std
    if weight is not None:
        y = y * weight.double().cpu().t().reshape(1, c, 1, s, 1)
    if bias is not None:
        y = y + bias.double().cpu().t().reshape(1, c, 1, s, 1)
    if relu:
        y = torch.relu(y)
    ratio = (mu.abs() / std).expand_as(xb).reshape(b, c, h, w)
    batch_stats = (mu, sigma2) if mode == "batch" and mean is None else (None, None)
    flat = [None if t is None else t.reshape(c, s).t() for t in batch_stats]
    return y.reshape(b, c, h, w), ratio, *flat


def layout_of(t, layout):
    if layout == "channels_last":
        return t.contiguous(memory_format=torch.channels_last)
    if layout == "strided":
        big = t.new_zeros(t.shape[0], 2 * t.shape[1], *t.shape[2:])
        big[:, ::2] = t
        return big[:, ::2]
    return t.contiguous()


OFFSETS = [0.0, 1.0, -7.5, 1e3, -1e4]
NOISE = [1.0, 0.1, 1e-2, 1e-3]


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=80, deadline=None, database=None)
@given(size=st.tuples(st.integers(1, 3), st.integers(1, 6), st.integers(1, 4), st.integers(1, 4),
                      st.integers(1, 4)),
       mode=st.sampled_from(["batch", "group"]), dtype=st.sampled_from([torch.float32, torch.float64]),
       offset=st.sampled_from(OFFSETS), noise=st.sampled_from(NOISE), constant_band=st.booleans(),
       affine=st.booleans(), relu=st.booleans(), training=st.booleans(), running=st.booleans(),
       momentum=st.floats(0.0, 1.0), eps=st.sampled_from([1e-5, 1e-3, 0.1]),
       layout=st.sampled_from(["contiguous", "channels_last", "strided"]), data=st.data())
def test_random_strata_match_reference(device, size, mode, dtype, offset, noise, constant_band,
                                       affine, relu, training, running, momentum, eps, layout, data):
    """Outputs (and running statistics, and float64 gradients) of random bands, groups,
    offsets and constant bands equal the float64 reference within the rounding of the stats."""
    b, c, h, s, band = size
    w = s * band
    groups = data.draw(st.sampled_from([g for g in range(1, c + 1) if c % g == 0])) if mode == "group" else 1
    running = running and mode == "batch"
    if dtype == torch.float32:
        assume(abs(offset) / noise <= 1e4)  # beyond, float32 statistics round x - mean to noise
    gen = torch.Generator().manual_seed(data.draw(st.integers(0, 2**32 - 1)))
    x = offset + noise * torch.randn(b, c, h, w, generator=gen, dtype=torch.float64)
    const = data.draw(st.integers(0, s - 1)) if constant_band else None
    if const is not None:
        x[..., const * band:(const + 1) * band] = offset + noise * 0.37
    x = layout_of(x.to(dtype).to(device), layout)
    weight = (torch.rand(s, c, generator=gen) + 0.5).to(dtype).to(device) if affine else None
    bias = torch.randn(s, c, generator=gen).to(dtype).to(device) if affine else None
    rm = (torch.randn(s, c, generator=gen) + offset).to(dtype).to(device) if running else None
    rv = (torch.rand(s, c, generator=gen) * 3 + noise ** 2).to(dtype).to(device) if running else None
    rm0, rv0 = (None, None) if rm is None else (rm.clone(), rv.clone())
    count = b * h * band
    if training and running and count == 1:
        with pytest.raises(ValueError, match="more than 1 value"):
            ops.range_stratified_norm(x, weight, bias, rm, rv, s, training, momentum, eps, mode,
                                      groups, relu)
        return
    x_in = x.detach().requires_grad_(dtype == torch.float64)
    y = ops.range_stratified_norm(x_in, weight, bias, rm, rv, s, training, momentum, eps, mode,
                                  groups, relu)
    assert y.shape == x.shape and y.dtype == dtype
    assert y.is_contiguous(memory_format=suggest_memory_format(x))
    use_running = running and not training
    stats = (rm0, rv0) if use_running else (None, None)
    want, ratio, mean, var = stratified_reference(x.cpu(), weight, bias, s, mode, groups, eps, relu,
                                                  *stats)
    # float32 stores the statistics in float32: x - mean loses eps * |mean| against the std (CUDA
    # also accumulates them in float32).
    scale = 1.0 if weight is None else weight.abs().max().item()
    shift = 0.0 if bias is None else bias.abs().max().item()
    ulps = 256 if device == "cuda" and dtype == torch.float32 else 64
    tol = ulps * EPS[dtype] * ((1 + ratio) * scale + shift)
    err = (y.detach().cpu().double() - want).abs()
    assert bool((err <= tol).all()), f"max error {err.max().item():.3g}, tolerance {tol.min().item():.3g}"
    if const is not None and not use_running:
        # A constant band normalizes to exactly 0: the output is the bias (through the ReLU).
        got = y.detach().cpu()[..., const * band:(const + 1) * band]
        expected = torch.zeros(s, c, dtype=dtype) if bias is None else bias.cpu()
        expected = expected[const].view(1, c, 1, 1).expand_as(got)
        assert torch.equal(got, torch.relu(expected) if relu else expected)
    if running:
        if training:
            unbiased = var * count / (count - 1)
            want_rm = (1 - momentum) * rm0.cpu().double() + momentum * mean
            want_rv = (1 - momentum) * rv0.cpu().double() + momentum * unbiased
            torch.testing.assert_close(rm.cpu().double(), want_rm, rtol=64 * EPS[dtype], atol=64 * EPS[dtype] * (1 + abs(offset)))
            torch.testing.assert_close(rv.cpu().double(), want_rv, rtol=1e-4 if dtype == torch.float32 else 1e-9,
                                       atol=64 * EPS[dtype] * (1 + abs(offset)) ** 2)
        else:
            assert torch.equal(rm, rm0) and torch.equal(rv, rv0)
    pre_relu = stratified_reference(x.cpu(), weight, bias, s, mode, groups, eps, False, *stats)[0]
    # At the ReLU's kink (a constant band without bias, say) rounding picks the side, and with it
    # the gradient of the whole band: compared only away from it.
    if dtype == torch.float64 and not (relu and bool((pre_relu.abs() < 1e-9 * (1 + ratio)).any())):
        g = torch.randn(y.shape, generator=gen, dtype=torch.float64).to(device)
        (gx,) = torch.autograd.grad(y, x_in, g)
        x_ref = x.detach().cpu().requires_grad_()
        y_ref = stratified_reference(x_ref, weight, bias, s, mode, groups, eps, relu, *stats)[0]
        (gx_ref,) = torch.autograd.grad(y_ref, x_ref, g.cpu())
        gtol = 1e-7 * (1 + ratio.max().item()) * (1 + gx_ref.abs().max().item())
        torch.testing.assert_close(gx.cpu(), gx_ref, rtol=0, atol=gtol)
