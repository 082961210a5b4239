#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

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

}  // namespace polarstream
