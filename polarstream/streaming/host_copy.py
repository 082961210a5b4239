"""Device tensors queued for one copy to pinned host memory (the static mode's results).

:func:`pack_bytes` concatenates the bytes of tensors of any dtypes into one buffer; the static
mode calls it inside its step, so that on a GPU the packing is part of the captured graph.
:class:`HostPack` then queues one non-blocking copy of that buffer and gives the tensors back on
the host.
"""

from typing import NamedTuple, Sequence, Tuple

import torch


class Packed(NamedTuple):
    """``buffer``: the bytes of the packed tensors, widest dtype first (so that each one starts
    at a multiple of its element size); ``layout``: per packed tensor, in the order given,
    (dtype, shape, numel, byte offset)."""

    buffer: torch.Tensor
    layout: Tuple[Tuple[torch.dtype, torch.Size, int, int], ...]


def pack_bytes(tensors: Sequence[torch.Tensor]) -> Packed:
    """The bytes of ``tensors`` (at least one; flattened) in one ``uint8`` buffer (one ``cat``)."""
    order = sorted(range(len(tensors)), key=lambda i: -tensors[i].element_size())
    offsets, offset = [0] * len(tensors), 0
    for i in order:
        offsets[i] = offset
        offset += tensors[i].numel() * tensors[i].element_size()
    parts = [tensors[i].contiguous().view(-1).view(torch.uint8) for i in order
             if tensors[i].numel() > 0]  # (an empty tensor may have no unit stride to view)
    buffer = torch.cat(parts) if parts else tensors[0].new_empty(0, dtype=torch.uint8)
    layout = tuple((t.dtype, t.shape, t.numel(), start) for t, start in zip(tensors, offsets))
    return Packed(buffer, layout)


class HostPack:
    """The buffer of ``packed`` queued for a copy to host memory (pinned when it is on a GPU; one
    non-blocking copy on the current stream; not waited for). ``unpack()``, once the copy is
    done, gives host tensors with the shapes, dtypes and order of the packed tensors."""

    def __init__(self, packed: Packed):
        self._layout = packed.layout
        buffer = packed.buffer
        host = torch.empty(buffer.shape, dtype=buffer.dtype, pin_memory=buffer.is_cuda)
        self._host = host.copy_(buffer, non_blocking=True)

    def nbytes(self) -> int:
        """Bytes of the host copy."""
        return self._host.numel()

    def unpack(self) -> Tuple[torch.Tensor, ...]:
        return tuple(self._host[start:start + numel * dtype.itemsize].view(dtype).view(shape)
                     for dtype, shape, numel, start in self._layout)
