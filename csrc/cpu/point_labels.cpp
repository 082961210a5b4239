// CPU kernel of polarstream::point_labels: the cells and the argmax spelled out in ATen
// operations, as the Python code it replaced did them (point_cells and point_logits in
// polarstream/models/heads/segmentation.py), so that a point on a cell boundary keeps its cell
// (ATen's CPU atan2 and hypot round differently on vectorised and scalar paths). The CUDA kernel
// does the same arithmetic in one launch.
#include <ATen/ATen.h>
#include <ATen/TensorIndexing.h>
#include <torch/library.h>

#include "../host/point_labels.h"

namespace polarstream {
namespace {

void point_labels_cpu(const at::Tensor& points, const at::Tensor& inverse,
                      const at::Tensor& coords, const at::Tensor& logits, const at::Tensor& batch,
                      const GridSpec& g, at::Tensor& out) {
  const at::Tensor xy = at::nan_to_num(points.slice(1, 0, 2).to(at::kDouble), 0.0, 0.0, 0.0);
  const at::Tensor x = xy.select(1, 0), y = xy.select(1, 1);
  const at::Tensor u = g.polar ? (at::atan2(y, x) - g.azimuth_offset - g.low[1]) / g.cell[1]
                               : (y - g.low[1]) / g.cell[1];
  const at::Tensor v = g.polar ? (at::hypot(x, y) - g.low[0]) / g.cell[0]
                               : (x - g.low[0]) / g.cell[0];
  at::Tensor cells =
      at::stack({u.floor().clamp(0, g.rows - 1), v.floor().clamp(0, g.cols - 1)}, 1).to(at::kLong);
  const int64_t pillars = coords.size(0);
  if (pillars > 0) {
    const at::Tensor in_pillar = (inverse >= 0).logical_and(inverse < pillars);
    const at::Tensor pillar_cells =
        coords.index_select(0, inverse.clamp(0, pillars - 1)).slice(1, 1).to(at::kLong);
    cells = at::where(in_pillar.unsqueeze(1), pillar_cells, cells);
  }
  const at::Tensor rows = cells.select(1, 0).clamp(0, g.rows - 1);
  const at::Tensor cols = cells.select(1, 1).clamp(0, g.cols - 1);
  const at::Tensor samples =
      batch.defined() ? batch.clamp(0, logits.size(0) - 1) : at::zeros_like(rows);
  using at::indexing::Slice;
  const at::Tensor values = logits.index({samples, Slice(), rows, cols});  // [N, K]
  out.copy_(values.argmax(1) + 1);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("point_labels", with_kernel<point_labels, point_labels_cpu>);
}

}  // namespace polarstream
