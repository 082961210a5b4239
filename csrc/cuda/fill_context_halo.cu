// CUDA kernel of polarstream::fill_context_halo_: one thread per halo unit of
// csrc/context_halo.h (channels fastest for a channels_last buffer, so that neighbouring threads
// write neighbouring addresses), then, with a ReLU input, one per interior unit (in the same
// launch). A unit is 16 bytes of consecutive channels where channels are innermost and every
// tensor allows aligned vectors, else one element (a bias is read per element). 32-bit index
// arithmetic where it fits, with the interior's (b, c, row, col) from multiply-shift dividers
// (FastIndex4) instead of division (on an H200 the fused ReLU + halo fill of n <= 4 sectors
// became 24-32 % faster, still one element a thread). Without a ReLU input the interior is not
// touched.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include <vector>

#include "../context_halo.h"
#include "../host/fill_context_halo.h"
#include "cuda_utils.cuh"
#include "vec.cuh"

namespace polarstream {
namespace {

// Units of VEC channels (VEC > 1: channels innermost, every tensor in aligned vectors).
template <typename scalar_t, int VEC>
__global__ void fill_context_halo_kernel(ContextHalo<scalar_t> halo, uint32_t halo_units,
                                         uint32_t units, FastIndex4 interior) {
  const uint32_t stride = blockDim.x * gridDim.x;
  for (uint32_t e = blockIdx.x * blockDim.x + threadIdx.x; e < units; e += stride) {
    if (e < halo_units) {
      halo.template write<VEC, uint32_t>(e);
    } else {
      const Index4 p = interior(e - halo_units);
      halo.template write_interior_at<VEC>(p.b, p.c * VEC, p.row, p.col);
    }
  }
}

template <typename scalar_t>
__global__ void fill_context_halo_kernel_64(ContextHalo<scalar_t> halo, int64_t halo_size,
                                            int64_t size) {
  PS_CUDA_LOOP(e, size) {
    if (e < halo_size) {
      halo.template write<1, int64_t>(e);
    } else {
      halo.template write_interior<int64_t>(e - halo_size);
    }
  }
}

void fill_context_halo_cuda(const at::Tensor& padded, const c10::optional<at::Tensor>& trailing,
                            const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                            int64_t pad_cols, const c10::optional<at::Tensor>& relu_input,
                            const c10::optional<at::Tensor>& relu_bias) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, padded.scalar_type(),
                                  "fill_context_halo_", [&] {
    const ContextHalo<scalar_t> halo = context_halo<scalar_t>(padded, trailing, leading, pad_rows,
                                                              pad_cols, relu_input, relu_bias);
    const int64_t halo_size = halo.size(), size = halo_size + halo.interior_size();
    const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
    // 32-bit index arithmetic when the element count and the padded sizes fit (a grid-stride
    // index stays below size + the grid's threads, well under 2^32).
    const bool small = size < (int64_t(1) << 31) && padded.size(2) < (int64_t(1) << 31) &&
                       padded.size(3) < (int64_t(1) << 31);
    constexpr int kVec = vec_width<scalar_t>();
    const bool relu = relu_input.has_value() && relu_input->defined();
    std::vector<const at::Tensor*> tensors{&padded};
    if (relu) tensors.push_back(&*relu_input);
    for (const auto* rows : {&trailing, &leading}) {
      if (rows->has_value() && (*rows)->defined()) tensors.push_back(&**rows);
    }
    const bool vector = kVec > 1 && halo.channels_inner && vectorizable_along(tensors, 1, kVec);
    if (small && vector) {
      fill_context_halo_kernel<scalar_t, kVec><<<blocks_for(size / kVec), kThreads, 0, stream>>>(
          halo, static_cast<uint32_t>(halo_size / kVec), static_cast<uint32_t>(size / kVec),
          FastIndex4(halo.channels / kVec, halo.height, halo.width, true));
    } else if (small) {
      fill_context_halo_kernel<scalar_t, 1><<<blocks_for(size), kThreads, 0, stream>>>(
          halo, static_cast<uint32_t>(halo_size), static_cast<uint32_t>(size),
          FastIndex4(halo.channels, halo.height, halo.width, halo.channels_inner));
    } else {
      fill_context_halo_kernel_64<scalar_t><<<blocks_for(size), kThreads, 0, stream>>>(
          halo, halo_size, size);
    }
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("fill_context_halo_", with_kernel<fill_context_halo_, fill_context_halo_cuda>);
}

}  // namespace polarstream
