"""Shapes and dtypes through the whole model, config round trips and presets."""

import pytest
import torch

from model_fixtures import assert_sector_output_shapes, canonical_sector, lidar_points
from polarstream.models import (ContextMode, ModelConfig, PolarStreamModel, cartesian_config,
                                paper_config, small_config)

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize("num_sectors", [1, 2, 4, 8, 16, 32])
def test_sector_output_shapes(rng, num_sectors):
    config = small_config(num_sectors)
    model = PolarStreamModel(config).eval()
    points = canonical_sector(lidar_points(rng, 4000), num_sectors, int(rng.integers(num_sectors)))
    with torch.no_grad():
        out = model(points)
    assert_sector_output_shapes(out, config)
    assert out.pillars.index.inverse.shape == (points.shape[0],)
    assert all(t.dtype == torch.float32 for t in out.detection)


def test_batched_forward_matches_samples(rng):
    config = small_config(4)
    model = PolarStreamModel(config).eval()
    a = canonical_sector(lidar_points(rng, 3000), 4, 0)
    b = canonical_sector(lidar_points(rng, 3000), 4, 0)
    batch = torch.cat((torch.zeros(len(a)), torch.ones(len(b)))).long()
    with torch.no_grad():
        joint = model(torch.cat((a, b)), batch_size=2, batch=batch)
        alone = model(b)
    torch.testing.assert_close(joint.detection.heatmap[1:], alone.detection.heatmap,
                               rtol=1e-5, atol=1e-5)


def test_float64_model(rng):
    model = PolarStreamModel(small_config(2)).double().eval()
    points = canonical_sector(lidar_points(rng, 2000), 2, 1).double()
    with torch.no_grad():
        out = model(points)
    assert out.detection.heatmap.dtype == torch.float64 and out.segmentation.dtype == torch.float64


def test_paper_preset_shapes(rng):
    config = paper_config(32, ContextMode.BIDIRECTIONAL)
    model = PolarStreamModel(config).eval()
    points = canonical_sector(lidar_points(rng, 5000), 32, 3)
    with torch.no_grad():
        out = model(points)
    assert out.pillars.canvas.shape == (1, 128, 16, 512)
    assert out.features.shape == (1, 384, 4, 128)
    assert out.detection.heatmap.shape == (1, 10, 4, 128)
    assert out.segmentation.shape == (1, 16, 16, 512)


def test_cartesian_preset_runs_full_sweep(rng):
    config = cartesian_config()
    assert config.sector_grid.shape == (512, 512)
    with pytest.raises(ValueError, match="Cartesian"):
        config.with_streaming(4, ContextMode.TRAILING)


@pytest.mark.parametrize("num_sectors", [1, 2, 4, 8, 16, 32])
@pytest.mark.parametrize("context", list(ContextMode))
def test_config_round_trip(num_sectors, context):
    config = paper_config(num_sectors, context)
    restored = ModelConfig.from_dict(config.to_dict())
    assert restored == config
    assert restored.sector_grid.shape == (512 // num_sectors, 512)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="num_sectors"):
        paper_config(3)
    with pytest.raises(ValueError):
        paper_config(4, "sideways")
    with pytest.raises(ValueError, match="divisible"):
        small_config(32, rows=128)


def test_points_must_have_five_columns():
    model = PolarStreamModel(small_config(1)).eval()
    with pytest.raises(ValueError, match=r"\[N, 5\]"):
        model(torch.zeros(10, 7))


def test_weights_do_not_depend_on_the_sector_count():
    a = PolarStreamModel(paper_config(1)).state_dict()
    b = PolarStreamModel(paper_config(16)).state_dict()
    assert {k: v.shape for k, v in a.items()} == {k: v.shape for k, v in b.items()}
