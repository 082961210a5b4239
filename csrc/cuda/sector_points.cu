// CUDA kernel of polarstream::sector_points: one thread per row, the count, sector and rotation
// read on the device (the host reads nothing back); the row itself is csrc/sector_points.h's.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include <limits>

#include "../host/sector_points.h"
#include "../sector_points.h"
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
    stage_point_row(points + k * f, f, k < count, c, s, nan, xy + 2 * k, canonical + k * f);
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
