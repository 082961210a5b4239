// warped_rows_backward: the host function shared by the backends and the kernel each backend
// supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include "bind.h"

namespace polarstream {

// Adds to acc_map [B, C, H, W] (zeros, contiguous, float64 for float64 grad, else float32) the
// gradient grad [B, C, R, W] (not empty) of warped_rows spread with the forward's bilinear
// weights. rows is int64 and contiguous, ego [B, 3] contiguous in acc_map's dtype.
using WarpedRowsBackwardKernel = void (*)(const at::Tensor& grad, const at::Tensor& rows,
                                          const at::Tensor& ego, c10::ArrayRef<double> low,
                                          c10::ArrayRef<double> high, double azimuth_offset,
                                          at::Tensor& acc_map);

at::Tensor warped_rows_backward(WarpedRowsBackwardKernel kernel, const at::Tensor& grad,
                                const at::Tensor& rows, const at::Tensor& ego,
                                c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                                double azimuth_offset, int64_t height);

}  // namespace polarstream
