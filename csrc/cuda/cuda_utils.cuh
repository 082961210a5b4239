// Launch helpers shared by the CUDA kernels.
#pragma once

#include <ATen/cuda/detail/IntegerDivider.cuh>
#include <c10/cuda/CUDAStream.h>
#include <c10/cuda/CUDAException.h>

#include <algorithm>
#include <cstdint>

namespace polarstream {

constexpr int kThreads = 256;

// The (pillar, channel) shared-memory tile of the kernels that write contiguous canvases
// (scatter_to_canvas.cu, segment_max.cu): kCanvasTile x kCanvasTile values, blocks of
// (kCanvasTile, kCanvasTileRows) threads.
constexpr int kCanvasTile = 32;
constexpr int kCanvasTileRows = 8;

inline unsigned int blocks_for(int64_t work, int threads = kThreads) {
  const int64_t blocks = (work + threads - 1) / threads;
  return static_cast<unsigned int>(std::max<int64_t>(1, std::min<int64_t>(blocks, 1 << 30)));
}

// The indices (b, c, row, col) of element i of a [B, C, R, W] tensor enumerated in its memory
// order: channels fastest for a channels_last tensor (so that neighbouring threads touch
// neighbouring addresses), else columns fastest.
struct Index4 {
  int64_t b, c, row, col;
};

__device__ inline Index4 index4(int64_t i, int64_t channels, int64_t rows, int64_t width,
                                bool channels_last) {
  if (channels_last) {
    return {i / (channels * width * rows), i % channels, (i / (channels * width)) % rows,
            (i / channels) % width};
  }
  return {i / (width * rows * channels), (i / (width * rows)) % channels, (i / width) % rows,
          i % width};
}

// index4 for element counts below 2^31, with torch's multiply-shift dividers
// (ATen/cuda/detail/IntegerDivider.cuh) made once on the host: a 64-bit division costs a GPU
// thread far more than the element's load and store, so the large copies use this form.
struct FastIndex4 {
  at::cuda::detail::IntDivider<uint32_t> first, second, third;  // the three fastest dimensions
  bool channels_last = false;

  FastIndex4() = default;
  FastIndex4(int64_t channels, int64_t rows, int64_t width, bool channels_last_)
      : first(divider(channels_last_ ? channels : width)),
        second(divider(channels_last_ ? width : rows)),
        third(divider(channels_last_ ? rows : channels)),
        channels_last(channels_last_) {}

  __device__ Index4 operator()(uint32_t i) const {
    const auto x = first.divmod(i), y = second.divmod(x.div), z = third.divmod(y.div);
    if (channels_last) return {z.div, x.mod, z.mod, y.mod};  // (c, col, row) fastest first
    return {z.div, z.mod, y.mod, x.mod};                      // (col, row, c)
  }

  // Whether an element count fits the 32-bit form.
  __host__ __device__ static bool fits(int64_t numel) { return numel < (int64_t(1) << 31); }

 private:
  static at::cuda::detail::IntDivider<uint32_t> divider(int64_t size) {
    return at::cuda::detail::IntDivider<uint32_t>(
        static_cast<uint32_t>(std::min<int64_t>(std::max<int64_t>(size, 1), INT32_MAX)));
  }
};

// The entry of block `block` in a launch over the first `count` entries of table.layer, each
// given its own consecutive blocks from layer[l].first_block on (ascending; an empty entry
// starts where the next one does): the last entry that starts at or before the block.
template <typename Table>
__device__ inline int layer_of_block(const Table& table, int count, unsigned int block) {
  int l = 0;
  while (l + 1 < count && block >= table.layer[l + 1].first_block) ++l;
  return l;
}

// Grid-stride loop over [0, n) with 64-bit indices.
#define PS_CUDA_LOOP(i, n)                                                              \
  for (int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x; i < (n); \
       i += static_cast<int64_t>(blockDim.x) * gridDim.x)

}  // namespace polarstream
