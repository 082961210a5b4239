// CUDA kernel of polarstream::pillar_index: keys -> stable radix sort -> run heads -> CSR.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <cub/device/device_radix_sort.cuh>
#include <cub/device/device_scan.cuh>

#include "../host/pillar_index.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

int bit_width(uint64_t v) {
  int bits = 1;
  while (bits < 64 && (v >> bits) != 0) ++bits;
  return bits;
}

template <typename scalar_t>
__global__ void point_keys_kernel(const scalar_t* __restrict__ points, int64_t n, int64_t stride0,
                                  int64_t stride1, const int64_t* __restrict__ batch, GridSpec g,
                                  uint64_t sentinel, uint64_t* __restrict__ keys,
                                  int64_t* __restrict__ values, int64_t* __restrict__ inverse) {
  const int64_t cells = g.rows * g.cols;
  PS_CUDA_LOOP(i, n) {
    const scalar_t* p = points + i * stride0;
    const int64_t cell = g.cell_of(static_cast<double>(p[0]), static_cast<double>(p[stride1]),
                                   static_cast<double>(p[2 * stride1]));
    keys[i] = cell < 0 ? sentinel : static_cast<uint64_t>((batch ? batch[i] * cells : 0) + cell);
    values[i] = i;
    inverse[i] = -1;
  }
}

// head[i] = 1 where a new pillar starts in the sorted keys; info[0] = number of kept points.
__global__ void run_heads_kernel(const uint64_t* __restrict__ keys, int64_t n, uint64_t sentinel,
                                 int64_t* __restrict__ head, int64_t* __restrict__ info) {
  PS_CUDA_LOOP(i, n) {
    const uint64_t k = keys[i];
    const bool valid = k != sentinel;
    head[i] = valid && (i == 0 || keys[i - 1] != k) ? 1 : 0;
    if (valid && (i == n - 1 || keys[i + 1] == sentinel)) info[0] = i + 1;
  }
}

__global__ void pillars_kernel(const uint64_t* __restrict__ keys,
                               const int64_t* __restrict__ order,
                               const int64_t* __restrict__ pillar_plus_one, int64_t num_valid,
                               int64_t num_pillars, int64_t rows, int64_t cols,
                               int32_t* __restrict__ coords, int64_t* __restrict__ offsets,
                               int64_t* __restrict__ inverse) {
  const uint64_t cells = static_cast<uint64_t>(rows * cols);
  PS_CUDA_LOOP(i, num_valid) {
    const int64_t pid = pillar_plus_one[i] - 1;
    inverse[order[i]] = pid;
    const uint64_t k = keys[i];
    if (i == 0 || keys[i - 1] != k) {
      coords[3 * pid + 0] = static_cast<int32_t>(k / cells);
      coords[3 * pid + 1] = static_cast<int32_t>((k % cells) / cols);
      coords[3 * pid + 2] = static_cast<int32_t>(k % cols);
      offsets[pid] = i;
    }
    if (i == num_valid - 1) offsets[num_pillars] = num_valid;
  }
}

__global__ void counts_kernel(const int64_t* __restrict__ offsets, int64_t m,
                              int32_t* __restrict__ counts) {
  PS_CUDA_LOOP(p, m) { counts[p] = static_cast<int32_t>(offsets[p + 1] - offsets[p]); }
}

