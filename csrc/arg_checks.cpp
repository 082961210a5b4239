#include <c10/util/Exception.h>

#include "checks.h"
#include "grid.h"

namespace polarstream {

// Checks of pillar_index shared by both backends; returns the grid.
GridSpec check_pillar_index_args(const at::Tensor& points, const std::optional<at::Tensor>& batch,
                                 bool polar, c10::ArrayRef<double> low,
                                 c10::ArrayRef<double> high, c10::IntArrayRef shape,
                                 double azimuth_offset) {
  check_dim(points, 2, "points");
  TORCH_CHECK(points.size(1) >= 3, "points must have at least 3 columns (x, y, z), got ",
              points.size(1));
  check_floating(points, "points");
  TORCH_CHECK(polar || azimuth_offset == 0.0, "azimuth_offset applies to polar grids only");
  if (batch.has_value()) {
    check_dim(*batch, 1, "batch");
    check_integral(*batch, "batch");
    check_same_device(points, "points", *batch, "batch");
    TORCH_CHECK(batch->size(0) == points.size(0), "batch must have one entry per point (",
                points.size(0), "), got ", batch->size(0));
  }
  return make_grid_spec(polar, low, high, shape, azimuth_offset);
}

// Shape and dtype checks of scatter_to_canvas shared by both backends.
void check_canvas_args(const at::Tensor& feats, const at::Tensor& coords, int64_t batch_size,
                       int64_t height, int64_t width) {
  check_dim(feats, 2, "pillar_feats");
  check_floating(feats, "pillar_feats");
  check_dim(coords, 2, "coords");
  check_integral(coords, "coords");
  check_same_device(feats, "pillar_feats", coords, "coords");
  TORCH_CHECK(coords.size(1) == 3, "coords must be [M, 3] (batch, row, col), got ",
              coords.sizes());
  TORCH_CHECK(coords.size(0) == feats.size(0), "coords and pillar_feats must have the same M, got ",
              coords.size(0), " and ", feats.size(0));
  TORCH_CHECK(batch_size >= 0 && height >= 0 && width >= 0,
              "batch_size, height and width must be non-negative, got ", batch_size, ", ", height,
              ", ", width);
}

// Shape and dtype checks of pillar_decorations shared by both backends.
void check_decoration_args(const at::Tensor& points, const at::Tensor& inverse,
                           const at::Tensor& coords, const at::Tensor& order,
                           const at::Tensor& offsets, bool polar, double azimuth_offset) {
  check_dim(points, 2, "points");
  TORCH_CHECK(points.size(1) >= 3, "points must have at least 3 columns (x, y, z), got ",
              points.size(1));
  check_floating(points, "points");
  check_dim(inverse, 1, "inverse");
  check_integral(inverse, "inverse");
  check_dim(coords, 2, "coords");
  check_integral(coords, "coords");
  check_segments(order, offsets);
  check_same_device(points, "points", inverse, "inverse");
  check_same_device(points, "points", coords, "coords");
  check_same_device(points, "points", order, "order");
  TORCH_CHECK(coords.size(1) == 3, "coords must be [M, 3], got ", coords.sizes());
  TORCH_CHECK(inverse.size(0) == points.size(0), "inverse must have one entry per point");
  TORCH_CHECK(coords.size(0) == offsets.size(0) - 1,
              "coords and offsets disagree on the number of pillars");
  TORCH_CHECK(polar || azimuth_offset == 0.0, "azimuth_offset applies to polar grids only");
}

}  // namespace polarstream
