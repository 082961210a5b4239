"""Han et al.'s sector LSTM: the state really carries from sector to sector within a sweep (in the
outputs and in the gradients), resets at every sweep, and behaves on missing sectors."""

import numpy as np
import pytest
import torch

from model_fixtures import lidar_points
from polarstream.data.sectors import slice_points
from polarstream.models import (ContextMode, MemoryMode, PolarStreamModel, small_cartesian_config,
                                small_config)
from polarstream.models.backbone import SectorLSTMState, ZeroPadding, memory_state
from polarstream.streaming import StreamingRuntime
from model_fixtures import one_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("one_thread")
NUM_SECTORS = 8


def canonical_sectors(points, num_sectors):
    return [torch.from_numpy(p.features[:, [3, 4, 2, 5, 6]].copy())
            for p in slice_points(points, num_sectors)]


def sector_outputs(model, sectors):
    """The model's outputs of sectors 0, 1, ... of one sweep with a fresh memory state."""
    state = memory_state(model.config)
    outputs = []
    with torch.no_grad():
        for index, points in enumerate(sectors):
            if state is not None:
                state.begin_sector(index, None)
            outputs.append(model(points, memory=state))
    return outputs


@pytest.mark.parametrize("config, carries", [
    (small_cartesian_config(NUM_SECTORS, MemoryMode.SECTOR_LSTM), True),
    (small_cartesian_config(NUM_SECTORS), False),
    (small_config(NUM_SECTORS, ContextMode.NONE), False)], ids=["han", "cartesian", "polar"])
def test_sector_zero_changes_sector_three_only_through_the_lstm(rng, config, carries):
    model = PolarStreamModel(config).eval()
    sectors = canonical_sectors(lidar_points(rng, 8000), NUM_SECTORS)[:4]
    before = sector_outputs(model, sectors)
    changed = list(sectors)
    changed[0] = sectors[0][: len(sectors[0]) // 3]
    after = sector_outputs(model, changed)
    assert not torch.equal(before[0].features, after[0].features)
    same = [torch.equal(a, b) for a, b in zip(before[3].detection, after[3].detection)]
    same.append(torch.equal(before[3].segmentation, after[3].segmentation))
    assert not any(same) if carries else all(same)


def test_an_isolated_sector_starts_from_a_zero_state(rng):
    model = PolarStreamModel(small_cartesian_config(NUM_SECTORS, MemoryMode.SECTOR_LSTM)).eval()
    sectors = canonical_sectors(lidar_points(rng, 4000), NUM_SECTORS)
    with torch.no_grad():
        alone = model(sectors[5])
        first = sector_outputs(model, sectors[5:6])[0]
    assert torch.equal(alone.features, first.features)


def test_gradients_run_through_the_recurrence(seed):
    model = PolarStreamModel(small_cartesian_config(4, MemoryMode.SECTOR_LSTM)).train()
    rows, cols = model.config.sector_grid.shape
    canvases = [torch.randn(2, 16, rows, cols, requires_grad=True) for _ in range(4)]
    state = SectorLSTMState()
    for index, canvas in enumerate(canvases):
        state.begin_sector(index, None)
        features = model.backbone(canvas, ZeroPadding(), state)
    features.square().mean().backward()
    assert all(c.grad is not None and c.grad.abs().sum() > 0 for c in canvases)
    # the LSTM reads a pooled vector: every sector of the sweep feeds sector 3 at every cell
    assert (canvases[0].grad.abs().sum(1) > 0).float().mean() > 0.2
    assert model.backbone.fusion.cell.weight_hh.grad.abs().sum() > 0


def test_the_state_resets_every_sweep_and_skips_missing_sectors(rng):
    model = PolarStreamModel(small_cartesian_config(NUM_SECTORS, MemoryMode.SECTOR_LSTM)).eval()
    points = [lidar_points(rng, 3000) for _ in range(2)]

    def sweep(runtime, cloud, skip=()):
        for part in slice_points(cloud, NUM_SECTORS):
            if part.sector not in skip:
                runtime.process_sector(cloud[part.indices], part.sector, np.eye(4),
                                       indices=part.indices)
        assert runtime.memory.hidden is not None
        result = runtime.end_sweep()
        assert runtime.memory.hidden is None and runtime.memory.nbytes() == 0
        return result

    runtime = StreamingRuntime(model)
    sweep(runtime, points[0])
    after_other = sweep(runtime, points[1])
    fresh = sweep(StreamingRuntime(model), points[1])
    for a, b in zip(after_other.detections, fresh.detections):
        assert torch.equal(a, b)
    assert torch.equal(after_other.labels, fresh.labels)
    # a missing sector leaves the state as the last sector left it (the runtime results with
    # missing sectors equal the model's own forward: test_baselines_streaming.py)
    skipped = sweep(runtime, points[1], skip=(2, 3))
    assert skipped.sectors == [0, 1, 4, 5, 6, 7]


def test_batch_size_must_match_the_state(rng):
    model = PolarStreamModel(small_cartesian_config(2, MemoryMode.SECTOR_LSTM)).eval()
    rows, cols = model.config.sector_grid.shape
    state = SectorLSTMState()
    with torch.no_grad():
        model.backbone(torch.randn(2, 16, rows, cols), ZeroPadding(), state)
        with pytest.raises(ValueError, match="samples"):
            model.backbone(torch.randn(1, 16, rows, cols), ZeroPadding(), state)
