// CPU kernel of polarstream::decode_boxes: the decoding spelled out in ATen operations, in the
// order and with the strides of the Python decoding it replaced
// (polarstream/models/postprocess/decode.py and Detections.rotated_by), so that the CPU's boxes
// keep their bits (ATen's CPU kernels round differently on vectorised and scalar paths, so a
// hand-written loop would move the last bit of a yaw or a size). The CUDA kernel does the same
// arithmetic in one launch.
#include <ATen/ATen.h>
#include <ATen/TensorIndexing.h>
#include <torch/library.h>

#include <cmath>

#include "../host/decode_boxes.h"

namespace polarstream {
namespace {

using at::indexing::Slice;

// (yaw + pi) mod 2 pi - pi, as torch.remainder computes it.
at::Tensor wrap_yaw(const at::Tensor& yaw) {
  return at::remainder(yaw + M_PI, 2 * M_PI) - M_PI;
}

// (cos x - sin y, sin x + cos y) of xy [K, 2]; cos and sin 0-dim or [K].
at::Tensor rotate_xy(const at::Tensor& xy, const at::Tensor& cos, const at::Tensor& sin) {
  const at::Tensor x = xy.select(1, 0), y = xy.select(1, 1);
  return at::stack({cos * x - sin * y, sin * x + cos * y}, 1);
}

void decode_boxes_cpu(const at::Tensor& flat_in, const DecodeMaps& maps, const at::Tensor& centres,
                      int64_t sample, int64_t num_classes, bool rotation_invariant,
                      const at::Tensor& frame, at::Tensor& boxes_out, at::Tensor& velocities_out,
                      at::Tensor& labels_out) {
  const int64_t cells = maps.offset.size(2) * maps.offset.size(3);
  const at::Tensor flat = flat_in.clamp(0, num_classes * cells - 1);
  const at::Tensor labels = at::floor_divide(flat, cells), cell = at::remainder(flat, cells);
  const auto at_cells = [&](const at::Tensor& t) {
    return t.select(0, sample).reshape({t.size(1), -1}).index({Slice(), cell}).transpose(0, 1);
  };
  const at::Tensor offset = at_cells(maps.offset), height = at_cells(maps.height);
  const at::Tensor size = at_cells(maps.size), rotation = at_cells(maps.rotation);
  at::Tensor velocity = at_cells(maps.velocity);
  const at::Tensor centre = centres.index({cell}).to(offset.scalar_type());
  const at::Tensor cx = centre.select(1, 0) + offset.select(1, 0);
  const at::Tensor cy = centre.select(1, 1) + offset.select(1, 1);
  at::Tensor yaw = at::atan2(rotation.select(1, 0), rotation.select(1, 1));
  if (rotation_invariant) {
    const at::Tensor azimuth = at::atan2(cy, cx);
    yaw = yaw + azimuth;
    velocity = rotate_xy(velocity, at::cos(azimuth), at::sin(azimuth));
  }
  yaw = wrap_yaw(yaw);
  const at::Tensor dims = at::exp(at::clamp(size, std::nullopt, 6.0));
  at::Tensor boxes = at::stack({cx, cy, height.select(1, 0), dims.select(1, 1), dims.select(1, 0),
                                dims.select(1, 2), yaw},
                               1);
  if (frame.defined()) {  // as Detections.rotated_by, with the frame's values in the maps' dtype
    const at::Tensor f = frame.to(boxes.scalar_type());
    const at::Tensor cos = f.select(0, 0), sin = f.select(0, 1), angle = f.select(0, 2);
    at::Tensor rotated = boxes.clone();
    rotated.index_put_({Slice(), Slice(0, 2)},
                       rotate_xy(boxes.index({Slice(), Slice(0, 2)}), cos, sin));
    rotated.select(1, 6).copy_(wrap_yaw(boxes.select(1, 6) + angle));
    boxes = rotated;
    velocity = rotate_xy(velocity, cos, sin);
  }
  boxes_out.copy_(boxes);
  velocities_out.copy_(velocity);
  labels_out.copy_(labels);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("decode_boxes", with_kernel<decode_boxes, decode_boxes_cpu>);
}

}  // namespace polarstream
