"""context_pad against slicing + torch.cat + F.pad; gradients, layouts, dtypes, compile, bad input."""

import math

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings, strategies as st
from torch._prims_common import suggest_memory_format

from polarstream import ops
from devices import DEVICES, requires_cuda

DTYPES = [torch.float32, torch.float64, torch.float16, torch.bfloat16]


def reference(x, trailing, leading, p, q):
    """Independent reference: zero rows for missing sources, cat along H, zero-pad W."""
    b, c, _, w = x.shape
    zeros = x.new_zeros(b, c, p, w)
    rows = [zeros if trailing is None else trailing, x, zeros if leading is None else leading]
    return F.pad(torch.cat(rows, dim=2), (q, q))


def make(shape, p, dtype, device, channels_last=False):
    b, c, h, w = shape
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    x = torch.randn(b, c, h, w, device=device).to(dtype).contiguous(memory_format=fmt)
    t = torch.randn(b, c, p, w, device=device).to(dtype).contiguous(memory_format=fmt)
    l = torch.randn(b, c, p, w, device=device).to(dtype).contiguous(memory_format=fmt)
    return x, t, l


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("sources", ["both", "trailing", "leading", "none"])
def test_matches_reference(seed, device, dtype, channels_last, sources):
    x, t, l = make((2, 8, 5, 7), 1, dtype, device, channels_last)
    t = t if sources in ("both", "trailing") else None
    l = l if sources in ("both", "leading") else None
    out = ops.context_pad(x, t, l, 1, 1)
    torch.testing.assert_close(out, reference(x, t, l, 1, 1), rtol=0, atol=0)
    assert out.is_contiguous(memory_format=torch.channels_last if channels_last
                             else torch.contiguous_format)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("pads", [(0, 0), (2, 0), (0, 3), (3, 2)])
