"""fold_chain's per-sample norms: instance and group norms (and a ReLU after them) become one
range-stratified group norm of one stratum that computes the same in the input's layout."""

import pytest
import torch
from torch import nn

from devices import DEVICES
from polarstream.nn import RangeStratifiedGroupNorm
from polarstream.nn.fold_chain import fold_chain

CHANNELS = 6


def randomized(norm: nn.Module) -> nn.Module:
    """``norm`` with random affine parameters (the defaults, ones and zeros, hide mix-ups)."""
    with torch.no_grad():
        for p in norm.parameters():
            p.copy_(torch.randn_like(p))
    return norm


NORMS = {
    "instance, affine": lambda: nn.InstanceNorm2d(CHANNELS, affine=True),
    "instance, no affine": lambda: nn.InstanceNorm2d(CHANNELS),
    "group of 2": lambda: nn.GroupNorm(3, CHANNELS),
    "group of 6, eps 1e-3": lambda: nn.GroupNorm(1, CHANNELS, eps=1e-3),
    "stratified group": lambda: RangeStratifiedGroupNorm(2, CHANNELS, 2),
}


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("relu", [True, False])
@pytest.mark.parametrize("memory_format", [torch.contiguous_format, torch.channels_last])
@pytest.mark.parametrize("name", list(NORMS))
def test_per_sample_norm_computes_the_chain_in_the_input_layout(seed, device, relu,
                                                                memory_format, name):
    norm = randomized(NORMS[name]()).double().to(device).eval()
    chain = [norm, nn.ReLU()] if relu else [norm]
    folded = fold_chain(chain, "chain")
    assert [type(m) for m in folded] == [RangeStratifiedGroupNorm]
    assert folded[0].relu is relu
    x = (torch.randn(2, CHANNELS, 5, 8, dtype=torch.float64, device=device) * 3 + 10)
    x = x.contiguous(memory_format=memory_format)
    with torch.no_grad():
        expected = nn.Sequential(*chain)(x)
        got = folded(x)
    torch.testing.assert_close(got, expected, rtol=1e-9, atol=1e-9)
    assert got.is_contiguous(memory_format=memory_format)
    assert (got.is_contiguous() == x.is_contiguous())


def test_folding_leaves_the_norm_alone_and_keeps_a_relu_it_already_has(seed):
    norm = randomized(RangeStratifiedGroupNorm(2, CHANNELS, 2, relu=True)).double()
    folded = fold_chain([norm, nn.ReLU()], "chain")
    assert len(folded) == 1 and folded[0].relu and folded[0] is not norm
    assert norm.relu  # the original module is not modified
    instance = randomized(nn.InstanceNorm2d(CHANNELS, affine=True))
    before = [p.clone() for p in instance.parameters()]
    folded = fold_chain([instance, nn.ReLU()], "chain")
    assert all(torch.equal(a, b) for a, b in zip(before, instance.parameters()))
    folded[0].weight.data.zero_()
    assert all(torch.equal(a, b) for a, b in zip(before, instance.parameters()))


def test_an_instance_norm_with_running_statistics_is_refused():
    with pytest.raises(ValueError, match=r"chain\[1\]: InstanceNorm2d with running statistics"):
        fold_chain([nn.Conv2d(2, 2, 1), nn.InstanceNorm2d(2, track_running_stats=True)], "chain")
