// segment_max: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include <tuple>

#include "bind.h"

namespace polarstream {

// Per pillar p and channel k: out[p, k] = the max of feats[order[j], k] over the pillar's points
// j in [offsets[p], offsets[p + 1]) and argmax[p, k] = the lowest such point index (0 and -1 for
// an empty pillar; NaN wins). feats, order and offsets are contiguous, as are out [M, C] and
// argmax [M, C]; the kernel reads the segments through csrc/segments.h.
using SegmentMaxKernel = void (*)(const at::Tensor& feats, const at::Tensor& order,
                                  const at::Tensor& offsets, at::Tensor& out, at::Tensor& argmax);

std::tuple<at::Tensor, at::Tensor> segment_max(SegmentMaxKernel kernel, const at::Tensor& feats,
                                               const at::Tensor& order, const at::Tensor& offsets,
                                               bool check);

}  // namespace polarstream
