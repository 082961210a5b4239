// nms_bev, stateful_nms and stateful_nms_bounded: the host functions shared by the backends and the NMS kernel each
// backend supplies (one kernel serves both ops; csrc/nms_order.h gives the visiting order).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include <cstdint>
#include <tuple>

#include "bind.h"

namespace polarstream {

// Results of the NMS kernel (indices are int64):
//   keep    [P] indices into the sequence (state then new), in visiting order, at most cap;
//   removed [R] ascending indices into the state of the state boxes not in keep;
//   added   [P - (K - R)] ascending indices into the new candidates of those in keep.
struct NmsOutputs {
  at::Tensor keep, removed, added;
};

// Greedy NMS over the (state, new) sets, arguments checked; `split` also computes removed and
// added. At most `cap` boxes are kept.
using NmsKernel = NmsOutputs (*)(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                                 const c10::optional<at::Tensor>& kept_labels,
                                 const at::Tensor& boxes, const at::Tensor& scores,
                                 const c10::optional<at::Tensor>& labels, double iou_threshold,
                                 bool fixed, int64_t cap, bool split);

at::Tensor nms_bev(NmsKernel kernel, const at::Tensor& boxes, const at::Tensor& scores,
                   double iou_threshold, const c10::optional<at::Tensor>& labels);

std::tuple<at::Tensor, at::Tensor, at::Tensor> stateful_nms(
    NmsKernel kernel, const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
    const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
    const at::Tensor& scores, const c10::optional<at::Tensor>& labels, double iou_threshold,
    bool fixed, c10::optional<int64_t> max_boxes);

// stateful_nms_bounded: the same NMS over a state of capacity S whose first `kept_count` rows are
// valid and the new candidates with a score above `score_threshold`, every output of fixed size
// (keep [S], removed [S], added [K], padded with -1) and its counts on the device
// (counts = kept, removed, added), so nothing is read back on a GPU. The kernel fills every
// entry of the outputs (the padding too), which the host function allocates.
// The valid candidates of the bounded ops, bool [K] like scores: score > score_threshold with the
// threshold rounded to the scores' dtype (NaN is never valid). One rule for both backends and
// both ops (stateful_nms_bounded, gather_nms_state), whatever a backend's own comparison against
// a double would round.
at::Tensor scores_above(const at::Tensor& scores, double score_threshold);

// That rounded threshold as a double (exact in the dtype): a kernel comparing
// static_cast<double>(score) > it applies the same rule with no tensor of its own.
double rounded_score_threshold(at::ScalarType dtype, double score_threshold);

struct BoundedNmsOutputs {
  at::Tensor keep, removed, added, counts;
};

using BoundedNmsKernel = void (*)(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                                  const c10::optional<at::Tensor>& kept_labels,
                                  const at::Tensor& kept_count, const at::Tensor& boxes,
                                  const at::Tensor& scores,
                                  const c10::optional<at::Tensor>& labels, double score_threshold,
                                  double iou_threshold, bool fixed, const at::Tensor& cap,
                                  const BoundedNmsOutputs& out);

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> stateful_nms_bounded(
    BoundedNmsKernel kernel, const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
    const c10::optional<at::Tensor>& kept_labels, const at::Tensor& kept_count,
    const at::Tensor& boxes, const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
    double score_threshold, double iou_threshold, bool fixed, const at::Tensor& cap);

}  // namespace polarstream
