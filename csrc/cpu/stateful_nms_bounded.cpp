// CPU kernel of polarstream::stateful_nms_bounded: the valid rows of the state and of the new
// candidates go through the CPU NMS kernel (csrc/cpu/nms.cpp), and its results are written into
// the fixed-size outputs with their indices mapped back.
#include <ATen/ops/nonzero.h>
#include <torch/library.h>

#include <algorithm>

#include "../host/nms.h"
#include "nms_cpu.h"

namespace polarstream {
namespace {

// Writes `values` (int64) into the first entries of `out` and -1 into the others.
void write_padded(const at::Tensor& out, const at::Tensor& values) {
  const int64_t count = values.numel();
  if (count > 0) out.narrow(0, 0, count).copy_(values);
  out.narrow(0, count, out.numel() - count).fill_(-1);
}

void bounded_nms_cpu(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                     const c10::optional<at::Tensor>& kept_labels, const at::Tensor& kept_count,
                     const at::Tensor& boxes, const at::Tensor& scores,
                     const c10::optional<at::Tensor>& labels, double score_threshold,
                     double iou_threshold, bool fixed, const at::Tensor& cap,
                     const BoundedNmsOutputs& out) {
  const int64_t capacity = kept_boxes.size(0);
  const int64_t count = std::clamp<int64_t>(kept_count.item<int64_t>(), 0, capacity);
  const at::Tensor valid = at::nonzero(scores_above(scores, score_threshold)).flatten();
  const int64_t num_valid = valid.size(0);
  const int64_t max_kept =
      std::min({std::max<int64_t>(cap.item<int64_t>(), 0), capacity, count + num_valid});
  c10::optional<at::Tensor> state_labels, new_labels;
  if (labels.has_value()) {
    state_labels = kept_labels->narrow(0, 0, count);
    new_labels = labels->index_select(0, valid);
  }
  const NmsOutputs step =
      nms_cpu(kept_boxes.narrow(0, 0, count), kept_scores.narrow(0, 0, count), state_labels,
              boxes.index_select(0, valid), scores.index_select(0, valid), new_labels,
              iou_threshold, fixed, max_kept, true);
  // keep: state rows stay, new candidate v becomes capacity + valid[v]
  const int64_t* kept = step.keep.data_ptr<int64_t>();
  const int64_t* valid_rows = valid.data_ptr<int64_t>();
  int64_t* keep_out = out.keep.data_ptr<int64_t>();
  for (int64_t i = 0; i < capacity; ++i) {
    keep_out[i] = i >= step.keep.size(0) ? -1
                  : kept[i] < count      ? kept[i]
                                         : capacity + valid_rows[kept[i] - count];
  }
  write_padded(out.removed, step.removed);
  write_padded(out.added, valid.index_select(0, step.added));
  int64_t* counts = out.counts.data_ptr<int64_t>();
  counts[0] = step.keep.size(0);
  counts[1] = step.removed.size(0);
  counts[2] = step.added.size(0);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("stateful_nms_bounded", with_kernel<stateful_nms_bounded, bounded_nms_cpu>);
}

}  // namespace polarstream
