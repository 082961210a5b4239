// segment_sum: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include "bind.h"

namespace polarstream {

// Per pillar p: out[p] = the sum of feats[order[j]] over j in [offsets[p], offsets[p + 1]), in
// ascending j and the op-math type. feats, order and offsets are contiguous, as is out [M, C];
// the kernel reads the segments through csrc/segments.h.
using SegmentSumKernel = void (*)(const at::Tensor& feats, const at::Tensor& order,
                                  const at::Tensor& offsets, at::Tensor& out);

at::Tensor segment_sum(SegmentSumKernel kernel, const at::Tensor& feats, const at::Tensor& order,
                       const at::Tensor& offsets, bool check);

}  // namespace polarstream
