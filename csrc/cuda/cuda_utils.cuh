// Launch helpers shared by the CUDA kernels.
#pragma once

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

// Grid-stride loop over [0, n) with 64-bit indices.
#define PS_CUDA_LOOP(i, n)                                                              \
  for (int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x; i < (n); \
       i += static_cast<int64_t>(blockDim.x) * gridDim.x)

}  // namespace polarstream
