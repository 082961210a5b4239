// pillar_decorations: the host function shared by the backends and the kernel each backend
// supplies (csrc/decorations.h gives the channels).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <optional>

#include "../grid.h"
#include "bind.h"

namespace polarstream {

// Writes the decorations of point rows[k] (of point k when rows is undefined) to row k of out
// [R, 14 + E] (contiguous). inverse [N] is int64, coords [M, 3] int32, order, offsets and rows
// int64; all contiguous. The kernels read the segments through csrc/segments.h, clamp a rows
// entry into [0, N) and treat an inverse entry outside [0, M) as a dropped point.
using PillarDecorationsKernel = void (*)(const GridSpec& g, const at::Tensor& points,
                                         const at::Tensor& inverse, const at::Tensor& coords,
                                         const at::Tensor& order, const at::Tensor& offsets,
                                         const at::Tensor& rows, at::Tensor& out);

at::Tensor pillar_decorations(PillarDecorationsKernel kernel, const at::Tensor& points,
                              const at::Tensor& inverse, const at::Tensor& coords,
                              const at::Tensor& order, const at::Tensor& offsets, bool polar,
                              c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                              c10::IntArrayRef shape, double azimuth_offset, bool check,
                              const std::optional<at::Tensor>& rows);

}  // namespace polarstream
