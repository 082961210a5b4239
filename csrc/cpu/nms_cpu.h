// The CPU NMS kernel (csrc/cpu/nms.cpp), shared by the CPU kernels of the three NMS ops.
#pragma once

#include "../host/nms.h"

namespace polarstream {

NmsOutputs nms_cpu(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                   const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
                   const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
                   double iou_threshold, bool fixed, int64_t cap, bool split);

}  // namespace polarstream
