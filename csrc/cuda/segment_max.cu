// CUDA kernels of polarstream::segment_max, segment_max_values and segment_max_to_canvas:
// per-pillar max with the lowest-index argmax (segment_max), written to rows, to channels_last
// canvas cells (C contiguous values: the warp-per-pillar reduction of segment_reduce.cuh), or to
// contiguous canvas cells. The last go through a 32 x 32 (pillar, channel) shared-memory tile,
// so that both the point rows and the canvas rows are accessed coalesced (pillars are sorted by
// cell), as in scatter_to_canvas.cu. Rows already grouped by pillar (no order) into a
// channels_last canvas take the lane groups of row_groups.cuh: no order entry to wait for before
// a row's load, and several rows of a pillar in flight.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../host/segment_max.h"
#include "row_groups.cuh"
#include "segment_reduce.cuh"

namespace polarstream {
namespace {

// takes_over (row_groups.cuh): a strict comparison in ascending point order keeps the lowest
// index on ties; NaN wins.
template <typename scalar_t>
struct MaxReducer {
  using acc_t = at::opmath_type<scalar_t>;
  struct State {
    acc_t best;
    int64_t index;
  };
  scalar_t* out;
  PillarDestination dest;
  int64_t* argmax;  // nullptr: not asked for

  __device__ void init(State& s) const {
    s.best = acc_t(0);
    s.index = -1;
  }
  __device__ void update(State& s, acc_t v, int64_t point) const {
    if (takes_over(s.index < 0, s.best, v)) {
      s.best = v;
      s.index = point;
    }
  }
  __device__ void finish(const State& s, int64_t pillar, int64_t c) const {
    const int64_t base = dest.base(pillar);
    if (base >= 0) out[base + c * dest.channel_stride()] = static_cast<scalar_t>(s.best);
    if (argmax != nullptr) argmax[pillar * dest.channels + c] = s.index;
  }
};

// Block (kCanvasTile lanes, kCanvasTileRows rows) over kCanvasTile pillars x kCanvasTile
// channels: each row's warp reduces its pillars' channels into the tile, then lane t writes
// pillar t's cell, channel by channel, so that neighbouring lanes write neighbouring cells.
template <typename scalar_t>
__global__ void segment_max_nchw_kernel(const scalar_t* __restrict__ feats,
                                        const int64_t* __restrict__ order,
                                        const int64_t* __restrict__ offsets, int64_t num_pillars,
                                        int64_t total, int64_t num_points, PillarDestination dest,
                                        scalar_t* __restrict__ canvas) {
  using acc_t = at::opmath_type<scalar_t>;
  __shared__ acc_t tile[kCanvasTile][kCanvasTile + 1];
  const int64_t pillar0 = static_cast<int64_t>(blockIdx.x) * kCanvasTile;
  const int64_t channel0 = static_cast<int64_t>(blockIdx.y) * kCanvasTile;
  const int64_t c = channel0 + threadIdx.x;
  for (int r = threadIdx.y; r < kCanvasTile; r += kCanvasTileRows) {
    const int64_t p = pillar0 + r;
    if (p >= num_pillars) break;
    const SegmentRange seg = segment_range(offsets, p, total, num_points);
    acc_t best = acc_t(0);
    bool empty = true;
    if (c < dest.channels) {
      for (int64_t j = seg.begin; j < seg.end; ++j) {
        const acc_t v = static_cast<acc_t>(
            feats[segment_point(order, j, num_points) * dest.channels + c]);
        if (takes_over(empty, best, v)) best = v;
        empty = false;
      }
    }
    tile[r][threadIdx.x] = best;
  }
  __syncthreads();
  const int64_t p = pillar0 + threadIdx.x;
  if (p >= num_pillars) return;
  const int64_t base = dest.base(p);
  if (base < 0) return;
  for (int r = threadIdx.y; r < kCanvasTile; r += kCanvasTileRows) {
    const int64_t channel = channel0 + r;
    if (channel < dest.channels) {
      canvas[base + channel * dest.sc] = static_cast<scalar_t>(tile[threadIdx.x][r]);
    }
  }
}

// Warp w takes pillar w, whose rows [offsets[w], offsets[w + 1]) of feats are consecutive, and
// writes its max into the cell's C contiguous values (one vector per lane of group 0); an empty
// pillar or one outside the canvas leaves the zero canvas as it is.
template <typename scalar_t, int VEC>
__global__ void grouped_max_to_cells_kernel(const scalar_t* __restrict__ feats,
                                            const int64_t* __restrict__ offsets,
                                            int64_t num_pillars, int64_t n, RowSplit split,
                                            PillarDestination dest,
                                            scalar_t* __restrict__ canvas) {
  using V = Vec<scalar_t, VEC>;
  const int64_t warp = (static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x) / 32;
  const int lane = threadIdx.x % 32;
  if (warp >= num_pillars) return;  // the whole warp: the shuffles below see every lane
  const int64_t base = dest.base(warp);
  const SegmentRange seg = segment_range(offsets, warp, n, n);
  if (base < 0 || seg.end == seg.begin) return;
  for (int64_t chunk0 = 0; chunk0 < split.chunks; chunk0 += split.lanes) {
    const int64_t chunk = chunk0 + lane % split.lanes;
    const bool active = chunk < split.chunks;
    const auto pooled = pillar_chunk_max<scalar_t, VEC>(feats, dest.channels, seg, chunk, active,
                                                        split, lane, [](int64_t, const V&) {});
    if (active && lane < split.lanes) {
      V cell;
#pragma unroll
      for (int e = 0; e < VEC; ++e) cell.v[e] = static_cast<scalar_t>(pooled.best[e]);
      *reinterpret_cast<V*>(canvas + base + chunk * VEC) = cell;
    }
  }
}

template <typename scalar_t, int VEC>
void launch_grouped_max_to_cells(const at::Tensor& feats, const at::Tensor& offsets,
                                 const at::Tensor& canvas, const PillarDestination& dest) {
  const int64_t num_pillars = offsets.size(0) - 1;
  const int warps_per_block = kThreads / 32;
  const int64_t blocks = (num_pillars + warps_per_block - 1) / warps_per_block;
  TORCH_CHECK(blocks < (int64_t(1) << 31), "too many pillars");
  grouped_max_to_cells_kernel<scalar_t, VEC>
      <<<static_cast<unsigned int>(blocks), kThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(
          feats.data_ptr<scalar_t>(), offsets.data_ptr<int64_t>(), num_pillars, feats.size(0),
          row_split(dest.channels / VEC), dest, canvas.data_ptr<scalar_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

void segment_max_cuda(const at::Tensor& feats, const at::Tensor& order, const at::Tensor& offsets,
                      const at::Tensor& out, const PillarDestination& dest,
                      const at::Tensor& argmax) {
  const int64_t num_pillars = offsets.size(0) - 1, channels = feats.size(1);
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_max", [&] {
    if (!order.defined() && dest.coords != nullptr && dest.channel_stride() == 1) {
      if (num_pillars == 0 || channels == 0) return;
      // a cell's C contiguous values start at a multiple of the vector when every stride is one
      const int width = row_vector_width<scalar_t>(feats.data_ptr(), out.data_ptr(), channels);
      const bool cells_aligned = dest.sb % width == 0 && dest.sh % width == 0 && dest.sw % width == 0;
      switch (cells_aligned ? width : 1) {
        case 8: launch_grouped_max_to_cells<scalar_t, 8>(feats, offsets, out, dest); break;
        case 4: launch_grouped_max_to_cells<scalar_t, 4>(feats, offsets, out, dest); break;
        case 2: launch_grouped_max_to_cells<scalar_t, 2>(feats, offsets, out, dest); break;
        default: launch_grouped_max_to_cells<scalar_t, 1>(feats, offsets, out, dest); break;
      }
      return;
    }
    if (dest.channel_stride() == 1) {
      launch_segment_reduce(feats.data_ptr<scalar_t>(), feats.size(0), order, offsets, channels,
                            MaxReducer<scalar_t>{out.data_ptr<scalar_t>(), dest,
                                                 argmax.defined() ? argmax.data_ptr<int64_t>()
                                                                  : nullptr});
      return;
    }
    if (num_pillars == 0 || channels == 0) return;
    const dim3 grid(static_cast<unsigned>((num_pillars + kCanvasTile - 1) / kCanvasTile),
                    static_cast<unsigned>((channels + kCanvasTile - 1) / kCanvasTile));
    segment_max_nchw_kernel<scalar_t>
        <<<grid, dim3(kCanvasTile, kCanvasTileRows), 0, c10::cuda::getCurrentCUDAStream()>>>(
            feats.data_ptr<scalar_t>(), order.defined() ? order.data_ptr<int64_t>() : nullptr,
            offsets.data_ptr<int64_t>(), num_pillars,
            order.defined() ? order.size(0) : feats.size(0), feats.size(0), dest,
            out.data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("segment_max", with_kernel<segment_max, segment_max_cuda>);
  m.impl("segment_max_values", with_kernel<segment_max_values, segment_max_cuda>);
  m.impl("segment_max_to_canvas", with_kernel<segment_max_to_canvas, segment_max_cuda>);
}

}  // namespace polarstream
