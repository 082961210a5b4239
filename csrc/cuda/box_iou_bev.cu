// CUDA kernel of polarstream::box_iou_bev: exact IoU / IoF of rotated BEV boxes, one pair per
// thread (pairs whose circumscribed circles are apart return after a few flops).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../box_args.h"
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

at::Tensor box_iou_bev_cuda(const at::Tensor& boxes1, const at::Tensor& boxes2, bool aligned,
                            bool iof) {
  check_boxes(boxes1, "boxes1");
  check_boxes(boxes2, "boxes2");
  check_same_device(boxes1, "boxes1", boxes2, "boxes2");
  TORCH_CHECK(boxes1.scalar_type() == boxes2.scalar_type(),
              "boxes1 and boxes2 must have the same dtype, got ", boxes1.scalar_type(), " and ",
              boxes2.scalar_type());
  TORCH_CHECK(!aligned || boxes1.size(0) == boxes2.size(0),
              "aligned=True needs as many boxes1 as boxes2, got ", boxes1.size(0), " and ",
              boxes2.size(0));
  c10::cuda::CUDAGuard guard(boxes1.device());
  at::Tensor out = aligned ? at::empty({boxes1.size(0)}, boxes1.options())
                           : at::empty({boxes1.size(0), boxes2.size(0)}, boxes1.options());
  const int64_t pairs = out.numel();
  if (pairs == 0) return out;
  const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, boxes1.scalar_type(), "box_iou_bev", [&] {
    iou_kernel<scalar_t><<<blocks_for(pairs), kThreads, 0, stream>>>(
        boxes1.data_ptr<scalar_t>(), box_layout(boxes1), boxes2.data_ptr<scalar_t>(),
        box_layout(boxes2), boxes2.size(0), pairs, aligned, iof, out.data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return out;
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("box_iou_bev", &box_iou_bev_cuda);
}

}  // namespace polarstream
