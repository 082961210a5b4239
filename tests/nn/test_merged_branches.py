"""MergedConvBranches against the branches it merges, and what it refuses."""

import pytest
import torch
from torch import nn

from devices import DEVICES
from polarstream.nn.merged_branches import MergedConvBranches, mergeable


def branch(cin, hidden, cout, k1=3, k2=3, bias=True):
    return nn.Sequential(nn.Conv2d(cin, hidden, k1, padding=k1 // 2, bias=bias), nn.ReLU(),
                         nn.Conv2d(hidden, cout, k2, padding=k2 // 2, bias=bias))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("memory_format", [torch.contiguous_format, torch.channels_last])
@pytest.mark.parametrize("kernels", [(3, 3), (1, 3), (5, 1)])
@pytest.mark.parametrize("separate_bias", [None, True, False])
def test_merged_maps_equal_each_branch(seed, device, memory_format, kernels, separate_bias):
    """Whether the first conv's bias is added by the conv or in the ReLU's pass (the GPU's
    default), every device."""
    gen = torch.Generator().manual_seed(seed)
    outs = torch.randint(1, 5, (int(torch.randint(1, 5, (1,), generator=gen)),), generator=gen)
    hidden = [int(h) for h in torch.randint(1, 7, (len(outs),), generator=gen)]
    branches = [branch(4, h, int(o), *kernels, bias=bool(i % 2)).double().to(device)
                for i, (h, o) in enumerate(zip(hidden, outs))]
    merged = MergedConvBranches(branches).to(memory_format=memory_format)
    merged.separate_bias = separate_bias
    x = torch.randn(2, 4, 5, 7, dtype=torch.float64, generator=gen).to(device)
    x = x.contiguous(memory_format=memory_format)
    with torch.no_grad():
        maps = merged.split(merged(x))
        assert len(maps) == len(branches)
        for got, b in zip(maps, branches):
            torch.testing.assert_close(got, b(x), rtol=1e-12, atol=1e-12)


def test_merging_leaves_the_branches_alone(seed):
    branches = [branch(3, 2, 1), branch(3, 4, 2)]
    before = [[p.clone() for p in b.parameters()] for b in branches]
    merged = MergedConvBranches(branches)
    with torch.no_grad():
        merged.first.weight.add_(1)
        merged.second.weight.add_(1)
    for b, saved in zip(branches, before):
        assert all(torch.equal(p, q) for p, q in zip(b.parameters(), saved))


def test_what_is_not_a_plain_branch_is_not_merged():
    assert mergeable(branch(3, 2, 1))
    strided = branch(3, 2, 1)
    strided[0].stride = (2, 2)
    grouped = nn.Sequential(nn.Conv2d(4, 4, 3, padding=1, groups=2), nn.ReLU(),
                            nn.Conv2d(4, 1, 3, padding=1))
    valid = nn.Sequential(nn.Conv2d(3, 2, 3), nn.ReLU(), nn.Conv2d(2, 1, 3, padding=1))
    tanh = nn.Sequential(nn.Conv2d(3, 2, 3, padding=1), nn.Tanh(), nn.Conv2d(2, 1, 3, padding=1))
    even = nn.Sequential(nn.Conv2d(3, 2, 2, padding=1), nn.ReLU(), nn.Conv2d(2, 1, 3, padding=1))
    for chain in (strided, grouped, valid, tanh, even):
        assert not mergeable(chain)
        with pytest.raises(ValueError, match="conv, ReLU, conv"):
            MergedConvBranches([branch(3, 2, 1), chain])
    with pytest.raises(ValueError, match="same input channels"):
        MergedConvBranches([branch(3, 2, 1), branch(4, 2, 1)])
    with pytest.raises(ValueError, match="share a kernel size"):
        MergedConvBranches([branch(3, 2, 1), branch(3, 2, 1, k2=1)])
    mismatched = nn.Sequential(nn.Conv2d(3, 2, 3, padding=1), nn.ReLU(),
                               nn.Conv2d(5, 1, 3, padding=1))
    with pytest.raises(ValueError, match="read its first conv's outputs"):
        MergedConvBranches([branch(3, 2, 1), mismatched])
    with pytest.raises(ValueError, match="conv, ReLU, conv"):
        MergedConvBranches([])
