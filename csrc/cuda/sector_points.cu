// CUDA kernel of polarstream::sector_points: one thread per row, the count, sector and rotation
// read on the device (the host reads nothing back); products and sums rounded as torch's ops
// round them (no contraction: the extension builds with --fmad=false).
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include <limits>

#include "../host/sector_points.h"
#include "../segments.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
__global__ void sector_points_kernel(const scalar_t* __restrict__ points, int64_t n, int64_t f,
                                     const int64_t* __restrict__ count_in,
                                     const int64_t* __restrict__ sector_in,
                                     const double* __restrict__ rotations, int64_t num_sectors,
                                     int64_t rotation_stride, scalar_t* __restrict__ canonical,
                                     scalar_t* __restrict__ xy) {
  const int64_t count = clamp_to(*count_in, 0, n);
  const int64_t sector = clamp_to(*sector_in, 0, num_sectors - 1);
  const scalar_t c = static_cast<scalar_t>(rotations[sector * rotation_stride]);
  const scalar_t s = static_cast<scalar_t>(rotations[sector * rotation_stride + 1]);
  const scalar_t nan = std::numeric_limits<scalar_t>::quiet_NaN();
  PS_CUDA_LOOP(k, n) {
    const scalar_t* row = points + k * f;
    scalar_t* dst = canonical + k * f;
    if (k >= count) {
      xy[2 * k] = xy[2 * k + 1] = nan;
      for (int64_t j = 0; j < f; ++j) dst[j] = nan;
      continue;
    }
    const scalar_t x = row[0], y = row[1];
    xy[2 * k] = x;
    xy[2 * k + 1] = y;
    const scalar_t cx = c * x, sy = s * y, sx = s * x, cy = c * y;  // torch's four products
    const scalar_t rx = cx - sy, ry = sx + cy;
    bool finite = isfinite(rx) && isfinite(ry);
    for (int64_t j = 2; j < f; ++j) finite = finite && isfinite(row[j]);
    dst[0] = finite ? rx : nan;
    dst[1] = finite ? ry : nan;
    for (int64_t j = 2; j < f; ++j) dst[j] = finite ? row[j] : nan;
  }
}

void sector_points_cuda(const at::Tensor& points, const at::Tensor& count,
                        const at::Tensor& sector, const at::Tensor& rotations,
                        const at::Tensor& canonical, const at::Tensor& xy) {
  const int64_t n = points.size(0);
  AT_DISPATCH_FLOATING_TYPES(points.scalar_type(), "sector_points", [&] {
    sector_points_kernel<scalar_t><<<blocks_for(n), kThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(
        points.data_ptr<scalar_t>(), n, points.size(1), count.data_ptr<int64_t>(),
        sector.data_ptr<int64_t>(), rotations.data_ptr<double>(), rotations.size(0),
        rotations.size(1), canonical.data_ptr<scalar_t>(), xy.data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("sector_points", with_kernel<sector_points, sector_points_cuda>);
}

}  // namespace polarstream
