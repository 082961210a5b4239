"""The PolarStream network's per-sector inference written with plain PyTorch ops only.

Used by ``benchmarks/bench_model.py`` as the baseline that the native ops are timed against. It
reads the weights of a :class:`~polarstream.models.PolarStreamModel` (no training of its own) and
replaces every native op: pillarization by ``torch.unique`` + ``scatter_reduce``, context padding
by ``torch.cat`` + ``F.pad`` with plain bilinear indexing for the warped rows, range-stratified
convs and norms by Python loops over the strata, the decoding by sigmoid, top-k and the box
arithmetic in torch operations, and the stateful NMS by a Python greedy loop over a vectorised
rotated IoU written in torch.
"""

from plain_pytorch.network import PlainPolarStream, PlainSectorOutput

__all__ = ["PlainPolarStream", "PlainSectorOutput"]
