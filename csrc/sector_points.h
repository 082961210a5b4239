// One row of polarstream::sector_points, shared by the CPU and CUDA kernels: the product and
// sum of torch's rotation ops (c x - s y, s x + c y, each rounded once: the kernels build without
// contraction) and its drop of rows with a non-finite value (x * 0 == 0 exactly when x is finite).
#pragma once

#include <cstdint>

#include "grid.h"

namespace polarstream {

// Row k of a buffer of `count` points with f columns: xy gets x, y (NaN past the count), out
// the canonical row (NaN throughout past the count or when any value is not finite).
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
  const scalar_t rx = cx - sy, ry = sx + cy;
  const scalar_t zero = scalar_t(0);
  bool finite = rx * zero == zero && ry * zero == zero;
  for (int64_t j = 2; j < f; ++j) finite = finite && row[j] * zero == zero;
  out[0] = finite ? rx : nan;
  out[1] = finite ? ry : nan;
  for (int64_t j = 2; j < f; ++j) out[j] = finite ? row[j] : nan;
}

}  // namespace polarstream
