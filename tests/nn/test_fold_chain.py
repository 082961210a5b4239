"""fold_chain's per-sample norms: group norms are kept as they are, instance norms become
InferenceInstanceNorm2d (a batch of one normalised as a batch), and a range-stratified group norm
fuses the ReLU after it; all compute what the chain computes."""

import pytest
import torch
from torch import nn

from devices import DEVICES
from polarstream.nn import RangeStratifiedGroupNorm
from polarstream.nn.fold_chain import fold_chain
from polarstream.nn.instance_norm import InferenceInstanceNorm2d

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
    kind = InferenceInstanceNorm2d if isinstance(norm, nn.InstanceNorm2d) else type(norm)
    assert [type(m) for m in folded] == [kind] + ([nn.ReLU] if relu and not fused else [])
    assert folded[0] is not norm
    if fused:
        assert folded[0].relu is relu
    for batch in (2, 1):  # a batch of one takes the instance norm's batch form
        x = torch.randn(batch, CHANNELS, 5, 8, dtype=torch.float64, device=device) * 3 + 10
        with torch.no_grad():
            torch.testing.assert_close(folded(x), nn.Sequential(*chain)(x), rtol=1e-12,
                                       atol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.bfloat16])
@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("affine", [True, False])
def test_the_instance_norms_batch_form_equals_torchs_instance_norm(seed, device, dtype,
                                                                   channels_last, affine):
    """A batch of one through F.batch_norm's batch statistics: torch's instance norm's values,
    in the input's memory format; other batches and one-value planes take the instance norm
    itself (which refuses the latter in training form, as the batch norm would)."""
    norm = randomized(nn.InstanceNorm2d(CHANNELS, affine=affine)).to(device, dtype)
    form = InferenceInstanceNorm2d(norm)
    layout = torch.channels_last if channels_last else torch.contiguous_format
    tolerance = {torch.float64: 1e-12, torch.float32: 1e-5, torch.bfloat16: 2e-2}[dtype]
    for shape in ((1, CHANNELS, 7, 33), (3, CHANNELS, 4, 9)):
        x = (torch.randn(shape, dtype=torch.float64, device=device) * 2 + 5).to(dtype)
        x = x.contiguous(memory_format=layout)
        with torch.no_grad():
            got, want = form(x), norm(x)
        assert got.dtype == dtype
        if shape[0] == 1:  # the batch form keeps the layout (no copy to contiguous and back)
            assert got.is_contiguous(memory_format=layout)
        torch.testing.assert_close(got, want, rtol=tolerance, atol=tolerance)
    with pytest.raises((ValueError, RuntimeError)):
        form(torch.randn(1, CHANNELS, 1, 1, device=device, dtype=dtype))


def test_the_instance_norms_inference_form_refuses_running_statistics():
    with pytest.raises(TypeError, match="without running statistics"):
        InferenceInstanceNorm2d(nn.InstanceNorm2d(CHANNELS, track_running_stats=True))


def test_fusing_leaves_the_norm_alone_and_keeps_a_relu_it_already_has(seed):
    norm = randomized(RangeStratifiedGroupNorm(2, CHANNELS, 2, relu=True)).double()
    folded = fold_chain([norm, nn.ReLU()], "chain")
    assert len(folded) == 1 and folded[0].relu and folded[0] is not norm
    plain = randomized(RangeStratifiedGroupNorm(2, CHANNELS, 2))
    fold_chain([plain, nn.ReLU()], "chain")
    assert not plain.relu  # the original module is not modified
