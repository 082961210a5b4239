// sector_points: the host function shared by the backends and the kernel each supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include <tuple>

#include "bind.h"

namespace polarstream {

// points [P, F] (float32 / float64, contiguous), count and sector (one int64 each), rotations
// [S, K >= 2] float64 (contiguous). The kernel clamps count into [0, P] and sector into [0, S)
// and writes xy [P, 2] and canonical [P, F] (module comment of the host file).
using SectorPointsKernel = void (*)(const at::Tensor& points, const at::Tensor& count,
                                    const at::Tensor& sector, const at::Tensor& rotations,
                                    const at::Tensor& canonical, const at::Tensor& xy);

// (canonical [P, F], xy [P, 2]) of a sector's point buffer: rows from count on are NaN in both;
// xy holds the other rows' x, y as given (the sweep frame), canonical their x, y rotated by
// (c, s) = rotations[sector, 0:2] cast to the points' dtype (c x - s y, s x + c y: the products
// and sums of torch's ops, rounded alike) and their other columns as given (non-finite values
// stay: the pillar net drops their rows, and their points still get labels). No read-back.
std::tuple<at::Tensor, at::Tensor> sector_points(SectorPointsKernel kernel,
                                                 const at::Tensor& points,
                                                 const at::Tensor& count,
                                                 const at::Tensor& sector,
                                                 const at::Tensor& rotations);

}  // namespace polarstream
