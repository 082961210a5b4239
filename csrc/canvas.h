// Canvas bounds shared by the CPU and CUDA kernels of scatter_to_canvas.
#pragma once

#include <cstdint>

#include "grid.h"

namespace polarstream {

// Whether the cell q = (batch, row, col) lies in a [batch, C, height, width] canvas.
PS_HOST_DEVICE inline bool cell_inside(const int32_t* q, int64_t batch, int64_t height,
                                       int64_t width) {
  return q[0] >= 0 && q[0] < batch && q[1] >= 0 && q[1] < height && q[2] >= 0 && q[2] < width;
}

}  // namespace polarstream
