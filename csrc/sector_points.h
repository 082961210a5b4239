// One row of polarstream::sector_points, shared by the CPU and CUDA kernels: the products and
// sums of torch's rotation ops (c x - s y, s x + c y, each rounded once: the kernels build
// without contraction).
#pragma once

#include <cstdint>

#include "grid.h"

namespace polarstream {

// Row k of a buffer of `count` points with f columns: xy gets x, y and out the canonical row, both
// NaN throughout past the count.
template <typename scalar_t>
PS_HOST_DEVICE inline void stage_point_row(const scalar_t* row, int64_t f, bool counted,
                                           scalar_t c, scalar_t s, scalar_t nan, scalar_t* xy,
                                           scalar_t* out) {
  if (!counted) {
    xy[0] = xy[1] = nan;
    for (int64_t j = 0; j < f; ++j) out[j] = nan;
    return;
  }
  const scalar_t x = row[0], y = row[1];
  xy[0] = x;
  xy[1] = y;
  const scalar_t cx = c * x, sy = s * y, sx = s * x, cy = c * y;  // torch's four products
  out[0] = cx - sy;
  out[1] = sx + cy;
  for (int64_t j = 2; j < f; ++j) out[j] = row[j];
}

}  // namespace polarstream
