// CPU kernel of polarstream::sector_points: one pass over the rows.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <limits>

#include "../host/sector_points.h"
#include "../sector_points.h"
#include "../segments.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void sector_points_kernel(const at::Tensor& points, const at::Tensor& count_t,
                          const at::Tensor& sector_t, const at::Tensor& rotations,
                          const at::Tensor& canonical, const at::Tensor& xy) {
  const int64_t n = points.size(0), f = points.size(1);
  const int64_t count = clamp_to(count_t.data_ptr<int64_t>()[0], 0, n);
  const int64_t sector = clamp_to(sector_t.data_ptr<int64_t>()[0], 0, rotations.size(0) - 1);
  const double* rotation = rotations.data_ptr<double>() + sector * rotations.size(1);
  const scalar_t c = static_cast<scalar_t>(rotation[0]), s = static_cast<scalar_t>(rotation[1]);
  const scalar_t nan = std::numeric_limits<scalar_t>::quiet_NaN();
  const scalar_t* p = points.data_ptr<scalar_t>();
  scalar_t* out = canonical.data_ptr<scalar_t>();
  scalar_t* sweep = xy.data_ptr<scalar_t>();
  at::parallel_for(0, n, 4096, [&](int64_t begin, int64_t end) {
    for (int64_t k = begin; k < end; ++k) {
      stage_point_row(p + k * f, f, k < count, c, s, nan, sweep + 2 * k, out + k * f);
    }
  });
}

void sector_points_cpu(const at::Tensor& points, const at::Tensor& count,
                       const at::Tensor& sector, const at::Tensor& rotations,
                       const at::Tensor& canonical, const at::Tensor& xy) {
  AT_DISPATCH_FLOATING_TYPES(points.scalar_type(), "sector_points", [&] {
    sector_points_kernel<scalar_t>(points, count, sector, rotations, canonical, xy);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("sector_points", with_kernel<sector_points, sector_points_cpu>);
}

}  // namespace polarstream
