// CPU kernel of polarstream::warped_rows_backward: scatters the gradient of the sampled rows back
// onto the previous sweep's map with the bilinear weights of the forward pass.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <vector>

#include "../host/warped_rows_backward.h"
#include "../warp_taps.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void warped_rows_backward_kernel(const at::Tensor& grad, const at::Tensor& rows,
                                 const at::Tensor& ego, c10::ArrayRef<double> low,
                                 c10::ArrayRef<double> high, double offset, at::Tensor& acc_map) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t b_n = grad.size(0), c_n = grad.size(1), r_n = grad.size(2), w = grad.size(3);
  const int64_t h = acc_map.size(2);
  const acc_t r0 = low[0], dr = (high[0] - low[0]) / w;
  const acc_t th0 = low[1] + offset, dth = (high[1] - low[1]) / h;
  const int64_t* row_ids = rows.data_ptr<int64_t>();
  const acc_t* e = ego.data_ptr<acc_t>();
  const scalar_t* g = grad.data_ptr<scalar_t>();
  const int64_t gb = grad.stride(0), gc = grad.stride(1), gh = grad.stride(2), gw = grad.stride(3);
  acc_t* a = acc_map.data_ptr<acc_t>();  // contiguous [B, C, H, W]
  // Each (b, c) plane is written by one task only, so the accumulation is race free.
  at::parallel_for(0, b_n * c_n, 1, [&](int64_t begin, int64_t end) {
    std::vector<BilinearTaps<acc_t>> taps(r_n * w);
    int64_t taps_batch = -1;
    for (int64_t t = begin; t < end; ++t) {
      const int64_t c = t % c_n, b = t / c_n;
      if (b != taps_batch) {
        const acc_t* eb = e + 3 * b;
        const acc_t cy = std::cos(eb[2]), sy = std::sin(eb[2]);
        for (int64_t k = 0; k < r_n; ++k)
          for (int64_t col = 0; col < w; ++col)
            taps[k * w + col] = warp_taps<acc_t>(wrap_row(row_ids[k], h), col, h, w, r0, dr, th0,
                                                 dth, eb[0], eb[1], cy, sy);
        taps_batch = b;
      }
      acc_t* plane = a + (b * c_n + c) * h * w;
      for (int64_t k = 0; k < r_n; ++k) {
        for (int64_t col = 0; col < w; ++col) {
          const BilinearTaps<acc_t>& tp = taps[k * w + col];
          const acc_t gv = static_cast<acc_t>(g[b * gb + c * gc + k * gh + col * gw]);
          if (!tp.finite) continue;
          const int64_t c1 = tp.col0 + 1;
          if (tp.col0 >= 0 && tp.col0 < w) {
            plane[tp.row0 * w + tp.col0] += gv * (1 - tp.frow) * (1 - tp.fcol);
            plane[tp.row1 * w + tp.col0] += gv * tp.frow * (1 - tp.fcol);
          }
          if (c1 >= 0 && c1 < w) {
            plane[tp.row0 * w + c1] += gv * (1 - tp.frow) * tp.fcol;
            plane[tp.row1 * w + c1] += gv * tp.frow * tp.fcol;
          }
        }
      }
    }
  });
}

void warped_rows_backward_cpu(const at::Tensor& grad, const at::Tensor& rows,
                              const at::Tensor& ego, c10::ArrayRef<double> low,
                              c10::ArrayRef<double> high, double azimuth_offset,
                              at::Tensor& acc_map) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, grad.scalar_type(), "warped_rows_backward", [&] {
    warped_rows_backward_kernel<scalar_t>(grad, rows, ego, low, high, azimuth_offset, acc_map);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("warped_rows_backward", with_kernel<warped_rows_backward, warped_rows_backward_cpu>);
}

}  // namespace polarstream
