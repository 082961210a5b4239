// point_labels: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <optional>

#include "../grid.h"
#include "bind.h"

namespace polarstream {

// Writes out [N] int64: 1 + the argmax over the K classes of logits [B, K, rows, cols] at each
// point's cell, in sample batch[i] (batch: undefined for all 0, else [N] int64 contiguous). A
// point of a pillar (0 <= inverse[i] < P, inverse [N] int64 contiguous) takes the pillar's cell,
// (row, col) = coords[inverse[i], 1:] (coords [P, 3] int32 / int64 contiguous); any other point
// the cell its x, y (non-finite read as 0) fall in on grid g, clamped into the grid. N > 0.
using PointLabelsKernel = void (*)(const at::Tensor& points, const at::Tensor& inverse,
                                   const at::Tensor& coords, const at::Tensor& logits,
                                   const at::Tensor& batch, const GridSpec& g, at::Tensor& out);

at::Tensor point_labels(PointLabelsKernel kernel, const at::Tensor& points,
                        const at::Tensor& inverse, const at::Tensor& coords,
                        const at::Tensor& logits, const std::optional<at::Tensor>& batch,
                        bool polar, c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                        c10::IntArrayRef shape, double azimuth_offset);

}  // namespace polarstream
