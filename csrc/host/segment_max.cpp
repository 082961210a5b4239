// Host function of polarstream::segment_max: checks (segment values too, unless check is false)
// and the max / argmax outputs.
#include "segment_max.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>

#include "checks.h"

namespace polarstream {

std::tuple<at::Tensor, at::Tensor> segment_max(SegmentMaxKernel kernel, const at::Tensor& feats_in,
                                               const at::Tensor& order, const at::Tensor& offsets,
                                               bool check) {
  check_segment_reduce_args(feats_in, order, offsets);
  const c10::DeviceGuard guard(feats_in.device());
  if (check) check_segment_values(order, offsets, feats_in.size(0));
  const at::Tensor feats = feats_in.contiguous();
  const int64_t m = offsets.size(0) - 1;
  at::Tensor out = at::empty({m, feats.size(1)}, feats.options());
  at::Tensor argmax = at::empty({m, feats.size(1)}, feats.options().dtype(at::kLong));
  kernel(feats, order.contiguous(), offsets.contiguous(), out, argmax);
  return {out, argmax};
}

}  // namespace polarstream
