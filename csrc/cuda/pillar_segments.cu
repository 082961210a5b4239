// CUDA kernel of polarstream::pillar_segments: stable radix sort of point indices by pillar.
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <cub/device/device_radix_sort.cuh>

#include "../host/pillar_segments.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

__global__ void segment_keys_kernel(const int64_t* __restrict__ inverse, int64_t n,
                                    int64_t num_pillars, int64_t* __restrict__ keys,
                                    int64_t* __restrict__ values, int64_t* __restrict__ error) {
  PS_CUDA_LOOP(i, n) {
    const int64_t k = inverse[i];
    if (k < -1 || k >= num_pillars) *error = 1;
    keys[i] = (k < 0 || k >= num_pillars) ? num_pillars : k;
    values[i] = i;
  }
}

// offsets[p] = first position of pillar p in the sorted keys (lower bound), p in [0, M].
__global__ void lower_bounds_kernel(const int64_t* __restrict__ sorted, int64_t n,
                                    int64_t num_pillars, int64_t* __restrict__ offsets) {
  PS_CUDA_LOOP(p, num_pillars + 1) {
    int64_t lo = 0, hi = n;
    while (lo < hi) {
      const int64_t mid = (lo + hi) / 2;
      if (sorted[mid] < p) lo = mid + 1; else hi = mid;
    }
    offsets[p] = lo;
  }
}

at::Tensor pillar_segments_cuda(const at::Tensor& inverse, int64_t num_pillars,
                                at::Tensor& offsets) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const int64_t n = inverse.size(0);
  TORCH_CHECK(n < (int64_t(1) << 31), "pillar_segments supports fewer than 2^31 points");
  const auto opts = inverse.options();

  at::Tensor keys_in = at::empty({n}, opts), keys_out = at::empty({n}, opts);
  at::Tensor values_in = at::empty({n}, opts), order = at::empty({n}, opts);
  at::Tensor info = at::zeros({2}, opts);  // (error, num_valid)
  segment_keys_kernel<<<blocks_for(n), kThreads, 0, stream>>>(
      inverse.data_ptr<int64_t>(), n, num_pillars, keys_in.data_ptr<int64_t>(),
      values_in.data_ptr<int64_t>(), info.data_ptr<int64_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  int end_bit = 1;
  while (end_bit < 63 && (num_pillars >> end_bit) != 0) ++end_bit;
  auto* kin = reinterpret_cast<uint64_t*>(keys_in.data_ptr<int64_t>());
  auto* kout = reinterpret_cast<uint64_t*>(keys_out.data_ptr<int64_t>());
  size_t bytes = 0;
  C10_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(nullptr, bytes, kin, kout,
                                                 values_in.data_ptr<int64_t>(),
                                                 order.data_ptr<int64_t>(), static_cast<int>(n), 0,
                                                 end_bit, stream));
  at::Tensor temp = at::empty({static_cast<int64_t>(bytes)}, opts.dtype(at::kByte));
  C10_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(temp.data_ptr(), bytes, kin, kout,
                                                 values_in.data_ptr<int64_t>(),
                                                 order.data_ptr<int64_t>(), static_cast<int>(n), 0,
                                                 end_bit, stream));
  lower_bounds_kernel<<<blocks_for(num_pillars + 1), kThreads, 0, stream>>>(
      keys_out.data_ptr<int64_t>(), n, num_pillars, offsets.data_ptr<int64_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  C10_CUDA_CHECK(cudaMemcpyAsync(info.data_ptr<int64_t>() + 1,
                                 offsets.data_ptr<int64_t>() + num_pillars, sizeof(int64_t),
                                 cudaMemcpyDeviceToDevice, stream));
  const at::Tensor host_info = info.cpu();  // one synchronisation: validation + output size
  TORCH_CHECK(host_info.data_ptr<int64_t>()[0] == 0,
              "inverse must be -1 or in [0, num_pillars=", num_pillars, ")");
  return order.narrow(0, 0, host_info.data_ptr<int64_t>()[1]);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("pillar_segments", with_kernel<pillar_segments, pillar_segments_cuda>);
}

}  // namespace polarstream
