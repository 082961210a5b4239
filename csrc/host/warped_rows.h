// warped_rows: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include "bind.h"

namespace polarstream {

// Writes to out [B, C, R, W] (prev_map's memory format, not empty) row rows[k] of the current
// frame sampled from prev_map [B, C, H >= 1, W] at its ego-motion-warped position (see warp_taps
// in csrc/warp_taps.h). rows is int64 and contiguous, ego [B, 3] contiguous in the op-math type.
using WarpedRowsKernel = void (*)(const at::Tensor& prev_map, const at::Tensor& rows,
                                  const at::Tensor& ego, c10::ArrayRef<double> low,
                                  c10::ArrayRef<double> high, double azimuth_offset,
                                  at::Tensor& out);

at::Tensor warped_rows(WarpedRowsKernel kernel, const at::Tensor& prev_map, const at::Tensor& rows,
                       const at::Tensor& ego, c10::ArrayRef<double> low,
                       c10::ArrayRef<double> high, double azimuth_offset);

}  // namespace polarstream
