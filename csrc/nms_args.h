// Arguments and candidate order of the NMS ops, shared by every backend.
//
// Both NMS ops run greedy NMS over one sequence made of two sets: the kept state (first, possibly
// empty) followed by the new candidates. Candidates are visited by descending score with ties
// broken by position in that sequence; NaN scores rank below every other score. In "fixed" mode
// the state ranks first (as if its scores were +inf) and is never suppressed.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <c10/util/Optional.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

#include "box_args.h"

namespace polarstream {

// Unsigned key whose ascending order is the ascending order of scores; NaN maps to 0, below the
// key of -inf, and -0 equals +0.
PS_HOST_DEVICE uint64_t score_key(double score) {
  if (score != score) return 0;
  if (score == 0.0) score = 0.0;
  uint64_t bits;
  memcpy(&bits, &score, sizeof(bits));
  return (bits >> 63) ? ~bits : bits | (uint64_t(1) << 63);
}

// Key of the kept state in fixed mode: above every score key.
constexpr uint64_t kFixedKey = ~uint64_t(0);

// Validates the (state, new) arguments of stateful_nms (nms_bev passes an empty state).
inline void check_nms_args(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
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

// Number of boxes the ops may keep: max_boxes, or all of them when None.
inline int64_t keep_cap(c10::optional<int64_t> max_boxes, int64_t total) {
  return max_boxes.has_value() ? std::min(*max_boxes, total) : total;
}

// Results of the NMS core (indices are int64):
//   keep    [P] indices into the sequence (state then new), in visiting order, at most cap;
//   removed [R] ascending indices into the state of the state boxes not in keep;
//   added   [P - (K - R)] ascending indices into the new candidates of those in keep.
struct NmsOutputs {
  at::Tensor keep, removed, added;
};

}  // namespace polarstream
