// CUDA kernel of polarstream::fill_context_halo_: one thread per halo element of
// csrc/context_halo.h (channels fastest for a channels_last buffer, so that neighbouring threads
// write neighbouring addresses); the interior is not touched.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../context_halo.h"
#include "../host/fill_context_halo.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
__global__ void fill_context_halo_kernel(ContextHalo<scalar_t> halo, int64_t size) {
  PS_CUDA_LOOP(e, size) { halo.write(e); }
}

void fill_context_halo_cuda(const at::Tensor& padded, const c10::optional<at::Tensor>& trailing,
                            const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                            int64_t pad_cols) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, padded.scalar_type(),
                                  "fill_context_halo_", [&] {
    const ContextHalo<scalar_t> halo =
        context_halo<scalar_t>(padded, trailing, leading, pad_rows, pad_cols);
    const int64_t size = halo.size();
    fill_context_halo_kernel<scalar_t>
        <<<blocks_for(size), kThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(halo, size);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("fill_context_halo_", with_kernel<fill_context_halo_, fill_context_halo_cuda>);
}

}  // namespace polarstream
