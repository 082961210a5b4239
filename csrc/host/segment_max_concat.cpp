// Host function of polarstream::segment_max_concat: checks and the output.
#include "segment_max_concat.h"

#include <ATen/ops/empty.h>
#include <ATen/ops/stack.h>
#include <ATen/ops/zeros.h>
#include <c10/core/DeviceGuard.h>

#include "checks.h"

namespace polarstream {

namespace {

// offsets start at 0, never decrease and end at most at num_rows (one read-back).
void check_row_segment_values(const at::Tensor& offsets, int64_t num_rows) {
  const int64_t m = offsets.size(0) - 1;
  const at::Tensor smallest_step =
      m > 0 ? offsets.slice(0, 1).sub(offsets.slice(0, 0, m)).min() : at::zeros({}, offsets.options());
  const at::Tensor host = at::stack({offsets[0], offsets[m], smallest_step}).cpu();
  const int64_t* v = host.data_ptr<int64_t>();
  TORCH_CHECK(v[0] == 0 && v[1] <= num_rows,
              "offsets must start at 0 and end at most at feats.size(0) = ", num_rows, ", got ",
              v[0], " and ", v[1]);
  TORCH_CHECK(v[2] >= 0, "offsets must be non-decreasing");
}

}  // namespace

at::Tensor segment_max_concat(SegmentMaxConcatKernel kernel, const at::Tensor& feats_in,
                              const at::Tensor& offsets, bool check) {
  check_dim(feats_in, 2, "feats");
  check_floating(feats_in, "feats");
  check_dim(offsets, 1, "offsets");
  check_dtype(offsets, at::kLong, "offsets");
  TORCH_CHECK(offsets.size(0) >= 1, "offsets must have num_pillars + 1 >= 1 entries");
  check_same_device(feats_in, "feats", offsets, "offsets");
  const c10::DeviceGuard guard(feats_in.device());
  if (check) check_row_segment_values(offsets, feats_in.size(0));
  const at::Tensor feats = feats_in.contiguous();
  at::Tensor out = at::empty({feats.size(0), 2 * feats.size(1)}, feats.options());
  if (out.numel() > 0) kernel(feats, offsets.contiguous(), out);
  return out;
}

}  // namespace polarstream
