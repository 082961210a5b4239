// CUDA kernel of polarstream::scatter_to_canvas. Contiguous canvases go through a 32 x 32
// shared-memory tile so that both the pillar rows and the canvas rows are accessed coalesced
// (pillars are sorted by (batch, row, col), so neighbouring pillars are neighbouring cells);
// channels_last canvases take rows of C contiguous values directly.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../canvas.h"
#include "../host/scatter_to_canvas.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

struct CanvasShape {
  int64_t batch, channels, height, width;
};

template <typename scalar_t>
__global__ void scatter_nchw_kernel(const scalar_t* __restrict__ feats,
                                    const int32_t* __restrict__ coords, int64_t m, CanvasShape s,
                                    scalar_t* __restrict__ canvas) {
  __shared__ scalar_t tile[kCanvasTile][kCanvasTile + 1];
  const int64_t pillar0 = static_cast<int64_t>(blockIdx.x) * kCanvasTile;
  const int64_t channel0 = static_cast<int64_t>(blockIdx.y) * kCanvasTile;
  for (int r = threadIdx.y; r < kCanvasTile; r += kCanvasTileRows) {
    const int64_t p = pillar0 + r, c = channel0 + threadIdx.x;
    if (p < m && c < s.channels) tile[r][threadIdx.x] = feats[p * s.channels + c];
  }
  __syncthreads();
  const int64_t p = pillar0 + threadIdx.x;
  if (p >= m) return;
  const int32_t* q = coords + 3 * p;
  if (!cell_inside(q, s.batch, s.height, s.width)) return;
  for (int r = threadIdx.y; r < kCanvasTile; r += kCanvasTileRows) {
    const int64_t c = channel0 + r;
    if (c < s.channels) {
      canvas[((q[0] * s.channels + c) * s.height + q[1]) * s.width + q[2]] = tile[threadIdx.x][r];
    }
  }
}

template <typename scalar_t>
__global__ void scatter_nhwc_kernel(const scalar_t* __restrict__ feats,
                                    const int32_t* __restrict__ coords, int64_t m, CanvasShape s,
                                    scalar_t* __restrict__ canvas) {
  PS_CUDA_LOOP(i, m * s.channels) {
    const int64_t p = i / s.channels, c = i % s.channels;
    const int32_t* q = coords + 3 * p;
    if (!cell_inside(q, s.batch, s.height, s.width)) continue;
    canvas[((q[0] * s.height + q[1]) * s.width + q[2]) * s.channels + c] = feats[i];
  }
}

void scatter_to_canvas_cuda(const at::Tensor& feats, const at::Tensor& coords,
                            at::Tensor& canvas) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const int64_t m = feats.size(0), c = feats.size(1);
  // Where both layouts coincide (C == 1 or H * W == 1) either kernel writes the same addresses.
  const bool channels_last = canvas.is_contiguous(at::MemoryFormat::ChannelsLast);
  if (m == 0 || c == 0) return;
  const CanvasShape s{canvas.size(0), c, canvas.size(2), canvas.size(3)};
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(),
                                  "scatter_to_canvas", [&] {
    if (channels_last) {
      scatter_nhwc_kernel<scalar_t><<<blocks_for(m * c), kThreads, 0, stream>>>(
          feats.data_ptr<scalar_t>(), coords.data_ptr<int32_t>(), m, s,
          canvas.data_ptr<scalar_t>());
    } else {
      const dim3 grid(static_cast<unsigned int>((m + kCanvasTile - 1) / kCanvasTile),
                      static_cast<unsigned int>((c + kCanvasTile - 1) / kCanvasTile));
      scatter_nchw_kernel<scalar_t><<<grid, dim3(kCanvasTile, kCanvasTileRows), 0, stream>>>(
          feats.data_ptr<scalar_t>(), coords.data_ptr<int32_t>(), m, s,
          canvas.data_ptr<scalar_t>());
    }
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("scatter_to_canvas", with_kernel<scatter_to_canvas, scatter_to_canvas_cuda>);
}

}  // namespace polarstream
