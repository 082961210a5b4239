// CUDA kernel of polarstream::point_labels: one thread per point finds its cell (its pillar's,
// else the clamped cell of its x, y) and the argmax of the K logits there, which took about 25
// ATen launches. The cell arithmetic is ATen's on the GPU step for step, in float64 with the
// same libdevice functions and no contraction (a division by a host scalar is ATen's product
// with the reciprocal), so a point on a cell boundary falls where the ATen sequence puts it.
// The argmax keeps the first maximum, and a NaN wins, as torch.argmax.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include <cmath>

#include "../host/point_labels.h"
#include "../segments.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

template <typename logit_t>
struct LogitsAt {  // logits [B, K, H, W] with their strides
  const logit_t* data;
  int64_t samples, classes, sb, sk, sh, sw;
};

__device__ __forceinline__ double finite_or_zero(double v) { return isfinite(v) ? v : 0.0; }

// floor(value) clamped into [0, last], as floor().clamp(0, last).long().
__device__ __forceinline__ int64_t clamped_cell(double value, int64_t last) {
  const double f = floor(value);
  const double high = static_cast<double>(last);
  return static_cast<int64_t>(f < 0.0 ? 0.0 : (f > high ? high : f));
}

template <typename point_t, typename coord_t, typename logit_t>
__global__ void point_labels_kernel(const point_t* __restrict__ points, int64_t point_stride,
                                    int64_t column_stride, int64_t count,
                                    const int64_t* __restrict__ inverse,
                                    const coord_t* __restrict__ coords, int64_t pillars,
                                    LogitsAt<logit_t> logits, const int64_t* __restrict__ batch,
                                    GridSpec g, double inv_u, double inv_v,
                                    int64_t* __restrict__ out) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= count) return;
  const int64_t q = inverse[i];
  int64_t row, col;
  if (is_pillar(q, pillars)) {
    row = clamp_to(static_cast<int64_t>(coords[3 * q + 1]), 0, g.rows - 1);
    col = clamp_to(static_cast<int64_t>(coords[3 * q + 2]), 0, g.cols - 1);
  } else {
    const double x = finite_or_zero(static_cast<double>(points[i * point_stride]));
    const double y = finite_or_zero(static_cast<double>(points[i * point_stride + column_stride]));
    double u, v;
    if (g.polar) {
      u = ((::atan2(y, x) - g.azimuth_offset) - g.low[1]) * inv_v;
      v = (::hypot(x, y) - g.low[0]) * inv_u;
    } else {
      u = (y - g.low[1]) * inv_v;
      v = (x - g.low[0]) * inv_u;
    }
    row = clamped_cell(u, g.rows - 1);
    col = clamped_cell(v, g.cols - 1);
  }
  const int64_t b = batch == nullptr ? 0 : clamp_to(batch[i], 0, logits.samples - 1);
  const logit_t* cell = logits.data + b * logits.sb + row * logits.sh + col * logits.sw;
  using acc_t = at::opmath_type<logit_t>;
  acc_t best = static_cast<acc_t>(cell[0]);
  int64_t label = 0;
  for (int64_t k = 1; k < logits.classes && !isnan(best); ++k) {
    const acc_t value = static_cast<acc_t>(cell[k * logits.sk]);
    if (isnan(value) || value > best) {
      best = value;
      label = k;
    }
  }
  out[i] = label + 1;
}

void point_labels_cuda(const at::Tensor& points, const at::Tensor& inverse,
                       const at::Tensor& coords, const at::Tensor& logits,
                       const at::Tensor& batch, const GridSpec& g, at::Tensor& out) {
  const int64_t count = points.size(0);
  // ATen divides by a host scalar as the product with its reciprocal on the GPU
  const double inv_u = 1.0 / g.cell[0], inv_v = 1.0 / g.cell[1];
  const auto points_type = points.scalar_type(), logits_type = logits.scalar_type();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, points_type, "point_labels", [&] {
    using point_t = scalar_t;
    AT_DISPATCH_INDEX_TYPES(coords.scalar_type(), "point_labels", [&] {
      using coord_t = index_t;
      AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, logits_type, "point_labels", [&] {
        const LogitsAt<scalar_t> view{logits.data_ptr<scalar_t>(), logits.size(0), logits.size(1),
                                      logits.stride(0), logits.stride(1), logits.stride(2),
                                      logits.stride(3)};
        point_labels_kernel<point_t, coord_t, scalar_t>
            <<<blocks_for(count), kThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(
                points.data_ptr<point_t>(), points.stride(0), points.stride(1), count,
                inverse.data_ptr<int64_t>(), coords.data_ptr<coord_t>(), coords.size(0), view,
                batch.defined() ? batch.data_ptr<int64_t>() : nullptr, g, inv_u, inv_v,
                out.data_ptr<int64_t>());
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
    });
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("point_labels", with_kernel<point_labels, point_labels_cuda>);
}

}  // namespace polarstream