def test_other_pad_sizes(seed, device, pads):
    p, q = pads
    x, t, l = make((1, 3, 4, 6), p, torch.float32, device)
    torch.testing.assert_close(ops.context_pad(x, t, l, p, q), reference(x, t, l, p, q),
                               rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_self_padding_is_circular(seed, device):
    # One sector holding the whole sweep: trailing = its last rows, leading = its first rows.
    x = torch.randn(2, 4, 9, 6, device=device)
    out = ops.context_pad(x, x[:, :, -2:], x[:, :, :2], 2, 1)
    circular = F.pad(F.pad(x, (0, 0, 2, 2), mode="circular"), (1, 1))
    torch.testing.assert_close(out, circular, rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_non_contiguous_and_mixed_layout_sources(seed, device):
    big = torch.randn(2, 6, 10, 14, device=device)
    x = big[:, ::2, 1:6, ::2]                                   # strided view
    t = torch.randn(2, 3, 1, 7, device=device).contiguous(memory_format=torch.channels_last)
    l = torch.randn(2, 7, 1, 3, device=device).permute(0, 3, 2, 1)  # transposed strides
    torch.testing.assert_close(ops.context_pad(x, t, l), reference(x, t, l, 1, 1), rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_empty_and_nonfinite(device):
    for shape in [(0, 3, 4, 5), (2, 0, 4, 5), (2, 3, 0, 5), (2, 3, 4, 0)]:
        x = torch.randn(shape, device=device)
        assert torch.equal(ops.context_pad(x), reference(x, None, None, 1, 1))
    x = torch.tensor([float("nan"), float("inf"), -float("inf"), 1.0], device=device).view(1, 1, 2, 2)
    t = torch.full((1, 1, 1, 2), float("nan"), device=device)
    torch.testing.assert_close(ops.context_pad(x, t), reference(x, t, None, 1, 1), equal_nan=True,
                               rtol=0, atol=0)


def test_gradients_reach_every_source(seed):
    x, t, l = make((2, 3, 4, 5), 2, torch.float64, "cpu")
    for source in (x, t, l):
        source.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b, c: ops.context_pad(a, b, c, 2, 1), (x, t, l))
    assert torch.autograd.gradcheck(lambda a, b: ops.context_pad(a, None, b, 2, 0), (x, l))


def test_opcheck(seed):
    x, t, l = make((2, 3, 4, 5), 1, torch.float32, "cpu")
    for args in [(x, t, l, 1, 1), (x, None, l, 1, 2), (x, t, None, 1, 0)]:
        torch.library.opcheck(torch.ops.polarstream.context_pad, args)
    xc, tc, lc = make((2, 3, 4, 5), 1, torch.float32, "cpu", channels_last=True)
    torch.library.opcheck(torch.ops.polarstream.context_pad, (xc.requires_grad_(), tc, lc, 1, 1))
    for padded, args in ((torch.randn(2, 3, 6, 7), (t, l, 1, 1)),
                         (torch.randn(2, 3, 6, 9).contiguous(memory_format=torch.channels_last),
                          (None, lc, 1, 2)),
                         (torch.randn(2, 3, 4, 5), (None, None, 0, 0))):
        torch.library.opcheck(torch.ops.polarstream.fill_context_halo_, (padded, *args))


def test_compile_fullgraph(seed):
    x, t, l = make((1, 4, 6, 8), 1, torch.float32, "cpu")
    compiled = torch.compile(lambda a, b, c: ops.context_pad(a, b, c) * 2, fullgraph=True)
    torch.testing.assert_close(compiled(x, t, l), reference(x, t, l, 1, 1) * 2)


def test_bad_input_names_the_argument():
    x = torch.randn(1, 2, 3, 4)
    with pytest.raises(RuntimeError, match="trailing must be"):
        ops.context_pad(x, torch.randn(1, 2, 2, 4))
    with pytest.raises(RuntimeError, match="leading must be"):
        ops.context_pad(x, None, torch.randn(1, 3, 1, 4))
    with pytest.raises(RuntimeError, match="leading must be"):
        ops.context_pad(x, None, torch.randn(1, 2, 1, 4, dtype=torch.float64))
    with pytest.raises(RuntimeError, match="x must have 4"):
        ops.context_pad(torch.randn(2, 3, 4))
    with pytest.raises(RuntimeError, match="x must be a floating"):
        ops.context_pad(torch.ones(1, 2, 3, 4, dtype=torch.long))
    with pytest.raises(RuntimeError, match="pad_rows must be non-negative"):
        ops.context_pad(x, pad_rows=-1)


@requires_cuda
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("shape", [(2, 64, 16, 128), (1, 3, 5, 7), (1, 6, 2, 33)])
def test_cuda_matches_cpu(seed, dtype, channels_last, shape):
    x, t, l = make(shape, 1, dtype, "cpu", channels_last)
    cpu = ops.context_pad(x, t, l)
    gpu = ops.context_pad(x.cuda(), t.cuda(), l.cuda())
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=0, atol=0)
    assert gpu.stride() == cpu.stride()


@requires_cuda
def test_cuda_gradients_and_misaligned_sources(seed):
    x, t, l = make((2, 8, 4, 12), 1, torch.float64, "cuda")
    for source in (x, t, l):
        source.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b, c: ops.context_pad(a, b, c), (x, t, l))
    flat = torch.randn(1 + 2 * 8 * 12, device="cuda", dtype=torch.float64)[1:].view(2, 8, 1, 12)  # offset storage
    torch.testing.assert_close(ops.context_pad(x.detach(), flat), reference(x.detach(), flat, None, 1, 1))


# Property tests: random shapes, dtypes, pad widths, sources and layouts against `reference`.

BITS = {torch.float64: torch.int64, torch.float32: torch.int32, torch.float16: torch.int16,
        torch.bfloat16: torch.int16}
LAYOUTS = ["contiguous", "channels_last", "strided", "hw_transposed", "offset"]


def arrange(t, layout):
    """t with the same values in the given memory layout (views where the layout needs one)."""
    if layout == "channels_last":
        return t.contiguous(memory_format=torch.channels_last)
    if layout == "strided":  # every other element of the last dimension
        big = t.new_zeros(*t.shape[:3], 2 * t.shape[3])
        big[..., ::2] = t
        return big[..., ::2]
    if layout == "hw_transposed":
        return t.transpose(2, 3).contiguous().transpose(2, 3)
    if layout == "offset":  # storage that starts one element into its allocation
        flat = t.new_zeros(t.numel() + 1)
        flat[1:] = t.reshape(-1)
        return flat[1:].view(t.shape)
    if layout == "channels_last_offset":  # channels_last, one element into its allocation
        view = t.new_zeros(t.numel() + 1).as_strided(
            t.shape, t.contiguous(memory_format=torch.channels_last).stride(), 1)
        view.copy_(t)
        return view
    return t.contiguous()


