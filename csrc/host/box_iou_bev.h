// box_iou_bev: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include "bind.h"

namespace polarstream {

// Writes the overlaps of boxes1 and boxes2 (checked, same dtype) to out: [N] of the aligned
// pairs, or [N, M] of every pair. out is not empty.
using BoxIouKernel = void (*)(const at::Tensor& boxes1, const at::Tensor& boxes2, bool aligned,
                              bool iof, at::Tensor& out);

at::Tensor box_iou_bev(BoxIouKernel kernel, const at::Tensor& boxes1, const at::Tensor& boxes2,
                       bool aligned, bool iof);

}  // namespace polarstream
