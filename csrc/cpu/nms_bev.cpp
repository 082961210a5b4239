// CPU kernel of polarstream::nms_bev: greedy rotated NMS, optionally class-aware.
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "nms_core.h"

namespace polarstream {
namespace {

at::Tensor nms_bev_cpu(const at::Tensor& boxes, const at::Tensor& scores, double iou_threshold,
                       const c10::optional<at::Tensor>& labels) {
  const at::Tensor none_boxes = at::empty({0, boxes.dim() == 2 ? boxes.size(1) : 5}, boxes.options());
  const at::Tensor none_scores = at::empty({0}, scores.options());
  c10::optional<at::Tensor> none_labels;
  if (labels.has_value()) none_labels = at::empty({0}, labels->options());
  check_nms_args(none_boxes, none_scores, none_labels, boxes, scores, labels, iou_threshold,
                 c10::nullopt);
  return nms_core_cpu(none_boxes, none_scores, none_labels, boxes, scores, labels, iou_threshold,
                      false, boxes.size(0), false)
      .keep;
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("nms_bev", &nms_bev_cpu);
}

}  // namespace polarstream
