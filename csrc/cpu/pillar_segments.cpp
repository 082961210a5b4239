// CPU kernel of polarstream::pillar_segments: CSR view (order, offsets) of a point -> pillar map.
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include <vector>

#include "../host/pillar_segments.h"

namespace polarstream {
namespace {

at::Tensor pillar_segments_cpu(const at::Tensor& inverse, int64_t num_pillars,
                               at::Tensor& offsets) {
  const int64_t n = inverse.size(0);
  const int64_t* inv = inverse.data_ptr<int64_t>();
  int64_t* off = offsets.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i) {
    TORCH_CHECK(inv[i] >= -1 && inv[i] < num_pillars, "inverse must be -1 or in [0, num_pillars=",
                num_pillars, "), got ", inv[i], " at index ", i);
    if (inv[i] >= 0) ++off[inv[i] + 1];
  }
  for (int64_t p = 0; p < num_pillars; ++p) off[p + 1] += off[p];
  at::Tensor order = at::empty({off[num_pillars]}, inverse.options());
  int64_t* ord = order.data_ptr<int64_t>();
  std::vector<int64_t> cursor(off, off + num_pillars);
  for (int64_t i = 0; i < n; ++i) {
    if (inv[i] >= 0) ord[cursor[inv[i]]++] = i;
  }
  return order;
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("pillar_segments", with_kernel<pillar_segments, pillar_segments_cpu>);
}

}  // namespace polarstream
