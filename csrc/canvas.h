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

namespace polarstream {

// Where the C values of pillar p go in `out`: element base(p) + k * channel_stride for channel k,
// or nowhere when base(p) < 0. Either row p of an [M, C] tensor (coords == nullptr), or the cell
// coords[p] = (batch, row, col) (int32) of a [batch, C, height, width] canvas with element
// strides (sb, sc, sh, sw), skipped when the cell is outside the canvas.
struct PillarDestination {
  const int32_t* coords;
  int64_t channels, batch, height, width;
  int64_t sb, sc, sh, sw;

  PS_HOST_DEVICE int64_t base(int64_t p) const {
    if (coords == nullptr) return p * channels;
    const int32_t* q = coords + 3 * p;
    if (!cell_inside(q, batch, height, width)) return -1;
    return q[0] * sb + q[1] * sh + q[2] * sw;
  }
  PS_HOST_DEVICE int64_t channel_stride() const { return coords == nullptr ? 1 : sc; }
};

}  // namespace polarstream
