// Host function of polarstream::pillar_index_bounded: checks and the fixed-size outputs. Nothing
// is read back from the device, so the op can be captured in a CUDA graph.
#include "pillar_index_bounded.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <cstdint>
#include <limits>

#include "checks.h"
#include "pillar_index.h"

namespace polarstream {

BoundedPillarIndexOutputs pillar_index_bounded(BoundedPillarIndexKernel kernel,
                                               const at::Tensor& points,
                                               const std::optional<at::Tensor>& batch_opt,
                                               bool polar, c10::ArrayRef<double> low,
                                               c10::ArrayRef<double> high, c10::IntArrayRef shape,
                                               double azimuth_offset, int64_t batch_size,
                                               int64_t max_pillars, bool drop_non_finite) {
  check_pillar_index_args(points, batch_opt, polar, azimuth_offset);
  const GridSpec g = make_grid_spec(polar, low, high, shape, azimuth_offset);
  constexpr int64_t kInt32Max = std::numeric_limits<int32_t>::max();
  TORCH_CHECK(batch_size >= 1, "batch_size must be >= 1, got ", batch_size);
  TORCH_CHECK(max_pillars >= 0 && max_pillars <= kInt32Max,
              "max_pillars must be in [0, 2^31 - 1] (coords and counts are int32), got ",
              max_pillars);
  TORCH_CHECK(g.rows * g.cols <= kInt32Max / batch_size,
              "the dense pillar table batch_size * rows * cols = ", batch_size, " * ",
              g.rows * g.cols, " exceeds 2^31 - 1 cells");
  const int64_t n = points.size(0);
  TORCH_CHECK(n <= kInt32Max,
              "pillar_index_bounded takes at most 2^31 - 1 points (counts are int32), got ", n);
  const c10::DeviceGuard guard(points.device());
  const auto long_opts = points.options().dtype(at::kLong);
  const auto int_opts = points.options().dtype(at::kInt);
  const BoundedPillarIndexBuffers out{at::empty({max_pillars, 3}, int_opts),
                                      at::empty({n}, long_opts),
                                      at::empty({max_pillars}, int_opts),
                                      at::empty({n}, long_opts),
                                      at::empty({max_pillars + 1}, long_opts),
                                      at::empty({4}, long_opts)};
  if (n == 0) {
    out.coords.fill_(-1);
    out.counts.zero_();
    out.offsets.zero_();
    out.stats.zero_();
  } else {
    const at::Tensor batch =
        batch_opt.has_value() ? batch_opt->to(at::kLong).contiguous() : at::Tensor();
    kernel(points, batch, g, batch_size, drop_non_finite, out);
  }
  return {out.coords, out.inverse, out.counts, out.order, out.offsets, out.stats};
}

}  // namespace polarstream
