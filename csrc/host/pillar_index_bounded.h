// pillar_index_bounded: the host function shared by the backends and the kernel each backend
// supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <cstdint>
#include <optional>
#include <tuple>

#include "../grid.h"
#include "bind.h"

namespace polarstream {

// (coords [P, 3] int32, inverse [N] int64, counts [P] int32, order [N] int64, offsets [P + 1]
// int64, stats [4] int64), see polarstream/ops/pillar_index_bounded.py.
using BoundedPillarIndexOutputs =
    std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;

// The outputs a kernel fills: every element of every tensor (they are allocated uninitialised).
struct BoundedPillarIndexBuffers {
  at::Tensor coords, inverse, counts, order, offsets, stats;
};

// Assigns the points [N >= 1, 3+] to at most max_pillars (>= 1) pillars of grid g: batch is int64
// and contiguous (entries outside [0, batch_size) drop their point), or undefined (one batch).
// batch_size * rows * cols is at most 2^31 - 1, N at most 2^31 - 1. With drop_non_finite a point
// with a non-finite value in any column is dropped too (GridSpec::row_key). Reads nothing back to
// the host.
using BoundedPillarIndexKernel = void (*)(const at::Tensor& points, const at::Tensor& batch,
                                          const GridSpec& g, int64_t batch_size,
                                          bool drop_non_finite,
                                          const BoundedPillarIndexBuffers& out);

BoundedPillarIndexOutputs pillar_index_bounded(BoundedPillarIndexKernel kernel,
                                               const at::Tensor& points,
                                               const std::optional<at::Tensor>& batch, bool polar,
                                               c10::ArrayRef<double> low,
                                               c10::ArrayRef<double> high, c10::IntArrayRef shape,
                                               double azimuth_offset, int64_t batch_size,
                                               int64_t max_pillars, bool drop_non_finite);

}  // namespace polarstream
