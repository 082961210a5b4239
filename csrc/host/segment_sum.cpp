// Host function of polarstream::segment_sum: checks (segment values too, unless check is false)
// and the sums.
#include "segment_sum.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>

#include "checks.h"

namespace polarstream {

at::Tensor segment_sum(SegmentSumKernel kernel, const at::Tensor& feats_in, const at::Tensor& order,
                       const at::Tensor& offsets, bool check) {
  check_segment_reduce_args(feats_in, order, offsets);
  const c10::DeviceGuard guard(feats_in.device());
  if (check) check_segment_values(order, offsets, feats_in.size(0));
  const at::Tensor feats = feats_in.contiguous();
  at::Tensor out = at::empty({offsets.size(0) - 1, feats.size(1)}, feats.options());
  kernel(feats, order.contiguous(), offsets.contiguous(), out);
  return out;
}

}  // namespace polarstream
