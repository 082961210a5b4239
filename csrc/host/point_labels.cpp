// Host function of polarstream::point_labels: checks the points, the pillar index, the logits
// and the grid, and allocates the labels. Nothing is read back: indices out of range are
// clamped by the kernels (no read or write out of bounds for any value).
#include "point_labels.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

at::Tensor point_labels(PointLabelsKernel kernel, const at::Tensor& points,
                        const at::Tensor& inverse, const at::Tensor& coords,
                        const at::Tensor& logits, const std::optional<at::Tensor>& batch,
                        bool polar, c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                        c10::IntArrayRef shape, double azimuth_offset) {
  check_points_and_index(points, 2, "(x, y)", inverse, coords);
  check_dim(logits, 4, "logits");
  check_floating(logits, "logits");
  check_same_device(points, "points", logits, "logits");
  TORCH_CHECK_VALUE(polar || azimuth_offset == 0.0, "azimuth_offset applies to polar grids only");
  const GridSpec g = make_grid_spec(polar, low, high, shape, azimuth_offset);
  TORCH_CHECK_VALUE(logits.size(0) >= 1 && logits.size(1) >= 1, "logits must be [B, K, H, W] with "
                    "B >= 1 and K >= 1 classes, got ", logits.sizes());
  TORCH_CHECK_VALUE(logits.size(2) == g.rows && logits.size(3) == g.cols, "logits are ",
                    logits.sizes(), " but the grid has ", g.rows, " x ", g.cols, " cells");
  at::Tensor samples;
  if (batch.has_value()) {
    check_dim(*batch, 1, "batch");
    check_integral(*batch, "batch");
    check_same_device(points, "points", *batch, "batch");
    TORCH_CHECK_VALUE(batch->size(0) == points.size(0), "batch must have one entry per point");
    samples = batch->to(at::kLong).contiguous();
  }
  const c10::DeviceGuard guard(points.device());
  at::Tensor out = at::empty({points.size(0)}, inverse.options().dtype(at::kLong));
  if (points.size(0) > 0) {
    kernel(points, inverse.to(at::kLong).contiguous(), coords.contiguous(), logits, samples, g,
           out);
  }
  return out;
}

}  // namespace polarstream
