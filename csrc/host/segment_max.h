// segment_max, segment_max_values and segment_max_to_canvas: the host functions shared by the
// backends and the kernel each backend supplies (one kernel serves the three ops).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include <cstdint>
#include <tuple>

#include "../canvas.h"
#include "bind.h"

namespace polarstream {

// Per pillar p and channel k: the max of feats[order[j], k] over the pillar's points j in
// [offsets[p], offsets[p + 1]) goes to out at dest (0 for an empty pillar; NaN wins), and, when
// argmax is defined ([M, C], contiguous), argmax[p, k] = the lowest such point index (-1 for an
// empty pillar). feats, order and offsets are contiguous; the kernel reads the segments through
// csrc/segments.h. An undefined order (segment_max_to_canvas only) means the rows are grouped by
// pillar already: point j is row j.
using SegmentMaxKernel = void (*)(const at::Tensor& feats, const at::Tensor& order,
                                  const at::Tensor& offsets, const at::Tensor& out,
                                  const PillarDestination& dest, const at::Tensor& argmax);

// out [M, C] and argmax [M, C].
std::tuple<at::Tensor, at::Tensor> segment_max(SegmentMaxKernel kernel, const at::Tensor& feats,
                                               const at::Tensor& order, const at::Tensor& offsets,
                                               bool check);

// out [M, C] alone: the argmax is neither computed nor written.
at::Tensor segment_max_values(SegmentMaxKernel kernel, const at::Tensor& feats,
                              const at::Tensor& order, const at::Tensor& offsets, bool check);

// The pillar maxima written straight into the cells coords[p] of a zero canvas
// [batch_size, C, height, width] (contiguous or channels_last): segment_max then
// scatter_to_canvas in one pass, without the [M, C] features. With no order, pillar p owns the
// rows [offsets[p], offsets[p + 1]) of feats.
at::Tensor segment_max_to_canvas(SegmentMaxKernel kernel, const at::Tensor& feats,
                                 const c10::optional<at::Tensor>& order, const at::Tensor& offsets,
                                 const at::Tensor& coords, int64_t batch_size, int64_t height,
                                 int64_t width, bool channels_last, bool check);

}  // namespace polarstream
