// Shared by the CPU and CUDA kernels of warped_rows and its backward: the bilinear sampling
// position of a current-frame cell in the previous sweep's polar map.
#pragma once

#include <c10/macros/Macros.h>

#include <cmath>
#include <cstdint>

namespace polarstream {

// The four bilinear taps of one sample: rows row0, row1 (already wrapped into [0, H)), columns
// col0, col0 + 1 (either may lie outside [0, W): such a tap reads zero), and the fractions.
// finite is false when the motion is not finite (NaN or inf in ego); the sample is then NaN.
template <typename acc_t>
struct BilinearTaps {
  int64_t row0, row1, col0;
  acc_t frow, fcol;
  bool finite;
};

// Where cell (row, col) of the current frame lies in the previous frame's map.
//
// Cell centres: azimuth theta = th0 + offset + (row + 0.5) * dth, range rho = r0 + (col + 0.5) * dr.
// The point p = rho (cos theta, sin theta) moves to p' = R(dyaw) p + (dx, dy). Expressed in the
// frame rotated by theta, p' is q = rho (cos dyaw, sin dyaw) + R(-theta) (dx, dy); its angle
// delta = atan2(q) is the azimuth change and |q| the new range. The previous-frame row coordinate is
// row + delta / dth (rows wrap with period H), the column coordinate col + (|q| - rho) / dr. This
// keeps identity motion exact and a rotation by whole rows a whole-row shift.
template <typename acc_t>
C10_HOST_DEVICE inline BilinearTaps<acc_t> warp_taps(int64_t row, int64_t col, int64_t height,
                                                     int64_t width, acc_t r0, acc_t dr, acc_t th0, acc_t dth,
                                                     acc_t dx, acc_t dy, acc_t cos_yaw,
                                                     acc_t sin_yaw) {
  const acc_t theta = th0 + (static_cast<acc_t>(row) + acc_t(0.5)) * dth;
  const acc_t rho = r0 + (static_cast<acc_t>(col) + acc_t(0.5)) * dr;
  const acc_t ct = std::cos(theta), st = std::sin(theta);
  const acc_t qx = rho * cos_yaw + (dx * ct + dy * st);
  const acc_t qy = rho * sin_yaw + (dy * ct - dx * st);
  const acc_t u = static_cast<acc_t>(row) + std::atan2(qy, qx) / dth;
  const acc_t v = static_cast<acc_t>(col) + (std::sqrt(qx * qx + qy * qy) - rho) / dr;
  BilinearTaps<acc_t> taps;
  taps.finite = u - u == acc_t(0) && v - v == acc_t(0);  // false for NaN and inf
  if (!taps.finite) {
    taps.row0 = taps.row1 = taps.col0 = 0;
    taps.frow = taps.fcol = acc_t(0);
    return taps;
  }
  // Far outside the range axis every tap reads zero; clamping keeps the integer cast defined.
  const acc_t vc = v < acc_t(-2) ? acc_t(-2) : (v > acc_t(width + 1) ? acc_t(width + 1) : v);
  const acc_t fu = std::floor(u), fv = std::floor(vc);
  int64_t r = static_cast<int64_t>(fu) % height;
  if (r < 0) r += height;
  taps.row0 = r;
  taps.row1 = r + 1 == height ? 0 : r + 1;
  taps.col0 = static_cast<int64_t>(fv);
  taps.frow = u - fu;
  taps.fcol = vc - fv;
  return taps;
}

// Wraps a row index of the current frame into [0, height).
C10_HOST_DEVICE inline int64_t wrap_row(int64_t row, int64_t height) {
  const int64_t r = row % height;
  return r < 0 ? r + height : r;
}

}  // namespace polarstream
