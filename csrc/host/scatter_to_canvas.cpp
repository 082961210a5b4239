// Host function of polarstream::scatter_to_canvas: checks (coords inside the canvas too, unless
// check is false) and the zero canvas.
#include "scatter_to_canvas.h"

#include <ATen/ops/aminmax.h>
#include <ATen/ops/clamp.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/stack.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <limits>

#include "checks.h"

namespace polarstream {
namespace {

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

// Raises unless every used row (batch, row, col) of coords (batch != -1) lies in the canvas.
// Checks the values as given (int32 or int64), before the kernels narrow them to int32; one
// synchronisation on CUDA.
void check_coords_inside(const at::Tensor& coords, int64_t batch_size, int64_t height,
                         int64_t width) {
  if (coords.size(0) == 0) return;
  const int64_t size[3] = {batch_size, height, width};
  // Whether lo >= 0 and hi < size on all three axes.
  const auto inside = [&](const int64_t* lo, const int64_t* hi) {
    for (int k = 0; k < 3; ++k) {
      if (lo[k] < 0 || hi[k] >= size[k]) return false;
    }
    return true;
  };
  const at::Tensor unused = coords.select(1, 0).eq(-1).unsqueeze(1);
  const auto [lo, hi] = at::aminmax(coords.masked_fill(unused, 0), 0);
  const at::Tensor range = at::stack({lo, hi}).to(at::kCPU, at::kLong);  // [[min], [max]]
  if (inside(range.data_ptr<int64_t>(), range.data_ptr<int64_t>() + 3)) return;
  // The first row outside, for the message.
  const at::Tensor rows = coords.to(at::kCPU, at::kLong).contiguous();
  const int64_t* q = rows.data_ptr<int64_t>();
  int64_t p = 0;
  while (q[3 * p] == -1 || inside(q + 3 * p, q + 3 * p)) ++p;
  TORCH_CHECK(false, "coords[", p, "] = (", q[3 * p], ", ", q[3 * p + 1], ", ", q[3 * p + 2],
              ") is outside the canvas (batch_size, height, width) = (", batch_size, ", ", height,
              ", ", width, ")");
}

}  // namespace

at::Tensor scatter_to_canvas(ScatterToCanvasKernel kernel, const at::Tensor& feats_in,
                             const at::Tensor& coords_in, int64_t batch_size, int64_t height,
                             int64_t width, bool channels_last, bool check) {
  check_canvas_args(feats_in, coords_in, batch_size, height, width);
  const c10::DeviceGuard guard(feats_in.device());
  if (check) check_coords_inside(coords_in, batch_size, height, width);
  const at::Tensor feats = feats_in.contiguous();
  at::Tensor canvas =
      at::empty({batch_size, feats.size(1), height, width}, feats.options(),
                channels_last ? at::MemoryFormat::ChannelsLast : at::MemoryFormat::Contiguous)
          .zero_();
  // Unchecked int64 coords are clamped before they narrow, so that none wraps into the canvas.
  const bool narrow = coords_in.scalar_type() == at::kLong && !check;
  const at::Tensor coords = narrow ? coords_in.clamp(-1, std::numeric_limits<int32_t>::max())
                                   : coords_in;
  kernel(feats, coords.to(at::kInt).contiguous(), canvas);
  return canvas;
}

}  // namespace polarstream
