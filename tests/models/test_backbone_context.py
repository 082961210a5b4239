"""Context padding of the backbone: sectors with CPx2 equal the full sweep with circular padding."""

import pytest
import torch

from devices import DEVICES
from polarstream import ops
from polarstream.models import ContextMode, PolarStreamModel, small_config
from polarstream.models.backbone import CircularPadding, ConvInputs, ZeroPadding
from polarstream.models.backbone.padding import padded_relu
from polarstream.streaming import StreamContext

pytestmark = pytest.mark.usefixtures("one_thread")


def randomized_model(config):
    """float64 eval-mode model with non-trivial batch-norm statistics."""
    model = PolarStreamModel(config).double().eval()
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.2, 0.2)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.2, 0.2)
    return model


def random_canvas(config, channels, batch=1):
    rows, cols = config.grid.shape
    canvas = torch.randn(batch, channels, rows, cols, dtype=torch.float64).relu()
    return canvas * (torch.rand(batch, 1, rows, cols, dtype=torch.float64) < 0.3)


def stream_sweep(model, context, canvas, num_sectors):
    h = canvas.shape[2] // num_sectors
    outputs = []
    for i in range(num_sectors):
        context.begin_sector(i, None)
        outputs.append(model.backbone(canvas[:, :, i * h:(i + 1) * h], context))
        context.commit()
    context.end_sweep()
    return torch.cat(outputs, dim=2)


@pytest.mark.parametrize("num_sectors", [2, 4, 8, 16, 32])
def test_bidirectional_sectors_equal_circular_full_sweep(seed, num_sectors):
    config = small_config(num_sectors, ContextMode.BIDIRECTIONAL)
    model = randomized_model(config)
    canvas = random_canvas(config, model.pillar_net.out_channels, batch=2)
    record = ConvInputs()
    with torch.no_grad():
        full = model.backbone(canvas, CircularPadding(record))
        context = StreamContext(ContextMode.BIDIRECTIONAL, config.grid, num_sectors,
                                model.backbone.conv_strides)
        context.set_previous(record.maps)
        first = stream_sweep(model, context, canvas, num_sectors)
        # The next sweep reads the maps kept while the first one streamed (no recomputation).
        second = stream_sweep(model, context, canvas, num_sectors)
    torch.testing.assert_close(first, full, rtol=0, atol=1e-12)
    torch.testing.assert_close(second, full, rtol=0, atol=1e-12)
    for kept, recorded in zip(context.previous, record.maps):
        torch.testing.assert_close(kept, recorded, rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", [ContextMode.NONE, ContextMode.TRAILING])
def test_one_sided_context_differs_from_the_full_sweep_only_near_sector_edges(seed, mode):
    num_sectors = 4
    config = small_config(num_sectors, mode)
    model = randomized_model(config)
    canvas = random_canvas(config, model.pillar_net.out_channels)
    with torch.no_grad():
        full = model.backbone(canvas, CircularPadding())
        context = StreamContext(mode, config.grid, num_sectors, model.backbone.conv_strides)
        streamed = stream_sweep(model, context, canvas, num_sectors)
    assert not torch.allclose(streamed, full, atol=1e-6)
    h = streamed.shape[2] // num_sectors
    middle = slice(h // 2 - 1, h // 2 + 1)  # far from both edges at stride 4 (16 rows/sector)
    for i in range(num_sectors):
        rows = slice(i * h, (i + 1) * h)
        torch.testing.assert_close(streamed[:, :, rows][:, :, middle], full[:, :, rows][:, :, middle],
                                   rtol=0, atol=1e-12)


def test_trailing_context_equals_zero_padded_full_sweep_for_one_sector(seed):
    config = small_config(1, ContextMode.TRAILING)
    model = randomized_model(config)
    canvas = random_canvas(config, model.pillar_net.out_channels)
    with torch.no_grad():
        full = model.backbone(canvas, ZeroPadding())
        context = StreamContext(ContextMode.TRAILING, config.grid, 1, model.backbone.conv_strides)
        streamed = stream_sweep(model, context, canvas, 1)
    torch.testing.assert_close(streamed, full, rtol=0, atol=0)


def test_trailing_sectors_equal_full_sweep_with_zero_top_edge(seed):
    """CPx1 streams: each sector sees the preceding one, so only the leading edges differ."""
    num_sectors = 2
    config = small_config(num_sectors, ContextMode.TRAILING)
    model = randomized_model(config)
    canvas = random_canvas(config, model.pillar_net.out_channels)
    h = canvas.shape[2] // num_sectors
    with torch.no_grad():
        context = StreamContext(ContextMode.TRAILING, config.grid, num_sectors,
                                model.backbone.conv_strides)
        streamed = stream_sweep(model, context, canvas, num_sectors)
        # sector 0 alone with zero padding equals the streamed sector 0
        alone = model.backbone(canvas[:, :, :h], ZeroPadding())
    torch.testing.assert_close(streamed[:, :, :alone.shape[2]], alone, rtol=0, atol=0)


def test_a_sector_keeps_its_context_only_once_committed(seed):
    """Until ``commit()`` a sector's conv inputs are not in the state: a sector that fails
    after its backbone leaves the next one the context it would have had without it."""
    num_sectors = 4
    config = small_config(num_sectors, ContextMode.BIDIRECTIONAL)
    model = randomized_model(config)
    canvas = random_canvas(config, model.pillar_net.out_channels)
    h = canvas.shape[2] // num_sectors
    with torch.no_grad():
        context = StreamContext(ContextMode.BIDIRECTIONAL, config.grid, num_sectors,
                                model.backbone.conv_strides)
        stream_sweep(model, context, canvas, num_sectors)  # a previous sweep
        context.begin_sector(0, None)
        model.backbone(canvas[:, :, :h], context)
        context.commit()
        kept = [t.clone() for t in context.trailing], [m.clone() for m in context.current]
        context.begin_sector(1, None)
        model.backbone(torch.randn_like(canvas[:, :, h:2 * h]), context)  # never committed
        for before, after in zip(kept[0] + kept[1], context.trailing + context.current):
            assert torch.equal(before, after)
        context.commit()
        assert not all(torch.equal(b, a) for b, a in zip(kept[0], context.trailing))


@pytest.mark.parametrize("device", DEVICES)
def test_padded_relu_adds_the_bias_before_the_relu(rng, device):
    """padded_relu(padding, layer, y, bias) is padding(layer, relu(y + bias)) bit for bit, with a
    padding that fills the halo in place and with one that only pads (the fallback)."""
    y = torch.from_numpy(rng.normal(size=(1, 6, 5, 7))).float().to(device).contiguous(
        memory_format=torch.channels_last)
    bias = torch.from_numpy(rng.normal(size=6)).float().to(device)
    want_relu = torch.relu(y + bias[:, None, None])
    for padding in (ZeroPadding(), CircularPadding()):
        want = padding(0, want_relu)
        assert torch.equal(padded_relu(padding, 0, y, bias), want)
        assert torch.equal(padded_relu(padding, 0, y), padding(0, torch.relu(y)))
    def pads_only(layer, x):  # a padding without a halo method
        return ops.context_pad(x, None, None)

    assert torch.equal(padded_relu(pads_only, 0, y, bias), ops.context_pad(want_relu, None, None))
