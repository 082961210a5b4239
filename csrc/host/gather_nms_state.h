// gather_nms_state: the host function shared by the backends and the kernel each backend supplies.
// It turns one stateful_nms_bounded step into the next state of a double-buffered NMS state, with
// nothing read back to the host.
#pragma once

#include <ATen/core/Tensor.h>

#include <tuple>

#include "bind.h"

namespace polarstream {

// Rows of an NMS state (capacity S) or of a sector's candidates (K rows): boxes [., D],
// extra [., E] (payload carried along, e.g. velocities), scores [.] (all of one floating dtype),
// labels [.] and ids [.] (int64; candidates have no ids).
struct NmsRows {
  at::Tensor boxes, extra, scores, labels, ids;
};

// The arguments of the kernel, checked and contiguous:
//   keep [S], removed [S], added [K], counts [3]: the stateful_nms_bounded step (int64);
//   state, num_candidates [] (valid candidates of the sweep so far), candidates;
//   score_threshold: rounded to the scores' dtype (rounded_score_threshold, csrc/host/nms.h): a
//   candidate j is valid when static_cast<double>(scores[j]) > score_threshold;
//   next, next_count [], next_num_candidates []: the buffers to write (no overlap with the inputs);
//   added_ids [K], removed_ids [S]: outputs.
// Row r of next is state row keep[r] (keep[r] < S), candidate keep[r] - S, or zeros with id -1
// (keep[r] = -1 or out of range). A valid candidate j gets the id num_candidates + (valid
// candidates before j). added_ids / removed_ids map added / removed to ids (-1 stays -1).
struct GatherNmsStateArgs {
  at::Tensor keep, removed, added, counts;
  NmsRows state;
  at::Tensor num_candidates;
  NmsRows candidates;
  double score_threshold;
  NmsRows next;
  at::Tensor next_count, next_num_candidates, added_ids, removed_ids;
};

using GatherNmsStateKernel = void (*)(const GatherNmsStateArgs& args);

std::tuple<at::Tensor, at::Tensor> gather_nms_state(
    GatherNmsStateKernel kernel, const at::Tensor& keep, const at::Tensor& removed,
    const at::Tensor& added, const at::Tensor& counts, const at::Tensor& kept_boxes,
    const at::Tensor& kept_extra, const at::Tensor& kept_scores, const at::Tensor& kept_labels,
    const at::Tensor& kept_ids, const at::Tensor& num_candidates, const at::Tensor& boxes,
    const at::Tensor& extra, const at::Tensor& scores, const at::Tensor& labels,
    double score_threshold, const at::Tensor& next_boxes, const at::Tensor& next_extra,
    const at::Tensor& next_scores, const at::Tensor& next_labels, const at::Tensor& next_ids,
    const at::Tensor& next_count, const at::Tensor& next_num_candidates);

}  // namespace polarstream
