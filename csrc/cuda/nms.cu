// CUDA kernel of polarstream::nms_bev and polarstream::stateful_nms (csrc/cuda/nms_kernels.cuh
// holds the kernels), with the output sizes read back to the host once.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../host/nms.h"
#include "nms_kernels.cuh"

namespace polarstream {
namespace {

// Reads the output sizes back to the host once (the only synchronisation).
NmsOutputs nms_cuda(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                    const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
                    const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
                    double iou_threshold, bool fixed, int64_t cap, bool split) {
  const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const int64_t first = kept_boxes.size(0);
  const int64_t n = first + boxes.size(0);
  const int64_t words = mask_words(n);
  const size_t scan_shared = static_cast<size_t>(words) * sizeof(uint64_t);
  const at::TensorOptions long_options = boxes.options().dtype(at::kLong);
  NmsOutputs out{at::empty({std::min(n, cap)}, long_options),
                 at::empty({split ? first : 0}, long_options),
                 at::empty({split ? n - first : 0}, long_options)};
  if (n == 0) return out;

  const SortedMasks sorted = sort_and_mask(kept_boxes, kept_scores, kept_labels, boxes, scores,
                                           labels, iou_threshold, fixed, nullptr, 0.0, nullptr,
                                           stream);
  at::Tensor in_keep = at::empty({split ? n : 0}, boxes.options().dtype(at::kByte));
  at::Tensor counts = at::empty({3}, long_options);

  const ScanOutputs scan_out{out.keep.data_ptr<int64_t>(),
                             split ? out.removed.data_ptr<int64_t>() : nullptr,
                             split ? out.added.data_ptr<int64_t>() : nullptr,
                             split ? in_keep.data_ptr<uint8_t>() : nullptr,
                             counts.data_ptr<int64_t>(), false};
  scan_kernel<<<1, kScanThreads, scan_shared, stream>>>(
      reinterpret_cast<const uint64_t*>(sorted.mask.data_ptr<int64_t>()), n, words,
      sorted.perm.data_ptr<int64_t>(), first, cap, split, scan_out, ScanBounds{});
  C10_CUDA_KERNEL_LAUNCH_CHECK();

  // The one host synchronisation: the number of kept and of removed boxes.
  const at::Tensor host_counts = counts.cpu();
  const int64_t num_kept = host_counts.data_ptr<int64_t>()[0];
  const int64_t num_removed = host_counts.data_ptr<int64_t>()[1];
  out.keep = out.keep.narrow(0, 0, num_kept);
  if (split) {
    out.removed = out.removed.narrow(0, 0, num_removed);
    out.added = out.added.narrow(0, 0, num_kept - (first - num_removed));
  }
  return out;
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("nms_bev", with_kernel<nms_bev, nms_cuda>);
  m.impl("stateful_nms", with_kernel<stateful_nms, nms_cuda>);
}

}  // namespace polarstream
