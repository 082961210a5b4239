// CUDA kernel of polarstream::heatmap_top_k: one block per sample finds the k best sigmoid
// scores of a heat map and sorts them, where torch.sigmoid + torch.topk took three launches
// (57-60 us a sector at k = 1000 on the H200 profiles, most of it topk's radix sort and gather).
//
// The block computes every entry's score once (ATen's sigmoid: 1 / (1 + exp(-x)) in float, no
// contraction) into an order-preserving 32-bit key held in shared memory (NaN above all, as
// torch.topk ranks it), selects the k-th largest key by four 8-bit radix passes over the keys
// (warp-aggregated histogram counts), gathers the keys above it and the first equal ones by
// index, and sorts the k (key, index) pairs by a bitonic sort in shared memory: descending
// scores, equal scores by ascending index. Heat maps of more than kMaxKernelEntries entries a
// sample (where torch.topk's many blocks a sample win) or whose keys do not fit one block's
// shared memory, k above kMaxK, and dtypes other than float32 run torch.sigmoid + torch.topk.
#include <ATen/ATen.h>
#include <c10/cuda/CUDAFunctions.h>
#include <torch/library.h>

#include <cub/block/block_scan.cuh>

#include <cstdint>
#include <mutex>
#include <unordered_map>

#include "../host/heatmap_top_k.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

constexpr int kTopKThreads = 1024;
constexpr int kMaxK = 2048;  // the selected pairs, sorted in shared memory
// Entries a sample above which torch.topk (many blocks a sample) is faster than the one block
// of this kernel: on an H200 (benchmarks/bench_readout.py) 5120 entries took 0.037 ms here
// against 0.048 ms, 40960 entries 0.119 ms against 0.067 ms.
constexpr int64_t kMaxKernelEntries = 8192;
constexpr int kBins = 256;   // one 8-bit digit of a key per pass

__device__ __forceinline__ float sigmoid_of(float x) { return 1.0f / (1.0f + ::expf(-x)); }

// A key whose unsigned order is the scores' order, NaN above everything.
__device__ __forceinline__ uint32_t score_key(float score) {
  if (isnan(score)) return 0xffffffffu;
  const uint32_t bits = __float_as_uint(score);
  return (bits & 0x80000000u) ? ~bits : (bits | 0x80000000u);
}

// (key, index) as one value whose descending order is descending key, then ascending index.
__device__ __forceinline__ unsigned long long pair_of(uint32_t key, uint32_t index) {
  return (static_cast<unsigned long long>(key) << 32) | (0xffffffffu - index);
}

