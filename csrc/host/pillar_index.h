// pillar_index: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <cstdint>
#include <optional>
#include <tuple>

#include "../grid.h"
#include "bind.h"

namespace polarstream {

// (coords [M, 3] int32, inverse [N] int64, counts [M] int32, order [P] int64, offsets [M + 1]
// int64), see polarstream/ops/pillar_index.py.
using PillarIndexOutputs = std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;

// Assigns the points [1 <= N < 2^31, 3+] to the pillars of grid g, batch by batch: batch is int64
// and contiguous with entries in [0, batch_size), or undefined (one batch). batch_size, rows and
// cols are at most 2^31 - 1 (so the coords fit int32) and batch_size * rows * cols at most 2^40.
using PillarIndexKernel = PillarIndexOutputs (*)(const at::Tensor& points, const at::Tensor& batch,
                                                 const GridSpec& g, int64_t batch_size);

// Raises unless points is [N, 3+] floating, batch (if given) one integral index per point on the
// points' device, and azimuth_offset 0 for a Cartesian grid.
void check_pillar_index_args(const at::Tensor& points, const std::optional<at::Tensor>& batch,
                             bool polar, double azimuth_offset);

PillarIndexOutputs pillar_index(PillarIndexKernel kernel, const at::Tensor& points,
                                const std::optional<at::Tensor>& batch, bool polar,
                                c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                                c10::IntArrayRef shape, double azimuth_offset);

}  // namespace polarstream
