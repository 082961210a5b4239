"""Dispatcher-level checks: opcheck, torch.compile(fullgraph=True) and torch.export."""

import pytest
import torch

from polarstream import ops
from pillar_reference import random_cloud
from devices import DEVICES

GRID = ops.PAPER_POLAR_GRID


def sample(rng, device, n=500, dtype=torch.float32):
    points = torch.from_numpy(random_cloud(rng, n)).to(device=device, dtype=dtype)
    return points, ops.pillar_index(points, GRID)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck_every_op(rng, device):
    points, index = sample(rng, device)
    polar, low, high, shape, offset = GRID.schema_args()
    feats = torch.randn(len(points), 6, device=device, dtype=torch.float64, requires_grad=True)
    cases = {
        "pillar_index": (points, None, polar, low, high, shape, offset),
        "pillar_segments": (index.inverse, index.num_pillars),
        "segment_max": (feats, index.order, index.offsets),
        "segment_max_values": (feats, index.order, index.offsets),
        "segment_sum": (feats, index.order, index.offsets),
        "pillar_decorations": (points.double().requires_grad_(), index.inverse, index.coords,
                               index.order, index.offsets, polar, low, high, shape, offset),
        "scatter_to_canvas": (torch.randn(index.num_pillars, 3, device=device, dtype=torch.float64,
                                          requires_grad=True), index.coords, 1, 512, 512, False),
    }
    for name, args in cases.items():
        torch.library.opcheck(getattr(torch.ops.polarstream, name).default, args)


def pillar_net(points, weight):
    """A miniature pillar feature net: index -> decorate -> linear -> max -> canvas."""
    index = ops.pillar_index(points, GRID)
    feats = ops.pillar_decorations(points, index, GRID) @ weight
    pooled, _ = ops.dynamic_scatter(feats, index.inverse, index.num_pillars,
                                    segments=ops.PillarSegments(index.order, index.offsets))
    mean = ops.dynamic_scatter(feats, index.inverse, index.num_pillars, "mean")
    return ops.scatter_to_canvas(pooled + mean, index.coords, 1, 512, 512)


@pytest.mark.parametrize("device", DEVICES)
def test_compile_fullgraph_matches_eager(rng, device):
    points, _ = sample(rng, device, n=2000)
    weight = torch.randn(16, 8, device=device)
    compiled = torch.compile(pillar_net, fullgraph=True, dynamic=True)
    torch.testing.assert_close(compiled(points, weight), pillar_net(points, weight))
    other, _ = sample(rng, device, n=3000)
    torch.testing.assert_close(compiled(other, weight), pillar_net(other, weight))


def test_export_runs_and_matches_eager(rng):
    class PillarNet(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.weight = torch.nn.Parameter(torch.randn(16, 8))

        def forward(self, points):
            return pillar_net(points, self.weight)

    points, _ = sample(rng, "cpu", n=1500)
    model = PillarNet()
    n = torch.export.Dim("n", min=2)
    exported = torch.export.export(model, (points,), dynamic_shapes={"points": {0: n}})
    other, _ = sample(rng, "cpu", n=2500)
    torch.testing.assert_close(exported.module()(other), model(other))


CPP_AUTOGRAD = {"context_pad": "context_pad", "fill_context_halo_": "context_pad",
                "warped_rows": "warped_rows",
                "scatter_to_canvas": "scatter_to_canvas", "segment_max": "segment_reduce",
                "segment_max_values": "segment_reduce", "segment_max_to_canvas": "segment_reduce",
                "segment_max_concat": "segment_reduce",
                "segment_sum": "segment_reduce"}


@pytest.mark.parametrize("op", sorted(CPP_AUTOGRAD))
def test_autograd_of_the_sector_step_ops_is_registered_in_cpp(op):
    """An eager call of these ops (many per sector) stays out of Python: their Autograd kernel
    is the C++ one of csrc/autograd/."""
    dump = torch._C._dispatch_dump(f"polarstream::{op}")
    autograd = [line for line in dump.splitlines() if line.startswith("Autograd")]
    assert autograd and f"csrc/autograd/{CPP_AUTOGRAD[op]}.cpp" in autograd[0], dump
