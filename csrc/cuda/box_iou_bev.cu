// CUDA kernel of polarstream::box_iou_bev: exact IoU / IoF of rotated BEV boxes, one pair per
// thread (pairs whose circumscribed circles are apart return after a few flops).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include "../box_layout.h"
#include "../host/box_iou_bev.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
__global__ void iou_kernel(const scalar_t* a, BoxLayout la, const scalar_t* b, BoxLayout lb,
                           int64_t m, int64_t pairs, bool aligned, bool iof, scalar_t* out) {
  using acc_t = at::opmath_type<scalar_t>;
  PS_CUDA_LOOP(k, pairs) {
    const int64_t i = aligned ? k : k / m;
    const int64_t j = aligned ? k : k - i * m;
    out[k] = static_cast<scalar_t>(
        geometry::overlap(load_box<acc_t>(a, la, i), load_box<acc_t>(b, lb, j), iof));
  }
}

void iou_cuda(const at::Tensor& boxes1, const at::Tensor& boxes2, bool aligned, bool iof,
              at::Tensor& out) {
  const int64_t pairs = out.numel();
  const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, boxes1.scalar_type(), "box_iou_bev", [&] {
    iou_kernel<scalar_t><<<blocks_for(pairs), kThreads, 0, stream>>>(
        boxes1.data_ptr<scalar_t>(), box_layout(boxes1), boxes2.data_ptr<scalar_t>(),
        box_layout(boxes2), boxes2.size(0), pairs, aligned, iof, out.data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("box_iou_bev", with_kernel<box_iou_bev, iou_cuda>);
}

}  // namespace polarstream
