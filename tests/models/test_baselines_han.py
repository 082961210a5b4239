"""Han et al.'s sector LSTM: the state really carries from sector to sector within a sweep (in the
outputs and in the gradients), resets at every sweep, is left as it is by a missing sector and
stepped by an empty one."""

import numpy as np
import pytest
import torch

from model_fixtures import canonical_sectors, lidar_points
from polarstream.data.sectors import rotate_xy, sector_angle, slice_points
from polarstream.models import (ContextMode, MemoryMode, PolarStreamModel, small_cartesian_config,
                                small_config)
from polarstream.models.backbone import SectorLSTMState, ZeroPadding
from polarstream.models.registry import memory_state
from polarstream.streaming import StreamingRuntime

pytestmark = pytest.mark.usefixtures("one_thread")
NUM_SECTORS = 8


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


def test_the_state_resets_every_sweep(rng):
    model = PolarStreamModel(small_cartesian_config(NUM_SECTORS, MemoryMode.SECTOR_LSTM)).eval()
    points = [lidar_points(rng, 3000) for _ in range(2)]

    def sweep(runtime, cloud):
        for part in slice_points(cloud, NUM_SECTORS):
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


def lstm_states(model, sectors):
    """The LSTM state ``(h, c)`` after each of ``sectors`` (sector -> points in its canonical
    frame, in order), stepping the model by hand from a fresh state."""
    state, states = SectorLSTMState(), {}
    with torch.no_grad():
        for sector, points in sectors.items():
            state.begin_sector(sector, None)
            model(points, memory=state)
            states[sector] = tuple(t.clone() for t in state.hidden)
    return states


def test_a_missing_sector_leaves_the_state_and_an_empty_one_steps_it(rng):
    model = PolarStreamModel(small_cartesian_config(NUM_SECTORS, MemoryMode.SECTOR_LSTM)).eval()
    cloud = lidar_points(rng, 4000)
    sectors = {}  # canonicalised as the runtime does, so that the states compare bit for bit
    for part in slice_points(cloud, NUM_SECTORS):
        xyz = torch.from_numpy(cloud[part.indices])
        angle = sector_angle(part.sector, NUM_SECTORS)
        sectors[part.sector] = torch.cat((rotate_xy(xyz[:, :2], -angle), xyz[:, 2:]), 1)
    missing = (2, 3)
    runtime, streamed = StreamingRuntime(model), {}
    for part in slice_points(cloud, NUM_SECTORS):
        if part.sector in missing:
            continue
        runtime.process_sector(cloud[part.indices], part.sector, np.eye(4), indices=part.indices)
        streamed[part.sector] = tuple(t.clone() for t in runtime.memory.hidden)
    assert runtime.end_sweep().sectors == [0, 1, 4, 5, 6, 7]
    # the runtime's states are those of stepping the model over exactly the sectors that came
    kept = lstm_states(model, {s: p for s, p in sectors.items() if s not in missing})
    assert streamed.keys() == kept.keys()
    for sector in streamed:
        for got, expected in zip(streamed[sector], kept[sector]):
            assert torch.equal(got, expected)
    # ... and not those of stepping empty sectors in their place
    empty = torch.zeros(0, 5)
    stepped = lstm_states(model, {s: empty if s in missing else p for s, p in sectors.items()})
    assert torch.equal(stepped[1][0], kept[1][0])
    assert not torch.equal(stepped[3][0], stepped[1][0])  # an empty sector steps the state
    for sector in (4, NUM_SECTORS - 1):
        assert (stepped[sector][0] - streamed[sector][0]).abs().max() > 1e-4


def test_batch_size_must_match_the_state(rng):
    model = PolarStreamModel(small_cartesian_config(2, MemoryMode.SECTOR_LSTM)).eval()
    rows, cols = model.config.sector_grid.shape
    state = SectorLSTMState()
    with torch.no_grad():
        model.backbone(torch.randn(2, 16, rows, cols), ZeroPadding(), state)
        with pytest.raises(ValueError, match="samples"):
            model.backbone(torch.randn(1, 16, rows, cols), ZeroPadding(), state)
