// Host function of polarstream::pillar_decorations: checks, the grid, the index tensors in the
// kernels' dtypes and the output.
#include "pillar_decorations.h"

#include <ATen/ops/aminmax.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/stack.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {
namespace {

void check_decoration_args(const at::Tensor& points, const at::Tensor& inverse,
                           const at::Tensor& coords, const at::Tensor& order,
                           const at::Tensor& offsets, bool polar, double azimuth_offset) {
  check_points_and_index(points, 3, "(x, y, z)", inverse, coords);
  check_segments(order, offsets);
  check_same_device(points, "points", order, "order");
  TORCH_CHECK(coords.size(0) == offsets.size(0) - 1,
              "coords and offsets disagree on the number of pillars");
  TORCH_CHECK(polar || azimuth_offset == 0.0, "azimuth_offset applies to polar grids only");
}

}  // namespace

at::Tensor pillar_decorations(PillarDecorationsKernel kernel, const at::Tensor& points,
                              const at::Tensor& inverse, const at::Tensor& coords,
                              const at::Tensor& order, const at::Tensor& offsets, bool polar,
                              c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                              c10::IntArrayRef shape, double azimuth_offset, bool check,
                              const std::optional<at::Tensor>& rows_in) {
  check_decoration_args(points, inverse, coords, order, offsets, polar, azimuth_offset);
  const at::Tensor rows = rows_in.has_value() ? *rows_in : at::Tensor();
  if (rows.defined()) {
    check_dim(rows, 1, "rows");
    check_dtype(rows, at::kLong, "rows");
    check_same_device(points, "points", rows, "rows");
  }
  const GridSpec g = make_grid_spec(polar, low, high, shape, azimuth_offset);
  const c10::DeviceGuard guard(points.device());
  const int64_t n = points.size(0);
  if (check) {
    check_segment_values(order, offsets, n, inverse);
    if (rows.defined() && rows.numel() > 0) {
      const auto [lo, hi] = at::aminmax(rows);
      const at::Tensor range = at::stack({lo, hi}).cpu();
      const int64_t* v = range.data_ptr<int64_t>();
      TORCH_CHECK(v[0] >= 0 && v[1] < n, "rows must be point indices in [0, ", n, "), got ",
                  v[0] < 0 ? v[0] : v[1]);
    }
  }
  const int64_t out_rows = rows.defined() ? rows.size(0) : n;
  TORCH_CHECK(out_rows == 0 || n > 0, "rows must be empty when there are no points");
  at::Tensor out = at::empty({out_rows, points.size(1) + 11}, points.options());
  kernel(g, points, inverse.to(at::kLong).contiguous(), coords.to(at::kInt).contiguous(),
         order.contiguous(), offsets.contiguous(), rows.defined() ? rows.contiguous() : rows,
         out);
  return out;
}

}  // namespace polarstream