def random_values(shape, dtype, generator, special_fraction):
    """Normal values with a fraction of NaN, +-inf, -0.0, the dtype's max and a subnormal."""
    finfo = torch.finfo(dtype)
    specials = torch.tensor([math.nan, math.inf, -math.inf, -0.0, finfo.max, finfo.smallest_normal / 4],
                            dtype=dtype)
    t = torch.randn(shape, generator=generator).to(dtype)
    mask = torch.rand(shape, generator=generator) < special_fraction
    pick = torch.randint(0, len(specials), shape, generator=generator)
    return torch.where(mask, specials[pick], t)


def assert_same_bits(a, b):
    assert a.shape == b.shape and a.dtype == b.dtype
    assert torch.equal(a.contiguous().view(BITS[a.dtype]), b.contiguous().view(BITS[b.dtype]))


def assert_same_bits_but_nan_payloads(a, b):
    """Bit for bit, except that a NaN may come out with another payload (a GPU's max returns its
    canonical NaN): NaN where the other is NaN."""
    nan = torch.isnan(b)
    assert torch.equal(torch.isnan(a), nan)
    assert_same_bits(a.masked_fill(nan, 0), b.masked_fill(nan, 0))


# Random padding problems: shapes (with empty ones), pads, dtypes, which sources exist, the
# layouts of the three tensors, a share of special values and the seed of the values.
PADDING_CASES = dict(
    shape=st.tuples(st.integers(0, 3), st.integers(0, 5), st.integers(0, 5), st.integers(0, 6)),
    pads=st.tuples(st.integers(0, 3), st.integers(0, 3)), dtype=st.sampled_from(list(BITS)),
    sources=st.tuples(st.booleans(), st.booleans()),
    layouts=st.tuples(*[st.sampled_from(LAYOUTS)] * 3), special_fraction=st.sampled_from([0, 0.3]),
    seed=st.integers(0, 2**32 - 1))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=100, deadline=None, database=None)
@given(**PADDING_CASES)
def test_any_shape_layout_and_values_match_reference_bit_for_bit(device, shape, pads, dtype,
                                                                   sources, layouts, special_fraction,
                                                                   seed):
    """Every output element is a bit-exact copy of one source element or +0."""
    p, q = pads
    b, c, h, w = shape
    gen = torch.Generator().manual_seed(seed)
    tensors = [random_values(s, dtype, gen, special_fraction).to(device)
               for s in ((b, c, h, w), (b, c, p, w), (b, c, p, w))]
    x, t, l = (arrange(v, layout) for v, layout in zip(tensors, layouts))
    t, l = (v if present else None for v, present in zip((t, l), sources))
    x = x.detach().requires_grad_()
    for v in (t, l):
        if v is not None:
            v.requires_grad_()
    out = ops.context_pad(x, t, l, p, q)
    assert_same_bits(out, reference(x.detach(), None if t is None else t.detach(),
                                    None if l is None else l.detach(), p, q))
    assert out.is_contiguous(memory_format=suggest_memory_format(x))
    grad = random_values(out.shape, dtype, gen, 0).to(device)
    out.backward(grad)
    inner = grad[:, :, :, q:q + w]
    assert_same_bits(x.grad, inner[:, :, p:p + h])
    for v, rows in ((t, slice(0, p)), (l, slice(p + h, p + h + p))):
        if v is not None:
            assert_same_bits(v.grad, inner[:, :, rows])


INT64_MAX = 2**63 - 1
DEFECTS = ["batch", "channels", "rows", "width", "dims", "dtype", "pad_rows", "pad_cols",
           "huge_pad_rows", "huge_pad_cols", "x_dims", "x_integer"]


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=80, deadline=None, database=None)
@given(defect=st.sampled_from(DEFECTS), which=st.sampled_from(["trailing", "leading"]),
       shape=st.tuples(st.integers(1, 3), st.integers(1, 4), st.integers(0, 4), st.integers(0, 5)),
       pads=st.tuples(st.integers(0, 2), st.integers(0, 2)), data=st.data())
