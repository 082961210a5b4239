// The CUDA sample of warped_rows, shared with sector_context_rows: the bilinear sample of one
// channel plane of the previous sweep's map at the warped position of a current-frame cell, its
// taps found once by warp_taps (csrc/warp_taps.h) for kWarpChannelGroup channels.
#pragma once

#include <cmath>
#include <cstdint>

#include "../warp_taps.h"

namespace polarstream {

constexpr int kWarpChannelGroup = 8;  // channels of one cell per thread of the warp kernels

// The bilinear sample at the finite taps tp of one (batch, channel) plane of the map with row
// stride mh and column stride mw, width columns.
template <typename scalar_t, typename acc_t>
__device__ inline acc_t tap_sample(const scalar_t* __restrict__ plane, int64_t mh, int64_t mw,
                                   const BilinearTaps<acc_t>& tp, int64_t width) {
  // the taps in the CPU kernel's order (csrc/cpu/warped_rows_cpu.h), with its weights, so that
  // equal taps give equal sums: (row0, col0), (row0, col1), (row1, col0), (row1, col1)
  acc_t acc = acc_t(0);
  const int64_t c1 = tp.col0 + 1;
  const bool in0 = tp.col0 >= 0 && tp.col0 < width, in1 = c1 >= 0 && c1 < width;
  const scalar_t* p0 = plane + tp.row0 * mh;
  const scalar_t* p1 = plane + tp.row1 * mh;
  if (in0) acc += (1 - tp.frow) * (1 - tp.fcol) * static_cast<acc_t>(p0[tp.col0 * mw]);
  if (in1) acc += (1 - tp.frow) * tp.fcol * static_cast<acc_t>(p0[c1 * mw]);
  if (in0) acc += tp.frow * (1 - tp.fcol) * static_cast<acc_t>(p1[tp.col0 * mw]);
  if (in1) acc += tp.frow * tp.fcol * static_cast<acc_t>(p1[c1 * mw]);
  return acc;
}

}  // namespace polarstream
