// The coords checks, zero canvas and kernel coords of csrc/host/canvas_args.h.
#include "canvas_args.h"

#include <ATen/ops/aminmax.h>
#include <ATen/ops/clamp.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/stack.h>
#include <c10/util/Exception.h>

#include <limits>

#include "checks.h"

namespace polarstream {

void check_canvas_coords(const at::Tensor& coords, int64_t num_pillars, const char* pillars_from,
                         const at::Tensor& feats, const char* feats_name, int64_t batch_size,
                         int64_t height, int64_t width) {
  check_dim(coords, 2, "coords");
  check_integral(coords, "coords");
  check_same_device(feats, feats_name, coords, "coords");
  TORCH_CHECK(coords.size(1) == 3, "coords must be [M, 3] (batch, row, col), got ",
              coords.sizes());
  TORCH_CHECK(coords.size(0) == num_pillars, "coords must have one row per pillar (", pillars_from,
              " gives ", num_pillars, "), got ", coords.size(0), " rows");
  TORCH_CHECK(batch_size >= 0 && height >= 0 && width >= 0,
              "batch_size, height and width must be non-negative, got ", batch_size, ", ", height,
              ", ", width);
}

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

at::Tensor zero_canvas(const at::Tensor& feats, int64_t batch_size, int64_t channels,
                       int64_t height, int64_t width, bool channels_last) {
  return at::empty({batch_size, channels, height, width}, feats.options(),
                   channels_last ? at::MemoryFormat::ChannelsLast : at::MemoryFormat::Contiguous)
      .zero_();
}

at::Tensor kernel_coords(const at::Tensor& coords, bool checked) {
  const bool narrow = coords.scalar_type() == at::kLong && !checked;
  const at::Tensor safe =
      narrow ? coords.clamp(-1, std::numeric_limits<int32_t>::max()) : coords;
  return safe.to(at::kInt).contiguous();
}

}  // namespace polarstream
