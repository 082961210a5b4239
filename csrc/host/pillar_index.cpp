// Host function of polarstream::pillar_index: checks, the grid, the batch size and the outputs of
// an empty cloud.
#include "pillar_index.h"

#include <ATen/ops/aminmax.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/stack.h>
#include <ATen/ops/zeros.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <cstdint>
#include <limits>

#include "checks.h"

namespace polarstream {
namespace {

constexpr int64_t kInt32Max = std::numeric_limits<int32_t>::max();

// 1 + the largest batch index (1 without batch indices); raises on a negative index.
int64_t batch_size_of(const at::Tensor& batch) {
  if (!batch.defined() || batch.numel() == 0) return 1;
  const auto [lo, hi] = at::aminmax(batch);
  const at::Tensor range = at::stack({lo, hi}).cpu();  // one synchronisation on CUDA
  const int64_t* r = range.data_ptr<int64_t>();
  TORCH_CHECK(r[0] >= 0, "batch indices must be non-negative, got ", r[0]);
  TORCH_CHECK(r[1] <= kInt32Max, "batch indices must be at most 2^31 - 1 (coords are int32), got ",
              r[1]);
  return r[1] + 1;
}

}  // namespace

void check_pillar_index_args(const at::Tensor& points, const std::optional<at::Tensor>& batch,
                             bool polar, double azimuth_offset) {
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
}

PillarIndexOutputs pillar_index(PillarIndexKernel kernel, const at::Tensor& points,
                                const std::optional<at::Tensor>& batch_opt, bool polar,
                                c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                                c10::IntArrayRef shape, double azimuth_offset) {
  check_pillar_index_args(points, batch_opt, polar, azimuth_offset);
  const GridSpec g = make_grid_spec(polar, low, high, shape, azimuth_offset);
  TORCH_CHECK(g.rows <= kInt32Max && g.cols <= kInt32Max,
              "the grid shape must be at most 2^31 - 1 per side (coords are int32), got ", shape);
  const int64_t n = points.size(0);
  TORCH_CHECK(n <= kInt32Max, "pillar_index takes at most 2^31 - 1 points (counts are int32), got ",
              n);
  const c10::DeviceGuard guard(points.device());
  const at::Tensor batch =
      batch_opt.has_value() ? batch_opt->to(at::kLong).contiguous() : at::Tensor();
  const int64_t batch_size = batch_size_of(batch);
  const int64_t cells = g.rows * g.cols;
  TORCH_CHECK(cells <= (int64_t(1) << 40) / batch_size, "grid too large: batch * rows * cols = ",
              batch_size, " * ", cells, " exceeds 2^40 cells");
  if (n == 0) {
    const auto long_opts = points.options().dtype(at::kLong);
    const auto int_opts = points.options().dtype(at::kInt);
    return {at::empty({0, 3}, int_opts), at::empty({0}, long_opts), at::empty({0}, int_opts),
            at::empty({0}, long_opts), at::zeros({1}, long_opts)};
  }
  return kernel(points, batch, g, batch_size);
}

}  // namespace polarstream
