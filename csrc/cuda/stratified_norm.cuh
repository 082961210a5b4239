// Device building blocks of the CUDA range-stratified normalization kernels.
//
// Reductions are two-level: blocks reduce a chunk of one (n, s, c) (contiguous layout) or of one
// (n, s) for all channels (channels_last layout, channels across the threads of a warp) into
// per-(n, s, c, chunk) partials; a finalize kernel merges the partials. Elementwise kernels walk
// the tensor in memory order with 16-byte vectors where the layout allows.
#pragma once

#include <ATen/ops/empty.h>
#include <cuda_runtime.h>

#include <algorithm>

#include "../stratified_norm.h"
#include "cuda_utils.cuh"
#include "vec.cuh"

namespace polarstream {

constexpr int kReduceThreads = 256;
constexpr int kChannelLanes = 32;                               // channels_last: threads along C
constexpr int kCellLanes = kReduceThreads / kChannelLanes;      // channels_last: threads along cells

// Tree reduction over threadIdx.y of the values of threads sharing threadIdx.x; the result is
// returned to every thread.
template <typename Acc>
__device__ Acc reduce_over_y(Acc v, Acc* shm) {
  const int tx = threadIdx.x, ty = threadIdx.y, bx = blockDim.x;
  shm[ty * bx + tx] = v;
  __syncthreads();
  for (int off = blockDim.y / 2; off > 0; off >>= 1) {
    if (ty < off) {
      Acc a = shm[ty * bx + tx];
      a.merge(shm[(ty + off) * bx + tx]);
      shm[ty * bx + tx] = a;
    }
    __syncthreads();
  }
  const Acc r = shm[tx];
  __syncthreads();
  return r;
}

// Contiguous layout. Block (1, kReduceThreads) reduces chunk blockIdx.y of (n, s, c) = blockIdx.x.
// Visit: identity(), context(n, s, c) and operator()(acc, offset, context).
template <typename Acc, typename Visit>
__global__ void partial_reduce_nchw(StrataGeometry g, int64_t chunk_len, Visit visit,
                                    Acc* __restrict__ partials) {
  extern __shared__ unsigned char smem_raw[];
  Acc* shm = reinterpret_cast<Acc*>(smem_raw);
  const int64_t k = blockIdx.x;
  const int64_t c = k % g.channels, s = (k / g.channels) % g.strata, n = k / (g.channels * g.strata);
  const uint32_t band = g.band, height = g.height;
  const int64_t total = g.batches_per_stat * g.height * g.band;
  const int64_t begin = blockIdx.y * chunk_len, end = std::min<int64_t>(total, begin + chunk_len);
  const auto ctx = visit.context(n, s, c);
  Acc acc = visit.identity();
  for (int64_t e = begin + threadIdx.y; e < end; e += blockDim.y) {
    const uint32_t row = static_cast<uint32_t>(e) / band, j = static_cast<uint32_t>(e) - row * band;
    const uint32_t h = row % height, bl = row / height;
    const int64_t off =
        (((n * g.batches_per_stat + bl) * g.channels + c) * g.height + h) * g.width + s * g.band + j;
    visit(acc, off, ctx);
  }
  acc = reduce_over_y(acc, shm);
  if (threadIdx.y == 0) partials[k * gridDim.y + blockIdx.y] = acc;
}

// channels_last layout. Block (kChannelLanes, kCellLanes) reduces chunk blockIdx.y of the cells of
// (n, s) = blockIdx.x for every channel.
template <typename Acc, typename Visit>
__global__ void partial_reduce_nhwc(StrataGeometry g, int64_t chunk_len, Visit visit,
                                    Acc* __restrict__ partials) {
  extern __shared__ unsigned char smem_raw[];
  Acc* shm = reinterpret_cast<Acc*>(smem_raw);
  const int64_t ns = blockIdx.x, s = ns % g.strata, n = ns / g.strata;
  const uint32_t band = g.band, height = g.height;
  const int64_t total = g.batches_per_stat * g.height * g.band;
  const int64_t begin = blockIdx.y * chunk_len, end = std::min<int64_t>(total, begin + chunk_len);
  for (int64_t c0 = 0; c0 < g.channels; c0 += blockDim.x) {
    const int64_t c = c0 + threadIdx.x;
    Acc acc = visit.identity();
    if (c < g.channels) {
      const auto ctx = visit.context(n, s, c);
      for (int64_t e = begin + threadIdx.y; e < end; e += blockDim.y) {
        const uint32_t row = static_cast<uint32_t>(e) / band, j = static_cast<uint32_t>(e) - row * band;
        const uint32_t h = row % height, bl = row / height;
        const int64_t off =
            (((n * g.batches_per_stat + bl) * g.height + h) * g.width + s * g.band + j) * g.channels + c;
        visit(acc, off, ctx);
      }
    }
    acc = reduce_over_y(acc, shm);
    if (threadIdx.y == 0 && c < g.channels)
      partials[(ns * g.channels + c) * gridDim.y + blockIdx.y] = acc;
  }
}

// Runs the partial reduction over x's layout into partials (Nb * S * C * chunks accumulators,
// allocated here); returns chunks.
template <typename Acc, typename Visit>
int64_t launch_partial_reduce(const StrataGeometry& g, bool channels_last, Visit visit,
                              const at::Tensor& x, at::Tensor& partials, cudaStream_t stream) {
  const int64_t total = g.batches_per_stat * g.height * g.band;
  TORCH_CHECK(total < (int64_t(1) << 31), "a band holds too many elements (", total, ") for the "
              "CUDA reduction");
  const int64_t sets = channels_last ? g.stat_batches * g.strata : g.stat_batches * g.strata * g.channels;
  // cells (channels_last) or elements of one set per block: about 4096 values, 16 a thread (a
  // block of 8x as many kept an n = 4 sector's instance norm on 8 SMs: 51-56 us on an H200)
  const int64_t per_block = channels_last ? std::max<int64_t>(kCellLanes, 4096 / std::max<int64_t>(g.channels, 1)) : 2048;
  int device = 0, sm_count = 1;
  C10_CUDA_CHECK(cudaGetDevice(&device));
  C10_CUDA_CHECK(cudaDeviceGetAttribute(&sm_count, cudaDevAttrMultiProcessorCount, device));
  const int64_t sms = sm_count;
  const int64_t wanted = std::max<int64_t>(1, (4 * sms + sets - 1) / std::max<int64_t>(sets, 1));
  const int64_t chunks = std::max<int64_t>(1, std::min<int64_t>({wanted, (total + per_block - 1) / per_block, 65535}));
  const int64_t chunk_len = std::max<int64_t>(1, (total + chunks - 1) / chunks);
  partials = at::empty({g.stat_batches * g.strata * g.channels * chunks * static_cast<int64_t>(sizeof(Acc))},
                       x.options().dtype(at::kByte));
  if (sets == 0) return chunks;
  Acc* p = reinterpret_cast<Acc*>(partials.data_ptr<uint8_t>());
  const dim3 grid(static_cast<unsigned int>(sets), static_cast<unsigned int>(chunks));
  if (channels_last) {
    const dim3 block(kChannelLanes, kCellLanes);
    partial_reduce_nhwc<Acc, Visit><<<grid, block, sizeof(Acc) * kReduceThreads, stream>>>(g, chunk_len, visit, p);
  } else {
    const dim3 block(1, kReduceThreads);
    partial_reduce_nchw<Acc, Visit><<<grid, block, sizeof(Acc) * kReduceThreads, stream>>>(g, chunk_len, visit, p);
  }
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return chunks;
}

// Memory-order walk of x [B, C, H, W]: Op::apply<VEC, CL>(i, n, s, c) handles elements
// [i, i + VEC), which share (b, s) and, in the contiguous layout, also c.
template <bool CL, int VEC, typename index_t, typename Op>
__global__ void elementwise_kernel(StrataGeometry g, Op op, index_t num_vec) {
  const index_t C = g.channels, H = g.height, W = g.width, band = g.band;
  for (index_t v = blockIdx.x * static_cast<index_t>(blockDim.x) + threadIdx.x; v < num_vec;
       v += static_cast<index_t>(blockDim.x) * gridDim.x) {
    const index_t i = v * VEC;
    index_t b, c, w;
    if (CL) {
      c = i % C;
      const index_t t = i / C;
      w = t % W;
      b = t / (W * H);
    } else {
      w = i % W;
      const index_t t = i / (W * H);
      c = t % C;
      b = t / C;
    }
    const index_t n = g.stat_batches == 1 ? 0 : b;
    op.template apply<VEC, CL>(static_cast<int64_t>(i), n, w / band, c);
  }
}

template <typename scalar_t, typename Op>
void launch_elementwise(const StrataGeometry& g, bool channels_last, bool aligned, int64_t numel,
                        const Op& op, cudaStream_t stream) {
  if (numel == 0) return;
  constexpr int V = vec_width<scalar_t>();
  const bool vec = aligned && (channels_last ? g.channels % V == 0 : g.band % V == 0);
  const bool small = numel < (int64_t(1) << 31);
  const unsigned int blocks_vec = blocks_for(numel / V), blocks = blocks_for(numel);
  if (small && vec && channels_last) {
    elementwise_kernel<true, V, uint32_t><<<blocks_vec, kThreads, 0, stream>>>(g, op, static_cast<uint32_t>(numel / V));
  } else if (small && vec) {
    elementwise_kernel<false, V, uint32_t><<<blocks_vec, kThreads, 0, stream>>>(g, op, static_cast<uint32_t>(numel / V));
  } else if (small && channels_last) {
    elementwise_kernel<true, 1, uint32_t><<<blocks, kThreads, 0, stream>>>(g, op, static_cast<uint32_t>(numel));
  } else if (small) {
    elementwise_kernel<false, 1, uint32_t><<<blocks, kThreads, 0, stream>>>(g, op, static_cast<uint32_t>(numel));
  } else if (channels_last) {
    elementwise_kernel<true, 1, int64_t><<<blocks, kThreads, 0, stream>>>(g, op, numel);
  } else {
    elementwise_kernel<false, 1, int64_t><<<blocks, kThreads, 0, stream>>>(g, op, numel);
  }
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace polarstream
