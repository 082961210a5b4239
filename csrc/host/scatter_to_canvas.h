// scatter_to_canvas: the host function shared by the backends and the kernel each backend
// supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>

#include "bind.h"

namespace polarstream {

// Writes row p of feats [M, C] (contiguous) to the cell coords[p] = (batch, row, col) (int32,
// contiguous) of canvas [B, C, H, W] (zeros, contiguous or channels_last); a row whose cell is
// outside the canvas (an unused row of batch -1, or any row when the host did not check) is
// skipped.
using ScatterToCanvasKernel = void (*)(const at::Tensor& feats, const at::Tensor& coords,
                                       at::Tensor& canvas);

at::Tensor scatter_to_canvas(ScatterToCanvasKernel kernel, const at::Tensor& pillar_feats,
                             const at::Tensor& coords, int64_t batch_size, int64_t height,
                             int64_t width, bool channels_last, bool check);

}  // namespace polarstream
