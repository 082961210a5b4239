// Host function of polarstream::segment_max_concat: checks and the output.
#include "segment_max_concat.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>

#include "checks.h"

namespace polarstream {

at::Tensor segment_max_concat(SegmentMaxConcatKernel kernel, const at::Tensor& feats_in,
                              const at::Tensor& offsets, bool check) {
  check_row_segment_args(feats_in, offsets);
  const c10::DeviceGuard guard(feats_in.device());
  if (check) check_row_segment_values(offsets, feats_in.size(0));
  const at::Tensor feats = feats_in.contiguous();
  at::Tensor out = at::empty({feats.size(0), 2 * feats.size(1)}, feats.options());
  if (out.numel() > 0) kernel(feats, offsets.contiguous(), out);
  return out;
}

}  // namespace polarstream