__global__ void __launch_bounds__(kTopKThreads)
    heatmap_top_k_kernel(const float* __restrict__ heatmap, int64_t entries, int k,
                         float* __restrict__ scores, int64_t* __restrict__ index) {
  using Scan = cub::BlockScan<int, kTopKThreads, cub::BLOCK_SCAN_WARP_SCANS>;
  extern __shared__ uint32_t keys[];  // [entries]
  __shared__ unsigned int hist[kBins];
  __shared__ unsigned long long selected[kMaxK];
  __shared__ typename Scan::TempStorage scan_storage;
  __shared__ int digit_found, still_needed, greater_count;
  const int tid = threadIdx.x, lane = tid % 32;
  const float* map = heatmap + blockIdx.x * entries;

  for (int64_t j = tid; j < entries; j += kTopKThreads) keys[j] = score_key(sigmoid_of(map[j]));

  // The k-th largest key, digit by digit from the top: `needed` of the keys matching the digits
  // found so far are still to be taken.
  uint32_t prefix = 0, mask = 0;
  int needed = k;
  for (int shift = 24; shift >= 0; shift -= 8) {
    for (int b = tid; b < kBins; b += kTopKThreads) hist[b] = 0;
    __syncthreads();
    for (int64_t base = 0; base < entries; base += kTopKThreads) {  // uniform trip count
      const int64_t j = base + tid;
      unsigned int bin = kBins;
      if (j < entries && (keys[j] & mask) == prefix) bin = (keys[j] >> shift) & (kBins - 1);
      const unsigned int peers = __match_any_sync(0xffffffffu, bin);
      if (bin < kBins && lane == __ffs(peers) - 1) atomicAdd(&hist[bin], __popc(peers));
    }
    __syncthreads();
    if (tid < 32) {  // lane l holds bins 8 l .. 8 l + 7; the digit where the count from the top
                     // reaches `needed`
      unsigned int local = 0;
      for (int i = 0; i < 8; ++i) local += hist[8 * lane + i];
      unsigned int from_top = local;  // lanes >= l
      for (int offset = 1; offset < 32; offset <<= 1) {
        const unsigned int v = __shfl_down_sync(0xffffffffu, from_top, offset);
        if (lane + offset < 32) from_top += v;
      }
      unsigned int above = from_top - local;  // lanes > l
      const unsigned int want = static_cast<unsigned int>(needed);
      if (above < want && want <= from_top) {
        for (int i = 7; i >= 0; --i) {
          const unsigned int count = hist[8 * lane + i];
          if (above + count >= want) {
            digit_found = 8 * lane + i;
            still_needed = static_cast<int>(want - above);
            break;
          }
          above += count;
        }
      }
    }
    if (tid == 0) greater_count = 0;
    __syncthreads();
    prefix |= static_cast<uint32_t>(digit_found) << shift;
    mask |= static_cast<uint32_t>(kBins - 1) << shift;
    needed = still_needed;
    __syncthreads();  // digit_found and still_needed are rewritten by the next pass
  }

  // Every key above the threshold (k - needed of them, in any slot of [0, k - needed)) and the
  // first `needed` equal ones by index (slots k - needed ..).
  const uint32_t threshold = prefix;
  const int ties_start = k - needed;
  int ties_seen = 0;
  for (int64_t base = 0; base < entries; base += kTopKThreads) {
    const int64_t j = base + tid;
    const uint32_t key = j < entries ? keys[j] : 0u;
    const bool greater = j < entries && key > threshold;
    const bool tie = j < entries && key == threshold;
    const unsigned int above = __ballot_sync(0xffffffffu, greater);
    int slot = 0;
    if (lane == 0 && above != 0u) slot = atomicAdd(&greater_count, __popc(above));
    slot = __shfl_sync(0xffffffffu, slot, 0) + __popc(above & ((1u << lane) - 1u));
    if (greater) selected[slot] = pair_of(key, static_cast<uint32_t>(j));
    int rank, ties_in_chunk;
    Scan(scan_storage).ExclusiveSum(tie ? 1 : 0, rank, ties_in_chunk);
    if (tie && ties_seen + rank < needed) {
      selected[ties_start + ties_seen + rank] = pair_of(key, static_cast<uint32_t>(j));
    }
    ties_seen += ties_in_chunk;
    __syncthreads();  // the scan's storage is reused by the next chunk
  }

  // Bitonic sort of the k pairs (padded with zeros, below every pair) into descending order.
  int padded = 1;
  while (padded < k) padded <<= 1;
  for (int i = k + tid; i < padded; i += kTopKThreads) selected[i] = 0ull;
  for (int size = 2; size <= padded; size <<= 1) {
    for (int stride = size / 2; stride > 0; stride >>= 1) {
      __syncthreads();
      for (int t = tid; t < padded / 2; t += kTopKThreads) {
        const int i = 2 * stride * (t / stride) + (t % stride), j = i + stride;
        const unsigned long long a = selected[i], b = selected[j];
        if ((a < b) == ((i & size) == 0)) {
          selected[i] = b;
          selected[j] = a;
        }
      }
    }
  }
  __syncthreads();
  for (int r = tid; r < k; r += kTopKThreads) {
    const uint32_t j = 0xffffffffu - static_cast<uint32_t>(selected[r] & 0xffffffffull);
    index[blockIdx.x * static_cast<int64_t>(k) + r] = j;
    scores[blockIdx.x * static_cast<int64_t>(k) + r] = sigmoid_of(map[j]);
  }
}

// The shared memory the kernel may take for its keys on the current device, in bytes; the
// kernel's dynamic shared memory limit is raised to it once per device (not on every launch,
// which runs every sector).
int64_t key_capacity_bytes() {
  static std::mutex mutex;
  static std::unordered_map<int, int64_t> capacity;
  const int device = c10::cuda::current_device();
  const std::lock_guard<std::mutex> lock(mutex);
  const auto known = capacity.find(device);
  if (known != capacity.end()) return known->second;
  int optin = 0;
  C10_CUDA_CHECK(cudaDeviceGetAttribute(&optin, cudaDevAttrMaxSharedMemoryPerBlockOptin, device));
  const int64_t fixed = kBins * 4 + kMaxK * 8 + 8192;  // histogram, pairs, scan and counters
  const int64_t bytes = static_cast<int64_t>(optin) - fixed;
  C10_CUDA_CHECK(cudaFuncSetAttribute(heatmap_top_k_kernel,
                                      cudaFuncAttributeMaxDynamicSharedMemorySize,
                                      static_cast<int>(bytes)));
  capacity.emplace(device, bytes);
  return bytes;
}

void heatmap_top_k_cuda(const at::Tensor& heatmap, int64_t k, at::Tensor& scores,
                        at::Tensor& index) {
  const int64_t batch = heatmap.size(0), entries = heatmap.numel() / batch;
  const int64_t key_bytes = entries * static_cast<int64_t>(sizeof(uint32_t));
  if (heatmap.scalar_type() != at::kFloat || k > kMaxK || entries > kMaxKernelEntries ||
      key_bytes > key_capacity_bytes()) {
    const auto [values, indices] = at::sigmoid(heatmap).reshape({batch, -1}).topk(k, 1);
    scores.copy_(values);
    index.copy_(indices);
    return;
  }
  const at::Tensor map = heatmap.contiguous();
  heatmap_top_k_kernel<<<static_cast<unsigned int>(batch), kTopKThreads, key_bytes,
                         c10::cuda::getCurrentCUDAStream()>>>(
      map.data_ptr<float>(), entries, static_cast<int>(k), scores.data_ptr<float>(),
      index.data_ptr<int64_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("heatmap_top_k", with_kernel<heatmap_top_k, heatmap_top_k_cuda>);
}

}  // namespace polarstream
