// Host function of polarstream::scatter_to_canvas: checks (coords inside the canvas too, unless
// check is false) and the zero canvas.
#include "scatter_to_canvas.h"

#include <c10/core/DeviceGuard.h>

#include "canvas_args.h"
#include "checks.h"

namespace polarstream {

at::Tensor scatter_to_canvas(ScatterToCanvasKernel kernel, const at::Tensor& feats_in,
                             const at::Tensor& coords_in, int64_t batch_size, int64_t height,
                             int64_t width, bool channels_last, bool check) {
  check_dim(feats_in, 2, "pillar_feats");
  check_floating(feats_in, "pillar_feats");
  check_canvas_coords(coords_in, feats_in.size(0), "pillar_feats", feats_in, "pillar_feats",
                      batch_size, height, width);
  const c10::DeviceGuard guard(feats_in.device());
  if (check) check_coords_inside(coords_in, batch_size, height, width);
  const at::Tensor feats = feats_in.contiguous();
  at::Tensor canvas = zero_canvas(feats, batch_size, feats.size(1), height, width, channels_last);
  kernel(feats, kernel_coords(coords_in, check), canvas);
  return canvas;
}

}  // namespace polarstream
