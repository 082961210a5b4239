// CUDA kernel of polarstream::stateful_nms_bounded: the kernels of csrc/cuda/nms_kernels.cuh over
// the whole (state capacity + candidates) sequence, with the valid rows, the cap and the counts on
// the device. Invalid rows rank last and start removed, so nothing is read back to the host and
// every launch has a size known on the host (the op can be captured in a CUDA graph).
#include <ATen/ops/add.h>
#include <ATen/ops/clamp.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/gt.h>
#include <ATen/ops/sum.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include "../host/nms.h"
#include "nms_kernels.cuh"

namespace polarstream {
namespace {

void bounded_nms_cuda(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                      const c10::optional<at::Tensor>& kept_labels, const at::Tensor& kept_count,
                      const at::Tensor& boxes, const at::Tensor& scores,
                      const c10::optional<at::Tensor>& labels, double score_threshold,
                      double iou_threshold, bool fixed, const at::Tensor& cap,
                      const BoundedNmsOutputs& out) {
  const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const int64_t first = kept_boxes.size(0);
  const int64_t n = first + boxes.size(0);
  const int64_t words = (n + kMaskTile - 1) / kMaskTile;
  TORCH_CHECK(words <= kMaxWords, "CUDA NMS takes at most ", kMaxWords * kMaskTile,
              " boxes (state capacity + candidates) at once, got ", n);
  if (n == 0) return;
  const at::TensorOptions long_options = boxes.options().dtype(at::kLong);
  // Device-side sizes: the valid state rows, all valid entries, and the cap (at most the state
  // capacity, which bounds keep).
  const at::Tensor state_count = kept_count.clamp(0, first);
  const at::Tensor num_valid = state_count.add(scores.gt(score_threshold).sum());
  const at::Tensor max_kept = cap.clamp(0, first);

  const bool class_aware = labels.has_value();
  const at::Tensor label_sets[2] = {class_aware ? kept_labels->to(at::kLong) : at::Tensor(),
                                    class_aware ? labels->to(at::kLong) : at::Tensor()};
  const at::Tensor* box_sets[2] = {&kept_boxes, &boxes};
  const at::Tensor* score_sets[2] = {&kept_scores, &scores};
  at::Tensor rank = at::zeros({n}, boxes.options().dtype(at::kInt));
  at::Tensor perm = at::empty({n}, long_options);
  at::Tensor sorted_labels = at::empty({class_aware ? n : 0}, long_options);
  at::Tensor mask = at::empty({n, words}, long_options);
  at::Tensor in_keep = at::empty({n}, boxes.options().dtype(at::kByte));

  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, boxes.scalar_type(),
                                  "stateful_nms_bounded", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    Sources<scalar_t> src =
        make_sources<scalar_t>(box_sets, score_sets, label_sets, fixed, class_aware);
    src.state_count = state_count.data_ptr<int64_t>();
    src.score_threshold = score_threshold;
    at::Tensor sorted = at::empty({n * static_cast<int64_t>(sizeof(geometry::Box<acc_t>))},
                                  boxes.options().dtype(at::kByte));
    auto* sorted_ptr = reinterpret_cast<geometry::Box<acc_t>*>(sorted.data_ptr<uint8_t>());
    int64_t* labels_ptr = class_aware ? sorted_labels.data_ptr<int64_t>() : nullptr;

    const dim3 rank_grid(blocks_for(n), static_cast<unsigned>((n + kRankTile - 1) / kRankTile));
    rank_kernel<scalar_t><<<rank_grid, kThreads, 0, stream>>>(src, rank.data_ptr<int32_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
    gather_kernel<scalar_t, acc_t><<<blocks_for(n), kThreads, 0, stream>>>(
        src, rank.data_ptr<int32_t>(), perm.data_ptr<int64_t>(), sorted_ptr, labels_ptr);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
    // Fixed mode: the valid state rows rank first and are never suppressed.
    const dim3 mask_grid(static_cast<unsigned>(words), static_cast<unsigned>(words));
    mask_kernel<acc_t><<<mask_grid, kMaskTile, 0, stream>>>(
        sorted_ptr, labels_ptr, n, words, 0, fixed ? state_count.data_ptr<int64_t>() : nullptr,
        static_cast<acc_t>(iou_threshold), reinterpret_cast<uint64_t*>(mask.data_ptr<int64_t>()));
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });

  const ScanOutputs scan_out{out.keep.data_ptr<int64_t>(), out.removed.data_ptr<int64_t>(),
                             out.added.data_ptr<int64_t>(), in_keep.data_ptr<uint8_t>(),
                             out.counts.data_ptr<int64_t>()};
  const ScanBounds bounds{num_valid.data_ptr<int64_t>(), max_kept.data_ptr<int64_t>(),
                          state_count.data_ptr<int64_t>()};
  scan_kernel<<<1, kScanThreads, static_cast<size_t>(words) * sizeof(uint64_t), stream>>>(
      reinterpret_cast<const uint64_t*>(mask.data_ptr<int64_t>()), n, words,
      perm.data_ptr<int64_t>(), first, first, true, scan_out, bounds);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("stateful_nms_bounded", with_kernel<stateful_nms_bounded, bounded_nms_cuda>);
}

}  // namespace polarstream
