"""``heatmap_top_k``: the best (class, cell) entries of a heat map, scored and sorted."""

from typing import NamedTuple

import torch

from polarstream.ops._library import ops


class TopCells(NamedTuple):
    """scores [B, k] (the heat map's dtype) and index [B, k] int64 (flat ``class * H * W +
    cell``), per sample in descending order of score."""

    scores: torch.Tensor
    index: torch.Tensor


def heatmap_top_k(heatmap: torch.Tensor, k: int) -> TopCells:
    """The ``k`` largest ``sigmoid(heatmap[b])`` of each sample of ``heatmap [B, C, H, W]``
    (logits, any floating dtype) over its flattened ``C * H * W`` entries, ``0 <= k <= C * H *
    W``: what ``torch.sigmoid(heatmap).reshape(B, -1).topk(k, dim=1)`` returns.

    On a GPU a float32 map of at most 8192 entries a sample (a sector of n >= 32 on the paper's
    grid) and k <= 2048 takes one launch of one block a sample; equal scores then come by
    ascending index and NaN ranks above every number, as in torch.topk. Larger maps (where
    torch.topk's many blocks a sample are faster: benchmarks/RESULTS.md), larger k and the other
    dtypes, and the CPU, run torch.sigmoid and torch.topk themselves (the order of equal scores
    is theirs).
    """
    return TopCells(*ops.heatmap_top_k(heatmap, int(k)))


@torch.library.register_fake("polarstream::heatmap_top_k")
def _(heatmap, k):
    torch._check(heatmap.dim() == 4, lambda: "heatmap must be [B, C, H, W]")
    batch = heatmap.shape[0]
    return heatmap.new_empty((batch, k)), heatmap.new_empty((batch, k), dtype=torch.int64)
