// heatmap_top_k: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <tuple>

#include "bind.h"

namespace polarstream {

// Writes scores [B, k] (heatmap's dtype) and index [B, k] int64: per sample b, the k largest
// sigmoid(heatmap[b]) over the flattened [C, H, W] entries (1 <= k <= C * H * W, B >= 1), in
// descending order, and their flat indices.
using HeatmapTopKKernel = void (*)(const at::Tensor& heatmap, int64_t k, at::Tensor& scores,
                                   at::Tensor& index);

std::tuple<at::Tensor, at::Tensor> heatmap_top_k(HeatmapTopKKernel kernel,
                                                 const at::Tensor& heatmap, int64_t k);

}  // namespace polarstream
