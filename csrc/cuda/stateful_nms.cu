// CUDA kernel of polarstream::stateful_nms: NMS of new candidates against the boxes kept so far.
#include <torch/library.h>

#include <tuple>

#include "nms_core.h"

namespace polarstream {
namespace {

std::tuple<at::Tensor, at::Tensor, at::Tensor> stateful_nms_cuda(
    const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
    const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
    const at::Tensor& scores, const c10::optional<at::Tensor>& labels, double iou_threshold,
    bool fixed, c10::optional<int64_t> max_boxes) {
  check_nms_args(kept_boxes, kept_scores, kept_labels, boxes, scores, labels, iou_threshold,
                 max_boxes);
  const int64_t total = kept_boxes.size(0) + boxes.size(0);
  NmsOutputs out = nms_core_cuda(kept_boxes, kept_scores, kept_labels, boxes, scores, labels,
                                 iou_threshold, fixed, keep_cap(max_boxes, total), true);
  return {out.keep, out.removed, out.added};
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("stateful_nms", &stateful_nms_cuda);
}

}  // namespace polarstream
