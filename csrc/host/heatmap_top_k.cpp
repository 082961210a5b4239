// Host function of polarstream::heatmap_top_k: checks the heat map and k, and allocates the
// scores and indices.
#include "heatmap_top_k.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

std::tuple<at::Tensor, at::Tensor> heatmap_top_k(HeatmapTopKKernel kernel,
                                                 const at::Tensor& heatmap, int64_t k) {
  check_dim(heatmap, 4, "heatmap");
  check_floating(heatmap, "heatmap");
  const int64_t batch = heatmap.size(0);
  const int64_t entries = heatmap.size(1) * heatmap.size(2) * heatmap.size(3);
  TORCH_CHECK_VALUE(0 <= k && k <= entries, "k must lie in [0, C * H * W] = [0, ", entries,
                    "], got ", k);
  const c10::DeviceGuard guard(heatmap.device());
  at::Tensor scores = at::empty({batch, k}, heatmap.options());
  at::Tensor index = at::empty({batch, k}, heatmap.options().dtype(at::kLong));
  if (batch > 0 && k > 0) kernel(heatmap, k, scores, index);
  return {scores, index};
}

}  // namespace polarstream
