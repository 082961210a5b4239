// Value checks of CSR pillar segments on the CPU (cheap there: one pass over order/offsets);
// the host function has already checked their shapes and dtypes.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <cstdint>

namespace polarstream {

inline void check_segments_cpu(const at::Tensor& order, const at::Tensor& offsets,
                               int64_t num_points) {
  TORCH_CHECK(order.is_contiguous() && offsets.is_contiguous(),
              "order and offsets must be contiguous");
  const int64_t* off = offsets.data_ptr<int64_t>();
  const int64_t m = offsets.size(0) - 1;
  TORCH_CHECK(off[0] == 0 && off[m] == order.size(0),
              "offsets must start at 0 and end at order.size(0)");
  for (int64_t p = 0; p < m; ++p) {
    TORCH_CHECK(off[p] <= off[p + 1], "offsets must be non-decreasing");
  }
  const int64_t* ord = order.data_ptr<int64_t>();
  for (int64_t j = 0; j < order.size(0); ++j) {
    TORCH_CHECK(ord[j] >= 0 && ord[j] < num_points, "order entries must index feats rows [0, ",
                num_points, "), got ", ord[j]);
  }
}

}  // namespace polarstream
