// pillar_segments: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <tuple>

#include "bind.h"

namespace polarstream {

// Fills offsets [num_pillars + 1] (zeros on entry) with the CSR offsets of the point -> pillar
// map inverse (int64, contiguous, not empty) and returns order, the points grouped by pillar in
// ascending index. Raises when an entry of inverse is outside [-1, num_pillars).
using PillarSegmentsKernel = at::Tensor (*)(const at::Tensor& inverse, int64_t num_pillars,
                                            at::Tensor& offsets);

std::tuple<at::Tensor, at::Tensor> pillar_segments(PillarSegmentsKernel kernel,
                                                   const at::Tensor& inverse, int64_t num_pillars);

}  // namespace polarstream
