// Host function of polarstream::pillar_segments: checks, inverse as int64 and the offsets.
#include "pillar_segments.h"

#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

std::tuple<at::Tensor, at::Tensor> pillar_segments(PillarSegmentsKernel kernel,
                                                   const at::Tensor& inverse_in,
                                                   int64_t num_pillars) {
  check_dim(inverse_in, 1, "inverse");
  check_integral(inverse_in, "inverse");
  TORCH_CHECK(num_pillars >= 0, "num_pillars must be non-negative, got ", num_pillars);
  const c10::DeviceGuard guard(inverse_in.device());
  const at::Tensor inverse = inverse_in.to(at::kLong).contiguous();
  at::Tensor offsets = at::zeros({num_pillars + 1}, inverse.options());
  if (inverse.size(0) == 0) return {at::empty({0}, inverse.options()), offsets};
  at::Tensor order = kernel(inverse, num_pillars, offsets);
  return {order, offsets};
}

}  // namespace polarstream