PillarIndexOutputs pillar_index_cuda(const at::Tensor& points, const at::Tensor& batch,
                                     const GridSpec& g, int64_t batch_size) {
  const int64_t n = points.size(0);
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const int64_t cells = g.rows * g.cols;
  const auto long_opts = points.options().dtype(at::kLong);
  at::Tensor inverse = at::empty({n}, long_opts);
  const uint64_t sentinel = static_cast<uint64_t>(batch_size * cells);
  at::Tensor keys_in = at::empty({n}, long_opts);
  at::Tensor keys_out = at::empty({n}, long_opts);
  at::Tensor values_in = at::empty({n}, long_opts);
  at::Tensor order = at::empty({n}, long_opts);
  auto* kin = reinterpret_cast<uint64_t*>(keys_in.data_ptr<int64_t>());
  auto* kout = reinterpret_cast<uint64_t*>(keys_out.data_ptr<int64_t>());
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, points.scalar_type(), "pillar_index", [&] {
    point_keys_kernel<scalar_t><<<blocks_for(n), kThreads, 0, stream>>>(
        points.data_ptr<scalar_t>(), n, points.stride(0), points.stride(1),
        batch.defined() ? batch.data_ptr<int64_t>() : nullptr, g, sentinel, kin,
        values_in.data_ptr<int64_t>(), inverse.data_ptr<int64_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });

  const int end_bit = bit_width(sentinel);
  const int num_items = static_cast<int>(n);
  size_t sort_bytes = 0;
  C10_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(nullptr, sort_bytes, kin, kout,
                                                 values_in.data_ptr<int64_t>(),
                                                 order.data_ptr<int64_t>(), num_items, 0, end_bit,
                                                 stream));
  at::Tensor info = at::zeros({2}, long_opts);  // (num_valid, num_pillars)
  at::Tensor head = at::empty({n}, long_opts);
  at::Tensor pillar_plus_one = at::empty({n}, long_opts);
  size_t scan_bytes = 0;
  C10_CUDA_CHECK(cub::DeviceScan::InclusiveSum(nullptr, scan_bytes, head.data_ptr<int64_t>(),
                                               pillar_plus_one.data_ptr<int64_t>(), num_items,
                                               stream));
  at::Tensor temp = at::empty({static_cast<int64_t>(std::max(sort_bytes, scan_bytes))},
                              points.options().dtype(at::kByte));
  C10_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(temp.data_ptr(), sort_bytes, kin, kout,
                                                 values_in.data_ptr<int64_t>(),
                                                 order.data_ptr<int64_t>(), num_items, 0, end_bit,
                                                 stream));
  run_heads_kernel<<<blocks_for(n), kThreads, 0, stream>>>(kout, n, sentinel,
                                                           head.data_ptr<int64_t>(),
                                                           info.data_ptr<int64_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  C10_CUDA_CHECK(cub::DeviceScan::InclusiveSum(temp.data_ptr(), scan_bytes,
                                               head.data_ptr<int64_t>(),
                                               pillar_plus_one.data_ptr<int64_t>(), num_items,
                                               stream));
  C10_CUDA_CHECK(cudaMemcpyAsync(info.data_ptr<int64_t>() + 1,
                                 pillar_plus_one.data_ptr<int64_t>() + (n - 1), sizeof(int64_t),
                                 cudaMemcpyDeviceToDevice, stream));
  const at::Tensor host_info = info.cpu();  // the one synchronisation: output sizes
  const int64_t num_valid = host_info.data_ptr<int64_t>()[0];
  const int64_t m = host_info.data_ptr<int64_t>()[1];

  at::Tensor coords = at::empty({m, 3}, points.options().dtype(at::kInt));
  at::Tensor counts = at::empty({m}, points.options().dtype(at::kInt));
  at::Tensor offsets = at::zeros({m + 1}, long_opts);
  if (num_valid > 0) {
    pillars_kernel<<<blocks_for(num_valid), kThreads, 0, stream>>>(
        kout, order.data_ptr<int64_t>(), pillar_plus_one.data_ptr<int64_t>(), num_valid, m,
        g.rows, g.cols, coords.data_ptr<int32_t>(), offsets.data_ptr<int64_t>(),
        inverse.data_ptr<int64_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
    counts_kernel<<<blocks_for(m), kThreads, 0, stream>>>(offsets.data_ptr<int64_t>(), m,
                                                          counts.data_ptr<int32_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  }
  return {coords, inverse, counts, order.narrow(0, 0, num_valid), offsets};
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("pillar_index", with_kernel<pillar_index, pillar_index_cuda>);
}

}  // namespace polarstream
