// Host function of polarstream::box_iou_bev: checks the boxes and allocates the overlaps.
#include "box_iou_bev.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

at::Tensor box_iou_bev(BoxIouKernel kernel, const at::Tensor& boxes1, const at::Tensor& boxes2,
                       bool aligned, bool iof) {
  check_boxes(boxes1, "boxes1");
  check_boxes(boxes2, "boxes2");
  check_same_device(boxes1, "boxes1", boxes2, "boxes2");
  TORCH_CHECK(boxes1.scalar_type() == boxes2.scalar_type(),
              "boxes1 and boxes2 must have the same dtype, got ", boxes1.scalar_type(), " and ",
              boxes2.scalar_type());
  TORCH_CHECK(!aligned || boxes1.size(0) == boxes2.size(0),
              "aligned=True needs as many boxes1 as boxes2, got ", boxes1.size(0), " and ",
              boxes2.size(0));
  const c10::DeviceGuard guard(boxes1.device());
  at::Tensor out = aligned ? at::empty({boxes1.size(0)}, boxes1.options())
                           : at::empty({boxes1.size(0), boxes2.size(0)}, boxes1.options());
  if (out.numel() > 0) kernel(boxes1, boxes2, aligned, iof, out);
  return out;
}

}  // namespace polarstream