def test_hostile_arguments_raise_a_clear_error(device, defect, which, shape, pads, data):
    """A malformed argument raises a RuntimeError naming it, never a crash or a wrong result."""
    p, q = pads
    b, c, h, w = shape
    x = torch.zeros(b, c, h, w, device=device)
    src_shape = [b, c, p, w]
    src_dtype = torch.float32
    if defect in ("batch", "channels", "rows", "width"):
        k = ["batch", "channels", "rows", "width"].index(defect)
        src_shape[k] = data.draw(st.integers(0, 5).filter(lambda v: v != src_shape[k]))
        pattern = rf"{which} must be \[B, C, pad_rows, W\]"
    elif defect == "dims":
        src_shape = data.draw(st.sampled_from([src_shape[1:], src_shape + [1]]))
        pattern = f"{which} must have 4 dimensions"
    elif defect == "dtype":
        src_dtype = data.draw(st.sampled_from([torch.float64, torch.float16, torch.int64]))
        pattern = f"{which} must be Float"
    elif defect in ("pad_rows", "pad_cols"):
        value = data.draw(st.one_of(st.integers(-3, -1), st.just(-2**63)))
        p, q = (value, q) if defect == "pad_rows" else (p, value)
        pattern = f"{defect} must be non-negative"
    elif defect in ("huge_pad_rows", "huge_pad_cols"):
        side = h if defect == "huge_pad_rows" else w
        value = data.draw(st.integers((INT64_MAX - side) // 2 + 1, INT64_MAX))
        p, q = (value, q) if defect == "huge_pad_rows" else (p, value)
        src_shape = None  # no sources: the sizes alone are at fault
        pattern = f"{defect[5:]} too large"
    elif defect == "x_dims":
        x = x[0]
        pattern = "x must have 4 dimensions"
    else:
        x = x.long()
        pattern = "x must be a floating point"
    source = None if src_shape is None else torch.zeros(src_shape, dtype=src_dtype, device=device)
    args = (x, source, None) if which == "trailing" else (x, None, source)
    with pytest.raises(RuntimeError, match=pattern):
        ops.context_pad(*args, p, q)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
@pytest.mark.parametrize("channels_last", [False, True])
def test_halo_fill_of_a_written_interior_is_context_pad(rng, device, dtype, channels_last):
    for b, c, h, w, pad_rows, pad_cols in ((2, 5, 7, 9, 1, 1), (1, 8, 3, 4, 2, 3), (1, 3, 0, 5, 1, 1)):
        fmt = torch.channels_last if channels_last else torch.contiguous_format
        x = torch.from_numpy(rng.normal(size=(b, c, h, w))).to(device, dtype).contiguous(
            memory_format=fmt)
        sources = [torch.from_numpy(rng.normal(size=(b, c, pad_rows, w))).to(device, dtype)
                   for _ in range(2)]
        for trailing, leading in ((None, None), (sources[0], None), tuple(sources)):
            want = ops.context_pad(x, trailing, leading, pad_rows, pad_cols)
            padded = ops.padded_buffer(x.shape, x, pad_rows, pad_cols)
            assert padded.stride() == want.stride()  # context_pad's layout
            padded.fill_(float("nan"))  # every edge element must be written
            ops.padded_interior(padded, pad_rows, pad_cols).copy_(x)
            got = ops.fill_context_halo_(padded, trailing, leading, pad_rows, pad_cols)
            assert got is padded
            assert torch.equal(got, want)


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=100, deadline=None, database=None)
@given(**PADDING_CASES)
def test_halo_fill_in_any_layout_matches_reference_bit_for_bit(device, shape, pads, dtype, sources,
                                                               layouts, special_fraction, seed):
    """The native halo fill writes every edge element of a buffer of any strides (the sources
    too) as context_pad's reference would, bit for bit, and leaves every interior bit alone."""
    p, q = pads
    b, c, h, w = shape
    gen = torch.Generator().manual_seed(seed)
    padded_shape = (b, c, h + 2 * p, w + 2 * q)
    values = [random_values(s, dtype, gen, special_fraction).to(device)
              for s in (padded_shape, (b, c, p, w), (b, c, p, w))]
    padded, t, l = (arrange(v, layout) for v, layout in zip(values, layouts))
    t, l = (v if present else None for v, present in zip((t, l), sources))
    interior = padded[:, :, p:p + h, q:q + w].clone()
    got = ops.fill_context_halo_(padded, t, l, p, q)
    assert got is padded
    assert_same_bits(padded, reference(interior, t, l, p, q))


def relu_reference(y):
    """ReLU written independently: positive values (same bits) and NaN kept, the rest +0."""
    return torch.where((y > 0) | torch.isnan(y), y, torch.zeros_like(y))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=100, deadline=None, database=None)
