"""Reduced-precision reductions: means over many points never overflow where the mean fits."""

import pytest
import torch

from polarstream import ops


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_type_mean_over_a_dense_pillar_is_finite_and_close(rng, dtype):
    points = int(rng.integers(200, 2000))
    pillars = 3
    inverse = torch.from_numpy(rng.integers(0, pillars, points))
    inverse[:3] = torch.arange(3)  # no empty pillar
    # each value fits the type, the pillar sums (up to ~1e7) do not fit fp16
    feats = torch.from_numpy(rng.uniform(3e3, 6e4, (points, 4))).to(dtype)
    mean = ops.dynamic_scatter(feats, inverse, pillars, "mean")
    assert mean.dtype == dtype and torch.isfinite(mean).all()
    reference = torch.zeros(pillars, 4, dtype=torch.float64).index_add_(
        0, inverse, feats.double()) / torch.bincount(inverse, minlength=pillars).unsqueeze(1)
    torch.testing.assert_close(mean.double(), reference, rtol=1e-2, atol=0.0)


def test_half_type_mean_gradient_is_finite(rng):
    feats = torch.full((4000, 2), 3e4, dtype=torch.float16, requires_grad=True)
    inverse = torch.zeros(4000, dtype=torch.long)
    ops.dynamic_scatter(feats, inverse, 1, "mean").sum().backward()
    torch.testing.assert_close(feats.grad.double(), torch.full((4000, 2), 1 / 4000, dtype=torch.float64),
                               rtol=1e-2, atol=0.0)
