// Greedy rotated NMS over (state, new) box sets on the CPU; used by nms_bev and stateful_nms.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include "../nms_args.h"

namespace polarstream {

// Arguments as validated by check_nms_args. `split` also computes removed / added.
NmsOutputs nms_core_cpu(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                        const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
                        const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
                        double iou_threshold, bool fixed, int64_t cap, bool split);

}  // namespace polarstream