@given(**PADDING_CASES, input_layout=st.sampled_from(LAYOUTS))
def test_halo_fill_with_a_relu_input_writes_the_whole_padded_relu(device, shape, pads, dtype,
                                                                   sources, layouts,
                                                                   special_fraction, seed,
                                                                   input_layout):
    """With ``relu_input`` one call writes the interior as its ReLU (NaN kept as NaN, -0.0 and
    negatives to +0) and the edges as before: context_pad of the ReLU, bit for bit but for NaN
    payloads, in any layout of the buffer, the sources and the input."""
    p, q = pads
    b, c, h, w = shape
    gen = torch.Generator().manual_seed(seed)
    padded_shape = (b, c, h + 2 * p, w + 2 * q)
    values = [random_values(s, dtype, gen, special_fraction).to(device)
              for s in (padded_shape, (b, c, p, w), (b, c, p, w), shape)]
    padded, t, l = (arrange(v, layout) for v, layout in zip(values[:3], layouts))
    y = arrange(values[3], input_layout)
    t, l = (v if present else None for v, present in zip((t, l), sources))
    got = ops.fill_context_halo_(padded, t, l, p, q, relu_input=y)
    assert got is padded
    assert_same_bits_but_nan_payloads(padded, reference(relu_reference(y), t, l, p, q))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=60, deadline=None, database=None)
@given(shape=st.tuples(st.integers(1, 2), st.sampled_from([8, 16, 24, 12, 9]), st.integers(0, 5),
                       st.integers(0, 6)),
       pads=st.tuples(st.integers(0, 2), st.integers(0, 2)), dtype=st.sampled_from(list(BITS)),
       sources=st.tuples(st.booleans(), st.booleans()), relu=st.booleans(), bias=st.booleans(),
       misaligned=st.sampled_from([None, 0, 1, 2, 3]), special_fraction=st.sampled_from([0, 0.3]),
       seed=st.integers(0, 2**32 - 1))
def test_halo_fill_in_channel_vectors_matches_reference(device, shape, pads, dtype, sources, relu,
                                                        bias, misaligned, special_fraction, seed):
    """channels_last buffers, sources and ReLU input whose channels make whole 16-byte vectors
    (the GPU's vector path) or not (9, 12 channels; one tensor starting one element into its
    allocation: the element path), with or without a bias before the ReLU (added as torch adds
    it on that device), bit for bit but for NaN payloads."""
    p, q = pads
    b, c, h, w = shape
    gen = torch.Generator().manual_seed(seed)
    values = [random_values(s, dtype, gen, special_fraction).to(device)
              for s in ((b, c, h + 2 * p, w + 2 * q), (b, c, p, w), (b, c, p, w), shape)]
    padded, t, l, y = (arrange(v, "channels_last_offset" if k == misaligned else "channels_last")
                       for k, v in enumerate(values))
    t, l = (v if present else None for v, present in zip((t, l), sources))
    interior = padded[:, :, p:p + h, q:q + w].clone()
    b = random_values((c,), dtype, gen, special_fraction).to(device) if relu and bias else None
    got = ops.fill_context_halo_(padded, t, l, p, q, relu_input=y if relu else None, relu_bias=b)
    assert got is padded
    summed = y if b is None else y + b[:, None, None]
    want = reference(relu_reference(summed) if relu else interior, t, l, p, q)
    (assert_same_bits_but_nan_payloads if relu else assert_same_bits)(padded, want)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
