// The CPU sampling loop of polarstream::warped_rows, shared with sector_context_rows: rows of
// the current frame sampled bilinearly from the previous sweep's polar map at their
// ego-motion-warped positions (see warp_taps).
#pragma once

#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <cmath>
#include <limits>

#include "../warp_taps.h"

namespace polarstream {

// out [B, C, R, W] <- rows row_ids[0 .. R) of the current frame sampled from map [B, C, H, W];
// ego [B, 3] (dx, dy, dyaw) in the op-math type.
template <typename scalar_t>
void sample_warped_rows(const at::Tensor& map, const int64_t* row_ids, int64_t r_n,
                        const at::opmath_type<scalar_t>* e, c10::ArrayRef<double> low,
                        c10::ArrayRef<double> high, double offset, at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t b_n = map.size(0), c_n = map.size(1), h = map.size(2), w = map.size(3);
  const acc_t r0 = low[0], dr = (high[0] - low[0]) / w;
  const acc_t th0 = low[1] + offset, dth = (high[1] - low[1]) / h;
  const scalar_t* m = map.data_ptr<scalar_t>();
  const int64_t mb = map.stride(0), mc = map.stride(1), mh = map.stride(2), mw = map.stride(3);
  scalar_t* o = out.data_ptr<scalar_t>();
  const int64_t ob = out.stride(0), oc = out.stride(1), oh = out.stride(2), ow = out.stride(3);
  // One task per output cell (b, k, col); the taps are shared by its C channels.
  at::parallel_for(0, b_n * r_n * w, 64, [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t col = t % w, k = (t / w) % r_n, b = t / (w * r_n);
      const acc_t* eb = e + 3 * b;
      const BilinearTaps<acc_t> tp =
          warp_taps<acc_t>(wrap_row(row_ids[k], h), col, h, w, r0, dr, th0, dth, eb[0], eb[1],
                           std::cos(eb[2]), std::sin(eb[2]));
      const acc_t wt[4] = {(1 - tp.frow) * (1 - tp.fcol), (1 - tp.frow) * tp.fcol,
                           tp.frow * (1 - tp.fcol), tp.frow * tp.fcol};
      const int64_t tr[4] = {tp.row0, tp.row0, tp.row1, tp.row1};
      const int64_t tc[4] = {tp.col0, tp.col0 + 1, tp.col0, tp.col0 + 1};
      scalar_t* ocell = o + b * ob + k * oh + col * ow;
      for (int64_t c = 0; c < c_n; ++c) {
        acc_t acc = tp.finite ? acc_t(0) : std::numeric_limits<acc_t>::quiet_NaN();
        const scalar_t* mp = m + b * mb + c * mc;
        for (int j = 0; j < 4 && tp.finite; ++j) {
          if (tc[j] >= 0 && tc[j] < w) acc += wt[j] * static_cast<acc_t>(mp[tr[j] * mh + tc[j] * mw]);
        }
        ocell[c * oc] = static_cast<scalar_t>(acc);
      }
    }
  });
}

}  // namespace polarstream
