// Greedy rotated NMS over (state, new) box sets on CUDA; used by nms_bev and stateful_nms.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include "../nms_args.h"

namespace polarstream {

// Arguments as validated by check_nms_args. `split` also computes removed / added. Reads the
// output sizes back to the host once (the only synchronisation).
NmsOutputs nms_core_cuda(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                         const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
                         const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
                         double iou_threshold, bool fixed, int64_t cap, bool split);

}  // namespace polarstream