@pytest.mark.parametrize("channels_last", [False, True])
def test_halo_fill_relu_of_every_16_bit_value(device, dtype, channels_last):
    """Every one of the 65536 bit patterns of a 16-bit float through the fused ReLU, as the
    independent reference writes it: bit for bit (the CPU works on the bits), NaN payloads aside
    on a GPU."""
    y = torch.arange(-2**15, 2**15, dtype=torch.int32).to(torch.int16).view(dtype)
    y = y.reshape(1, 16, 64, 64).to(device)
    if channels_last:
        y = y.contiguous(memory_format=torch.channels_last)
    padded = ops.padded_buffer(y.shape, y, 1, 1).fill_(float("nan"))
    ops.fill_context_halo_(padded, None, None, 1, 1, relu_input=y)
    want = reference(relu_reference(y), None, None, 1, 1)
    (assert_same_bits if device == "cpu" else assert_same_bits_but_nan_payloads)(padded, want)


@pytest.mark.parametrize("device", DEVICES)
def test_halo_fill_with_a_relu_input_is_context_pad_of_the_relu(rng, device):
    y = torch.from_numpy(rng.normal(size=(2, 6, 5, 7))).float().to(device).contiguous(
        memory_format=torch.channels_last)
    trailing, leading = (torch.from_numpy(rng.normal(size=(2, 6, 1, 7))).float().to(device)
                         for _ in range(2))
    padded = ops.padded_buffer(y.shape, y).fill_(float("nan"))
    ops.fill_context_halo_(padded, trailing, leading, relu_input=y)
    assert torch.equal(padded, ops.context_pad(torch.relu(y), trailing, leading))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float64])
def test_halo_fill_adds_the_bias_as_a_conv_does(rng, device, dtype):
    """relu(conv(x) + bias) as torch computes it (cuDNN's conv adds its bias in a separate add of
    the output): the same bits from the conv without bias and the fill with relu_bias, in the
    halo-filled buffer of the padding."""
    x = torch.from_numpy(rng.normal(size=(1, 8, 6, 9))).to(device=device, dtype=dtype)
    conv = torch.nn.Conv2d(8, 16, 3, padding=1).to(device=device, dtype=dtype)
    with torch.no_grad():
        y = torch.nn.functional.conv2d(x, conv.weight, None, padding=1)
        padded = ops.padded_buffer(y.shape, y).fill_(float("nan"))
        ops.fill_context_halo_(padded, None, None, relu_input=y, relu_bias=conv.bias)
        assert_same_bits(padded, ops.context_pad(torch.relu(y + conv.bias[:, None, None])))
        strided = torch.stack((conv.bias, -conv.bias), 1)[:, 0]  # a bias of stride 2
        ops.fill_context_halo_(padded, None, None, relu_input=y, relu_bias=strided)
        assert_same_bits(padded, ops.context_pad(torch.relu(y + conv.bias[:, None, None])))


def test_halo_fill_rejects_a_bad_relu_bias():
    padded, y = torch.zeros(1, 2, 5, 6), torch.zeros(1, 2, 3, 4)
    with pytest.raises(ValueError, match="give both or neither"):
        ops.fill_context_halo_(padded, relu_bias=torch.zeros(2))
    with pytest.raises(ValueError, match=r"relu_bias must be \[C\] = \[2\] in Float"):
        ops.fill_context_halo_(padded, relu_input=y, relu_bias=torch.zeros(3))
    with pytest.raises(ValueError, match="relu_bias must be"):
        ops.fill_context_halo_(padded, relu_input=y, relu_bias=torch.zeros(2, dtype=torch.float64))
    with pytest.raises(RuntimeError, match="no gradient"):
        ops.fill_context_halo_(padded, relu_input=y, relu_bias=torch.zeros(2, requires_grad=True))
    torch.library.opcheck(torch.ops.polarstream.fill_context_halo_,
                          (padded, None, None, 1, 1, torch.randn(1, 2, 3, 4), torch.randn(2)))


