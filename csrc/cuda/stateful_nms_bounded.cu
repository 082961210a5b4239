// CUDA kernel of polarstream::stateful_nms_bounded: the kernels of csrc/cuda/nms_kernels.cuh over
// the whole (state capacity + candidates) sequence, with the valid rows, the cap and the counts on
// the device. Invalid rows rank last and start removed, so nothing is read back to the host and
// every launch has a size known on the host (the op can be captured in a CUDA graph). The scan
// kernel also writes the -1 padding of the outputs, which the host leaves unfilled.
#include <ATen/ops/empty.h>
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
  const int64_t words = mask_words(n);  // state capacity + candidates
  if (n == 0) {
    out.counts.zero_();
    return;
  }
  // Device-side sizes, with no launch of their own: the kernels clamp the valid state rows
  // (kept_count) and the cap into [0, S] where they read them, a candidate is valid by the rule
  // of both backends (above the threshold rounded to the scores' dtype), and the rank kernel
  // counts all valid entries into num_valid.
  const at::Tensor num_valid = at::empty({1}, kept_count.options());
  const SortedMasks sorted =
      sort_and_mask(kept_boxes, kept_scores, kept_labels, boxes, scores, labels, iou_threshold,
                    fixed, kept_count.data_ptr<int64_t>(),
                    rounded_score_threshold(scores.scalar_type(), score_threshold),
                    num_valid.data_ptr<int64_t>(), stream);
  at::Tensor in_keep = at::empty({n}, boxes.options().dtype(at::kByte));

  const ScanOutputs scan_out{out.keep.data_ptr<int64_t>(), out.removed.data_ptr<int64_t>(),
                             out.added.data_ptr<int64_t>(), in_keep.data_ptr<uint8_t>(),
                             out.counts.data_ptr<int64_t>(), true};
  const ScanBounds bounds{num_valid.data_ptr<int64_t>(), cap.data_ptr<int64_t>(),
                          kept_count.data_ptr<int64_t>()};
  scan_kernel<<<1, kScanThreads, static_cast<size_t>(words) * sizeof(uint64_t), stream>>>(
      reinterpret_cast<const uint64_t*>(sorted.mask.data_ptr<int64_t>()), n, words,
      sorted.perm.data_ptr<int64_t>(), first, first, true, scan_out, bounds);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("stateful_nms_bounded", with_kernel<stateful_nms_bounded, bounded_nms_cuda>);
}

}  // namespace polarstream
