"""fold_chain's per-sample norms: instance and group norms are kept as they are, and a
range-stratified group norm fuses the ReLU after it; all compute what the chain computes."""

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
    "stratified group": lambda: RangeStratifiedGroupNorm(2, CHANNELS, 2),
}


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("relu", [True, False])
@pytest.mark.parametrize("name", list(NORMS))
def test_per_sample_norms_compute_the_chain(seed, device, relu, name):
    norm = randomized(NORMS[name]()).double().to(device).eval()
    chain = [norm, nn.ReLU()] if relu else [norm]
    folded = fold_chain(chain, "chain")
    fused = isinstance(norm, RangeStratifiedGroupNorm)
    assert [type(m) for m in folded] == [type(norm)] + ([nn.ReLU] if relu and not fused else [])
    assert folded[0] is not norm
    if fused:
        assert folded[0].relu is relu
    x = torch.randn(2, CHANNELS, 5, 8, dtype=torch.float64, device=device) * 3 + 10
    with torch.no_grad():
        torch.testing.assert_close(folded(x), nn.Sequential(*chain)(x), rtol=1e-12, atol=1e-12)


def test_fusing_leaves_the_norm_alone_and_keeps_a_relu_it_already_has(seed):
    norm = randomized(RangeStratifiedGroupNorm(2, CHANNELS, 2, relu=True)).double()
    folded = fold_chain([norm, nn.ReLU()], "chain")
    assert len(folded) == 1 and folded[0].relu and folded[0] is not norm
    plain = randomized(RangeStratifiedGroupNorm(2, CHANNELS, 2))
    fold_chain([plain, nn.ReLU()], "chain")
    assert not plain.relu  # the original module is not modified
