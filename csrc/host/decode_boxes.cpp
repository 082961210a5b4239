// Host function of polarstream::decode_boxes: checks the candidates, the maps, the centre table
// and the frame, and allocates the boxes, velocities and labels. With check, the candidates'
// range is read back (one synchronisation); without it nothing is, and the kernels clamp.
#include "decode_boxes.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <limits>

#include "checks.h"

namespace polarstream {
namespace {

void check_map(const at::Tensor& map, const char* name, int64_t channels, const at::Tensor& like) {
  check_dim(map, 4, name);
  check_floating(map, name);
  check_same_device(map, name, like, "offset");
  TORCH_CHECK_VALUE(map.scalar_type() == like.scalar_type(), name, " is ", map.scalar_type(),
                    ", offset ", like.scalar_type(), ": every map has one dtype");
  TORCH_CHECK_VALUE(map.size(1) == channels, name, " must have ", channels, " channels, got ",
                    map.size(1));
  TORCH_CHECK_VALUE(map.size(0) == like.size(0) && map.size(2) == like.size(2) &&
                        map.size(3) == like.size(3),
                    name, " is ", map.sizes(), ", offset ", like.sizes(),
                    ": the maps share their batch and grid");
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor> decode_boxes(
    DecodeBoxesKernel kernel, const at::Tensor& flat, const at::Tensor& offset,
    const at::Tensor& height, const at::Tensor& size, const at::Tensor& rotation,
    const at::Tensor& velocity, const at::Tensor& centres, int64_t sample, int64_t num_classes,
    bool rotation_invariant, const std::optional<at::Tensor>& frame, bool check) {
  check_dim(flat, 1, "flat");
  check_dtype(flat, at::kLong, "flat");
  check_map(offset, "offset", 2, offset);
  check_map(height, "height", 1, offset);
  check_map(size, "size", 3, offset);
  check_map(rotation, "rotation", 2, offset);
  check_map(velocity, "velocity", 2, offset);
  check_same_device(flat, "flat", offset, "offset");
  const int64_t batch = offset.size(0), cells = offset.size(2) * offset.size(3);
  TORCH_CHECK_VALUE(0 <= sample && sample < batch, "sample must lie in [0, ", batch, "), got ",
                    sample);
  TORCH_CHECK_VALUE(num_classes >= 1, "num_classes must be positive, got ", num_classes);
  check_dim(centres, 2, "centres");
  check_dtype(centres, at::kDouble, "centres");
  check_same_device(centres, "centres", offset, "offset");
  TORCH_CHECK_VALUE(centres.size(0) == cells && centres.size(1) == 2,
                    "centres must be [H * W, 2] = [", cells, ", 2], got ", centres.sizes());
  at::Tensor frame_table;
  if (frame.has_value()) {
    check_floating(*frame, "frame");
    check_same_device(*frame, "frame", offset, "offset");
    TORCH_CHECK_VALUE(frame->numel() == 3, "frame must hold 3 values (cos, sin, angle), got ",
                      frame->sizes());
    frame_table = frame->to(at::kDouble).reshape({3}).contiguous();
  }
  const int64_t k = flat.size(0);
  if (check && k > 0) {
    TORCH_CHECK_VALUE(cells > 0, "flat holds ", k, " candidates, but the maps have no cell");
    const int64_t low = flat.min().item<int64_t>(), high = flat.max().item<int64_t>();
    TORCH_CHECK_VALUE(0 <= low && high < num_classes * cells, "flat must lie in [0, ",
                      num_classes * cells, ") (num_classes * H * W), got values in [", low, ", ",
                      high, "]");
  }
  const c10::DeviceGuard guard(offset.device());
  at::Tensor boxes = at::empty({k, 7}, offset.options());
  at::Tensor velocities = at::empty({k, 2}, offset.options());
  at::Tensor labels = at::empty({k}, flat.options());
  if (k > 0 && cells > 0) {
    kernel(flat, DecodeMaps{offset, height, size, rotation, velocity}, centres.contiguous(),
           sample, num_classes, rotation_invariant, frame_table, boxes, velocities, labels);
  } else if (k > 0) {  // unchecked candidates of an empty grid: no cell to read
    boxes.fill_(std::numeric_limits<double>::quiet_NaN());
    velocities.fill_(std::numeric_limits<double>::quiet_NaN());
    labels.zero_();
  }
  return {boxes, velocities, labels};
}

}  // namespace polarstream
