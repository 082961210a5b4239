// CPU kernel of polarstream::heatmap_top_k: torch.sigmoid then torch.topk, what the decoding
// ran before the op existed (equal scores come in torch.topk's order).
#include <ATen/ATen.h>
#include <torch/library.h>

#include "../host/heatmap_top_k.h"

namespace polarstream {
namespace {

void heatmap_top_k_cpu(const at::Tensor& heatmap, int64_t k, at::Tensor& scores,
                       at::Tensor& index) {
  const auto [values, indices] =
      at::sigmoid(heatmap).reshape({heatmap.size(0), -1}).topk(k, 1);
  scores.copy_(values);
  index.copy_(indices);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("heatmap_top_k", with_kernel<heatmap_top_k, heatmap_top_k_cpu>);
}

}  // namespace polarstream
