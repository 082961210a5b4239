// segment_max_concat: the host function shared by the backends and the kernel each supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include "bind.h"

namespace polarstream {

// Rows of feats [N, C] grouped by pillar: pillar p's rows are [offsets[p], offsets[p + 1]), read
// through csrc/segments.h (clamped into [0, N), non-decreasing). The kernel writes out [N, 2C]
// (contiguous): row i is feats[i], then the max of feats over the rows of i's pillar (NaN wins),
// or zeros for a row of no pillar (before offsets[0] or from offsets[M] on). feats and offsets
// are contiguous.
using SegmentMaxConcatKernel = void (*)(const at::Tensor& feats, const at::Tensor& offsets,
                                        const at::Tensor& out);

// out [N, 2C] (module comment above). check: one read-back of the offsets' values (they start at
// 0, never decrease and end at most at N); without it malformed offsets never make a kernel
// read or write out of bounds, but the rows they cover are unspecified.
at::Tensor segment_max_concat(SegmentMaxConcatKernel kernel, const at::Tensor& feats,
                              const at::Tensor& offsets, bool check);

}  // namespace polarstream