def test_halo_fill_rejects_a_bad_relu_input_and_its_gradient():
    padded = torch.zeros(1, 2, 5, 6)
    with pytest.raises(ValueError, match=r"relu_input must be the interior's \[B, C, H, W\]"):
        ops.fill_context_halo_(padded, relu_input=torch.zeros(1, 2, 3, 5))
    with pytest.raises(ValueError, match="relu_input must be"):
        ops.fill_context_halo_(padded, relu_input=torch.zeros(1, 2, 3, 4, dtype=torch.float64))
    with pytest.raises(RuntimeError, match="no gradient"):
        ops.fill_context_halo_(padded, relu_input=torch.zeros(1, 2, 3, 4, requires_grad=True))
    with pytest.raises(RuntimeError, match=r"padded must be a floating point tensor \(float16"):
        ops.fill_context_halo_(torch.zeros(1, 2, 5, 6, dtype=torch.float8_e4m3fn))
    torch.library.opcheck(torch.ops.polarstream.fill_context_halo_,
                          (padded, torch.randn(1, 2, 1, 4), None, 1, 1, torch.randn(1, 2, 3, 4)))


@pytest.mark.parametrize("device", DEVICES)
def test_halo_fill_refuses_overlaps_it_cannot_write_in_one_pass(device):
    """As far as torch's overlap checks see it (dense tensors: one plane, no side columns)."""
    padded = torch.zeros(1, 1, 5, 4, device=device)
    interior = ops.padded_interior(padded, 1, 0)
    overlap = "refers? to a single memory location|overlap"
    with pytest.raises(RuntimeError, match=overlap):  # relu_input shifted against the interior
        ops.fill_context_halo_(padded, None, None, 1, 0, relu_input=padded[:, :, :3])
    with pytest.raises(RuntimeError, match=overlap):  # a source in the interior being written
        ops.fill_context_halo_(padded, interior[:, :, -1:], None, 1, 0,
                               relu_input=torch.randn(1, 1, 3, 4, device=device))
    with pytest.raises(RuntimeError, match=overlap):
        ops.fill_context_halo_(torch.zeros(1, 1, 1, 1, device=device).expand(1, 2, 5, 6))
    # in place, and sources in the interior when the interior is not written, are fine
    interior.copy_(torch.randn(1, 1, 3, 4, device=device))
    want = ops.context_pad(torch.relu(interior), torch.relu(interior[:, :, -1:]),
                           torch.relu(interior[:, :, :1]), 1, 0)
    ops.fill_context_halo_(padded, None, None, 1, 0, relu_input=interior)
    ops.fill_context_halo_(padded, interior[:, :, -1:], interior[:, :, :1], 1, 0)
    assert torch.equal(padded, want)


def test_halo_fill_has_no_gradient_and_counts_its_write():
    padded = torch.zeros(1, 2, 5, 6, requires_grad=True)
    with pytest.raises(RuntimeError, match="no gradient"):
        ops.fill_context_halo_(padded.clone())
    rows = torch.zeros(1, 2, 1, 4, requires_grad=True)
    with pytest.raises(RuntimeError, match="no gradient"):
        ops.fill_context_halo_(torch.zeros(1, 2, 5, 6), rows)
    with torch.no_grad():
        ops.fill_context_halo_(padded.clone(), rows)
    buffer = torch.ones(1, 2, 5, 6)
    before = buffer._version
    ops.fill_context_halo_(buffer)
    assert buffer._version > before
    assert buffer[:, :, 1:4, 1:5].eq(1).all() and buffer.sum() == 2 * 3 * 4


def test_halo_fill_rejects_bad_shapes():
    padded = torch.zeros(1, 2, 5, 6)
    with pytest.raises(ValueError, match="trailing must be"):
        ops.fill_context_halo_(padded, torch.zeros(1, 2, 1, 3))
    with pytest.raises(ValueError, match="leading must be"):
        ops.fill_context_halo_(padded, None, torch.zeros(1, 2, 1, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="smaller than its padding"):
        ops.fill_context_halo_(torch.zeros(1, 2, 1, 6))
    with pytest.raises(ValueError, match="padded must be"):
        ops.fill_context_halo_(torch.zeros(2, 5, 6))
