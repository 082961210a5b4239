// CPU kernel of polarstream::pillar_decorations: fused pillar means + per-point decorations (of
// the points `rows` lists, in its order, when it is given).
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../decorations.h"
#include "../host/pillar_decorations.h"
#include "../segments.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void decorations_kernel(const GridSpec& g, const at::Tensor& points, const at::Tensor& inverse,
                        const at::Tensor& coords, const at::Tensor& order,
                        const at::Tensor& offsets, const at::Tensor& rows, at::Tensor& out) {
  const int64_t n = points.size(0);
  const int64_t m = offsets.size(0) - 1;
  const int64_t num_extra = points.size(1) - 3;
  const int64_t total = order.size(0);
  auto p = points.accessor<scalar_t, 2>();
  const int64_t* inv = inverse.data_ptr<int64_t>();
  const int64_t* ord = order.data_ptr<int64_t>();
  const int64_t* off = offsets.data_ptr<int64_t>();
  const int32_t* crd = coords.data_ptr<int32_t>();

  std::vector<double> mean(static_cast<size_t>(m) * kPillarStats);
  at::parallel_for(0, m, 512, [&](int64_t begin, int64_t end) {
    for (int64_t q = begin; q < end; ++q) {
      double s[kPillarStats] = {0, 0, 0, 0, 0};
      const SegmentRange seg = segment_range(off, q, total, n);
      for (int64_t j = seg.begin; j < seg.end; ++j) {
        const int64_t i = segment_point(ord, j, n);
        const double x = static_cast<double>(p[i][0]);
        const double y = static_cast<double>(p[i][1]);
        double r, theta;
        polar_of(g, x, y, &r, &theta);
        s[0] += x;
        s[1] += y;
        s[2] += static_cast<double>(p[i][2]);
        s[3] += r;
        s[4] += theta;
      }
      // An empty pillar's mean is 0, as on CUDA.
      const double count = static_cast<double>(std::max<int64_t>(seg.end - seg.begin, 1));
      for (int k = 0; k < kPillarStats; ++k) mean[q * kPillarStats + k] = s[k] / count;
    }
  });

  const int64_t width = out.size(1);
  scalar_t* o = out.data_ptr<scalar_t>();
  const int64_t* point_of_row = rows.defined() ? rows.data_ptr<int64_t>() : nullptr;
  at::parallel_for(0, out.size(0), 2048, [&](int64_t begin, int64_t end) {
    for (int64_t k = begin; k < end; ++k) {
      const int64_t i = point_of_row != nullptr ? clamp_to(point_of_row[k], 0, n - 1) : k;
      scalar_t* row = o + k * width;
      for (int64_t e = 0; e < num_extra; ++e) row[5 + e] = p[i][3 + e];
      const int64_t q = inv[i];
      const bool valid = is_pillar(q, m);
      write_decorations<scalar_t>(
          g, static_cast<double>(p[i][0]), static_cast<double>(p[i][1]),
          static_cast<double>(p[i][2]), valid ? &mean[q * kPillarStats] : nullptr,
          valid ? crd[3 * q + 1] : 0, valid ? crd[3 * q + 2] : 0, row, row + 5 + num_extra);
    }
  });
}

void pillar_decorations_cpu(const GridSpec& g, const at::Tensor& points,
                            const at::Tensor& inverse, const at::Tensor& coords,
                            const at::Tensor& order, const at::Tensor& offsets,
                            const at::Tensor& rows, at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, points.scalar_type(),
                                  "pillar_decorations", [&] {
                                    decorations_kernel<scalar_t>(g, points, inverse, coords, order,
                                                                 offsets, rows, out);
                                  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("pillar_decorations", with_kernel<pillar_decorations, pillar_decorations_cpu>);
}

}  // namespace polarstream
