"""Device tensors queued for one copy per dtype to pinned host memory (the static mode's results).

:func:`pack_by_dtype` concatenates tensors into one flat buffer per dtype; the static mode calls
it inside its step, so that on a GPU the packing is part of the captured graph. :class:`HostPack`
then queues one non-blocking copy per buffer and gives the tensors back on the host.
"""

from typing import Dict, NamedTuple, Sequence, Tuple

import torch


class Packed(NamedTuple):
    """``buffers``: one flat tensor per dtype (first-seen order); ``layout``: per packed tensor
    (dtype, shape, numel), in the order given."""

    buffers: Dict[torch.dtype, torch.Tensor]
    layout: Tuple[Tuple[torch.dtype, torch.Size, int], ...]


def pack_by_dtype(tensors: Sequence[torch.Tensor]) -> Packed:
    """``tensors`` flattened and concatenated into one buffer per dtype (a ``cat`` each)."""
    layout = tuple((t.dtype, t.shape, t.numel()) for t in tensors)
    buffers = {dtype: torch.cat([t.reshape(-1) for t in tensors if t.dtype == dtype])
               for dtype in dict.fromkeys(t.dtype for t in tensors)}
    return Packed(buffers, layout)


class HostPack:
    """The buffers of ``packed`` queued for a copy to host memory (pinned when they are on a GPU;
    one non-blocking copy each, on the current stream; not waited for). ``unpack()``, once the
    copies are done, gives host tensors with the shapes and order of the packed tensors."""

    def __init__(self, packed: Packed):
        self._layout = packed.layout
        self._host = {}
        for dtype, buffer in packed.buffers.items():
            host = torch.empty(buffer.shape, dtype=dtype, pin_memory=buffer.is_cuda)
            self._host[dtype] = host.copy_(buffer, non_blocking=True)

    def nbytes(self) -> int:
        """Bytes of the host copy."""
        return sum(t.numel() * t.element_size() for t in self._host.values())

    def unpack(self) -> Tuple[torch.Tensor, ...]:
        offsets = dict.fromkeys(self._host, 0)
        out = []
        for dtype, shape, numel in self._layout:
            start = offsets[dtype]
            out.append(self._host[dtype][start:start + numel].view(shape))
            offsets[dtype] = start + numel
        return tuple(out)
