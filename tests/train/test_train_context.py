"""Training-time context padding: gradients cross sectors through the trailing rows, and the
padded maps equal the streaming runtime's for the same sweep."""

import pytest
import torch

from polarstream.models import ContextMode, PolarStreamModel, small_config
from polarstream.streaming.context import StreamContext
from polarstream.train.sweep_padding import SweepPadding

pytestmark = pytest.mark.usefixtures("one_thread")


def _setup(mode, num_sectors=2):
    config = small_config(num_sectors, mode)
    model = PolarStreamModel(config)
    grids = [config.grid.downsampled(s) for s in model.backbone.conv_strides]
    rows, cols = config.sector_grid.shape
    return config, model, grids, (2, model.pillar_net.out_channels, rows, cols)


@pytest.mark.parametrize("mode", [ContextMode.TRAILING, ContextMode.BIDIRECTIONAL])
def test_the_loss_of_a_sector_trains_the_preceding_sector_through_its_context(seed, mode):
    config, model, grids, shape = _setup(mode)
    model.eval()  # batch statistics would couple every row of a sector to its last rows
    # No previous sweep here: the leading edge of bidirectional mode is tested against the
    # streaming context below; the trailing edge is what carries gradients between sectors.
    padding = SweepPadding(mode, grids)
    canvases = [torch.randn(shape, requires_grad=True) for _ in range(2)]
    padding.begin_sector(0)
    model.backbone(canvases[0], padding)
    padding.begin_sector(1)
    model.backbone(canvases[1], padding).square().sum().backward()
    grad = canvases[0].grad
    assert grad is not None and grad.abs().sum() > 0
    # Only the trailing rows of sector 0 (and their receptive field) feed sector 1.
    assert grad[:, :, : shape[2] // 2].abs().sum() == 0


def test_without_context_sectors_are_independent(seed):
    config, model, grids, shape = _setup(ContextMode.NONE)
    padding = SweepPadding(ContextMode.NONE, grids)
    canvases = [torch.randn(shape, requires_grad=True) for _ in range(2)]
    padding.begin_sector(0)
    model.backbone(canvases[0], padding)
    padding.begin_sector(1)
    model.backbone(canvases[1], padding).sum().backward()
    assert canvases[0].grad is None


@pytest.mark.parametrize("mode", [ContextMode.TRAILING, ContextMode.BIDIRECTIONAL])
def test_training_padding_equals_the_streaming_context(seed, mode):
    num_sectors = 4
    config, model, grids, shape = _setup(mode, num_sectors)
    model.eval()
    stream = StreamContext(mode, config.grid, num_sectors, model.backbone.conv_strides)
    ego = torch.tensor([[0.8, -0.3, 0.05], [-0.2, 0.4, -0.02]], dtype=torch.float64)
    with torch.no_grad():
        for sector in range(num_sectors):  # the previous sweep
            stream.begin_sector(sector, None)
            model.backbone(torch.randn(shape), stream)
            stream.commit()
        stream.end_sweep()
        previous = [m.clone() for m in stream.previous] if mode == ContextMode.BIDIRECTIONAL else None
        padding = SweepPadding(mode, grids, previous, ego if previous is not None else None)
        for sector in range(num_sectors):
            canvas = torch.randn(shape)
            stream.begin_sector(sector, ego if mode == ContextMode.BIDIRECTIONAL else None)
            padding.begin_sector(sector)
            torch.testing.assert_close(model.backbone(canvas, padding),
                                       model.backbone(canvas, stream), rtol=1e-5, atol=1e-5)
            stream.commit()


def test_sectors_out_of_order_and_inconsistent_previous_sweeps_are_rejected():
    config, model, grids, _ = _setup(ContextMode.BIDIRECTIONAL)
    padding = SweepPadding(ContextMode.TRAILING, grids)
    with pytest.raises(ValueError, match="in order"):
        padding.begin_sector(1)
    with pytest.raises(ValueError, match="only used by the bidirectional"):
        SweepPadding(ContextMode.TRAILING, grids, [torch.zeros(1)] * len(grids), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="ego motion"):
        SweepPadding(ContextMode.BIDIRECTIONAL, grids, [torch.zeros(1)] * len(grids))
