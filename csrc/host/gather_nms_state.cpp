// Host function of polarstream::gather_nms_state: shape, dtype, device and overlap checks of the
// step, the state, the candidates and the buffers to write, the score threshold rounded as
// stateful_nms_bounded rounds it (rounded_score_threshold) and the id outputs.
#include "gather_nms_state.h"

#include <ATen/MemoryOverlap.h>
#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <cmath>
#include <utility>
#include <vector>

#include "checks.h"
#include "nms.h"

namespace polarstream {
namespace {

using Named = std::pair<const at::Tensor*, const char*>;

void check_shape(const at::Tensor& t, const char* name, c10::IntArrayRef shape,
                 at::ScalarType dtype, const at::Tensor& device_of) {
  TORCH_CHECK(t.sizes() == shape, name, " must have shape ", shape, ", got ", t.sizes());
  check_dtype(t, dtype, name);
  check_same_device(t, name, device_of, "kept_boxes");
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> gather_nms_state(
    GatherNmsStateKernel kernel, const at::Tensor& keep, const at::Tensor& removed,
    const at::Tensor& added, const at::Tensor& counts, const at::Tensor& kept_boxes,
    const at::Tensor& kept_extra, const at::Tensor& kept_scores, const at::Tensor& kept_labels,
    const at::Tensor& kept_ids, const at::Tensor& num_candidates, const at::Tensor& boxes,
    const at::Tensor& extra, const at::Tensor& scores, const at::Tensor& labels,
    double score_threshold, const at::Tensor& next_boxes, const at::Tensor& next_extra,
    const at::Tensor& next_scores, const at::Tensor& next_labels, const at::Tensor& next_ids,
    const at::Tensor& next_count, const at::Tensor& next_num_candidates) {
  check_dim(kept_boxes, 2, "kept_boxes");
  check_floating(kept_boxes, "kept_boxes");
  check_dim(kept_extra, 2, "kept_extra");
  TORCH_CHECK(!std::isnan(score_threshold), "score_threshold must not be NaN");
  const at::ScalarType real = kept_boxes.scalar_type(), index = at::kLong;
  const int64_t s = kept_boxes.size(0), k = boxes.dim() == 2 ? boxes.size(0) : -1;
  const int64_t d = kept_boxes.size(1), e = kept_extra.size(1);
  TORCH_CHECK(k >= 0, "boxes must have 2 dimensions, got shape ", boxes.sizes());
  const at::Tensor& on = kept_boxes;
  check_shape(keep, "keep", {s}, index, on);
  check_shape(removed, "removed", {s}, index, on);
  check_shape(added, "added", {k}, index, on);
  check_shape(counts, "counts", {3}, index, on);
  check_shape(kept_extra, "kept_extra", {s, e}, real, on);
  check_shape(kept_scores, "kept_scores", {s}, real, on);
  check_shape(kept_labels, "kept_labels", {s}, index, on);
  check_shape(kept_ids, "kept_ids", {s}, index, on);
  check_shape(num_candidates, "num_candidates", {}, index, on);
  check_shape(boxes, "boxes", {k, d}, real, on);
  check_shape(extra, "extra", {k, e}, real, on);
  check_shape(scores, "scores", {k}, real, on);
  check_shape(labels, "labels", {k}, index, on);
  check_shape(next_boxes, "next_boxes", {s, d}, real, on);
  check_shape(next_extra, "next_extra", {s, e}, real, on);
  check_shape(next_scores, "next_scores", {s}, real, on);
  check_shape(next_labels, "next_labels", {s}, index, on);
  check_shape(next_ids, "next_ids", {s}, index, on);
  check_shape(next_count, "next_count", {}, index, on);
  check_shape(next_num_candidates, "next_num_candidates", {}, index, on);

  // The buffers written must be contiguous and disjoint from everything else: the state is
  // double-buffered, the op never updates in place.
  const std::vector<Named> written = {
      {&next_boxes, "next_boxes"}, {&next_extra, "next_extra"}, {&next_scores, "next_scores"},
      {&next_labels, "next_labels"}, {&next_ids, "next_ids"}, {&next_count, "next_count"},
      {&next_num_candidates, "next_num_candidates"}};
  const std::vector<Named> read = {
      {&keep, "keep"}, {&removed, "removed"}, {&added, "added"}, {&counts, "counts"},
      {&kept_boxes, "kept_boxes"}, {&kept_extra, "kept_extra"}, {&kept_scores, "kept_scores"},
      {&kept_labels, "kept_labels"}, {&kept_ids, "kept_ids"},
      {&num_candidates, "num_candidates"}, {&boxes, "boxes"}, {&extra, "extra"},
      {&scores, "scores"}, {&labels, "labels"}};
  for (size_t i = 0; i < written.size(); ++i) {
    const auto& [out, out_name] = written[i];
    TORCH_CHECK(out->is_contiguous(), out_name, " must be contiguous");
    std::vector<Named> others(read);
    others.insert(others.end(), written.begin() + i + 1, written.end());
    for (const auto& [other, other_name] : others) {
      const at::MemOverlapStatus overlap = at::get_overlap_status(*out, *other);
      TORCH_CHECK(overlap != at::MemOverlapStatus::Full &&
                      overlap != at::MemOverlapStatus::Partial,
                  out_name, " must not share memory with ", other_name,
                  " (the next state goes to the other buffer set)");
    }
  }

  const c10::DeviceGuard guard(on.device());
  const auto long_options = on.options().dtype(index);
  const GatherNmsStateArgs args{
      keep.contiguous(), removed.contiguous(), added.contiguous(), counts.contiguous(),
      NmsRows{kept_boxes.contiguous(), kept_extra.contiguous(), kept_scores.contiguous(),
              kept_labels.contiguous(), kept_ids.contiguous()},
      num_candidates,
      NmsRows{boxes.contiguous(), extra.contiguous(), scores.contiguous(), labels.contiguous(),
              at::Tensor()},
      rounded_score_threshold(scores.scalar_type(), score_threshold),
      NmsRows{next_boxes, next_extra, next_scores, next_labels, next_ids},
      next_count,
      next_num_candidates,
      at::empty({k}, long_options),
      at::empty({s}, long_options)};
  kernel(args);
  return {args.added_ids, args.removed_ids};
}

}  // namespace polarstream
