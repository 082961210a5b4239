// CUDA kernel of polarstream::pillar_decorations: pillar means (one thread per pillar, ascending
// point order, float64 like the CPU kernel), then one thread per point writes its row.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../decorations.h"
#include "../host/pillar_decorations.h"
#include "../segments.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
__global__ void pillar_means_kernel(const scalar_t* __restrict__ points, int64_t stride0,
                                    int64_t stride1, const int64_t* __restrict__ order,
                                    const int64_t* __restrict__ offsets, int64_t m,
                                    int64_t total, int64_t n, GridSpec g,
                                    double* __restrict__ mean) {
  PS_CUDA_LOOP(q, m) {
    double s[kPillarStats] = {0, 0, 0, 0, 0};
    const SegmentRange seg = segment_range(offsets, q, total, n);
    const int64_t count = seg.end - seg.begin;
    for (int64_t j = seg.begin; j < seg.end; ++j) {
      const int64_t i = segment_point(order, j, n);
      const scalar_t* p = points + i * stride0;
      const double x = static_cast<double>(p[0]);
      const double y = static_cast<double>(p[stride1]);
      double r, theta;
      polar_of(g, x, y, &r, &theta);
      s[0] += x;
      s[1] += y;
      s[2] += static_cast<double>(p[2 * stride1]);
      s[3] += r;
      s[4] += theta;
    }
    for (int k = 0; k < kPillarStats; ++k) {
      mean[q * kPillarStats + k] = s[k] / static_cast<double>(count > 0 ? count : 1);
    }
  }
}

template <typename scalar_t>
__global__ void point_decorations_kernel(const scalar_t* __restrict__ points, int64_t stride0,
                                         int64_t stride1, int64_t n, int64_t num_extra,
                                         const int64_t* __restrict__ inverse, int64_t m,
                                         const int32_t* __restrict__ coords,
                                         const double* __restrict__ mean, GridSpec g,
                                         const int64_t* __restrict__ rows, int64_t num_rows,
                                         scalar_t* __restrict__ out) {
  const int64_t width = num_extra + 14;
  PS_CUDA_LOOP(k, num_rows) {
    const int64_t i = rows != nullptr ? clamp_to(rows[k], 0, n - 1) : k;
    const scalar_t* p = points + i * stride0;
    scalar_t* row = out + k * width;
    for (int64_t e = 0; e < num_extra; ++e) row[5 + e] = p[(3 + e) * stride1];
    const int64_t q = inverse[i];
    const bool valid = is_pillar(q, m);
    write_decorations<scalar_t>(g, static_cast<double>(p[0]), static_cast<double>(p[stride1]),
                                static_cast<double>(p[2 * stride1]),
                                valid ? mean + q * kPillarStats : nullptr,
                                valid ? coords[3 * q + 1] : 0, valid ? coords[3 * q + 2] : 0, row,
                                row + 5 + num_extra);
  }
}

void pillar_decorations_cuda(const GridSpec& g, const at::Tensor& points,
                             const at::Tensor& inverse, const at::Tensor& coords,
                             const at::Tensor& order, const at::Tensor& offsets,
                             const at::Tensor& rows, at::Tensor& out) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const int64_t n = points.size(0);
  const int64_t m = coords.size(0);
  const int64_t num_rows = out.size(0);
  if (n == 0 || num_rows == 0) return;
  at::Tensor mean = at::empty({m, kPillarStats}, points.options().dtype(at::kDouble));
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, points.scalar_type(),
                                  "pillar_decorations", [&] {
    if (m > 0) {
      pillar_means_kernel<scalar_t><<<blocks_for(m), kThreads, 0, stream>>>(
          points.data_ptr<scalar_t>(), points.stride(0), points.stride(1),
          order.data_ptr<int64_t>(), offsets.data_ptr<int64_t>(), m, order.size(0), n, g,
          mean.data_ptr<double>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    }
    point_decorations_kernel<scalar_t><<<blocks_for(num_rows), kThreads, 0, stream>>>(
        points.data_ptr<scalar_t>(), points.stride(0), points.stride(1), n, points.size(1) - 3,
        inverse.data_ptr<int64_t>(), m, coords.data_ptr<int32_t>(), mean.data_ptr<double>(), g,
        rows.defined() ? rows.data_ptr<int64_t>() : nullptr, num_rows, out.data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("pillar_decorations", with_kernel<pillar_decorations, pillar_decorations_cuda>);
}

}  // namespace polarstream
