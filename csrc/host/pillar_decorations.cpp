// Host function of polarstream::pillar_decorations: checks, the grid, the index tensors in the
// kernels' dtypes and the output.
#include "pillar_decorations.h"

#include <ATen/ops/empty.h>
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
                              c10::IntArrayRef shape, double azimuth_offset, bool check) {
  check_decoration_args(points, inverse, coords, order, offsets, polar, azimuth_offset);
  const GridSpec g = make_grid_spec(polar, low, high, shape, azimuth_offset);
  const c10::DeviceGuard guard(points.device());
  if (check) check_segment_values(order, offsets, points.size(0), inverse);
  at::Tensor out = at::empty({points.size(0), points.size(1) + 11}, points.options());
  kernel(g, points, inverse.to(at::kLong).contiguous(), coords.to(at::kInt).contiguous(),
         order.contiguous(), offsets.contiguous(), out);
  return out;
}

}  // namespace polarstream
