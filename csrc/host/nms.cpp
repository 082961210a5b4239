// Host functions of polarstream::nms_bev, polarstream::stateful_nms and
// polarstream::stateful_nms_bounded: argument checks, the empty state of nms_bev, the cap on kept
// boxes and the fixed-size outputs of the bounded op.
#include "nms.h"

#include <ATen/ops/empty.h>
#include <ATen/ops/gt.h>
#include <ATen/ops/scalar_tensor.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <cmath>

#include "checks.h"

namespace polarstream {
namespace {

// Validates the (state, new) arguments of stateful_nms (nms_bev passes an empty state).
void check_nms_args(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                    const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
                    const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
                    double iou_threshold, c10::optional<int64_t> max_boxes) {
  check_boxes(boxes, "boxes");
  check_scores(scores, "scores", boxes, "boxes");
  check_boxes(kept_boxes, "kept_boxes");
  check_scores(kept_scores, "kept_scores", kept_boxes, "kept_boxes");
  check_same_device(kept_boxes, "kept_boxes", boxes, "boxes");
  TORCH_CHECK(kept_boxes.scalar_type() == boxes.scalar_type(),
              "kept_boxes and boxes must have the same dtype, got ", kept_boxes.scalar_type(),
              " and ", boxes.scalar_type());
  TORCH_CHECK(kept_labels.has_value() == labels.has_value(),
              "kept_labels and labels must both be given (class-aware) or both be None");
  if (labels.has_value()) {
    check_labels(*labels, "labels", boxes, "boxes");
    check_labels(*kept_labels, "kept_labels", kept_boxes, "kept_boxes");
  }
  TORCH_CHECK(std::isfinite(iou_threshold), "iou_threshold must be finite, got ", iou_threshold);
  TORCH_CHECK(!max_boxes.has_value() || *max_boxes >= 0, "max_boxes must be >= 0 or None, got ",
              max_boxes.value_or(0));
}

}  // namespace

at::Tensor nms_bev(NmsKernel kernel, const at::Tensor& boxes, const at::Tensor& scores,
                   double iou_threshold, const c10::optional<at::Tensor>& labels) {
  const c10::DeviceGuard guard(boxes.device());
  const at::Tensor none_boxes =
      at::empty({0, boxes.dim() == 2 ? boxes.size(1) : 5}, boxes.options());
  const at::Tensor none_scores = at::empty({0}, scores.options());
  c10::optional<at::Tensor> none_labels;
  if (labels.has_value()) none_labels = at::empty({0}, labels->options());
  check_nms_args(none_boxes, none_scores, none_labels, boxes, scores, labels, iou_threshold,
                 c10::nullopt);
  return kernel(none_boxes, none_scores, none_labels, boxes, scores, labels, iou_threshold, false,
                boxes.size(0), false)
      .keep;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> stateful_nms(
    NmsKernel kernel, const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
    const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
    const at::Tensor& scores, const c10::optional<at::Tensor>& labels, double iou_threshold,
    bool fixed, c10::optional<int64_t> max_boxes) {
  check_nms_args(kept_boxes, kept_scores, kept_labels, boxes, scores, labels, iou_threshold,
                 max_boxes);
  const c10::DeviceGuard guard(boxes.device());
  const int64_t total = kept_boxes.size(0) + boxes.size(0);
  const int64_t cap = max_boxes.has_value() ? std::min(*max_boxes, total) : total;
  NmsOutputs out = kernel(kept_boxes, kept_scores, kept_labels, boxes, scores, labels,
                          iou_threshold, fixed, cap, true);
  return {out.keep, out.removed, out.added};
}

namespace {

// A 0-dim CPU tensor of the dtype: the threshold is rounded once, here, and compared exactly on
// either device.
at::Tensor threshold_in(at::ScalarType dtype, double score_threshold) {
  return at::scalar_tensor(score_threshold, at::TensorOptions().dtype(dtype));
}

}  // namespace

at::Tensor scores_above(const at::Tensor& scores, double score_threshold) {
  return scores.gt(threshold_in(scores.scalar_type(), score_threshold)).contiguous();
}

double rounded_score_threshold(at::ScalarType dtype, double score_threshold) {
  return threshold_in(dtype, score_threshold).item<double>();
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> stateful_nms_bounded(
    BoundedNmsKernel kernel, const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
    const c10::optional<at::Tensor>& kept_labels, const at::Tensor& kept_count,
    const at::Tensor& boxes, const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
    double score_threshold, double iou_threshold, bool fixed, const at::Tensor& cap) {
  check_nms_args(kept_boxes, kept_scores, kept_labels, boxes, scores, labels, iou_threshold,
                 c10::nullopt);
  TORCH_CHECK(!std::isnan(score_threshold), "score_threshold must not be NaN");
  for (const auto& [t, name] : {std::pair<const at::Tensor&, const char*>{kept_count, "kept_count"},
                                std::pair<const at::Tensor&, const char*>{cap, "cap"}}) {
    TORCH_CHECK(t.dim() == 0 && t.scalar_type() == at::kLong,
                name, " must be a 0-dim int64 tensor (on the boxes' device), got ", t.dim(),
                "-dim ", t.scalar_type());
    check_same_device(t, name, boxes, "boxes");
  }
  const c10::DeviceGuard guard(boxes.device());
  const auto long_options = boxes.options().dtype(at::kLong);
  // The kernels fill every entry (the -1 padding too): no fill launches here.
  const BoundedNmsOutputs out{at::empty({kept_boxes.size(0)}, long_options),
                              at::empty({kept_boxes.size(0)}, long_options),
                              at::empty({boxes.size(0)}, long_options),
                              at::empty({3}, long_options)};
  kernel(kept_boxes, kept_scores, kept_labels, kept_count, boxes, scores, labels, score_threshold,
         iou_threshold, fixed, cap, out);
  return {out.keep, out.removed, out.added, out.counts};
}

}  // namespace polarstream
