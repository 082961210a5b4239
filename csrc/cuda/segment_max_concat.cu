// CUDA kernel of polarstream::segment_max_concat. Warp w takes pillar w: its lanes split into
// groups of L lanes, each group reading one row at a time in 16-byte vectors (L = the vectors of
// a row, at most 32; 32 / L rows in flight per warp), copying it to the output as it goes; the
// groups' maxima meet through warp shuffles (NaN wins: the value is the same whatever the order),
// and every row of the pillar then gets them beside its own values. The rows of no pillar are
// shared out over all warps afterwards, in the same launch. The rows are consecutive (no order
// to look up), so every load of a pillar's rows can be in flight at once.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include "../host/segment_max_concat.h"
#include "../segments.h"
#include "cuda_utils.cuh"
#include "vec.cuh"

namespace polarstream {
namespace {

template <typename acc_t>
__device__ __forceinline__ acc_t max_or_nan(acc_t a, acc_t b) {
  return isnan(a) ? a : (isnan(b) ? b : (b > a ? b : a));
}

// The lanes' split: `lanes` (a power of two <= 32) per row, each reading `VEC`-wide chunk
// (lane % lanes) + k * lanes of a row of `chunks` chunks.
struct RowSplit {
  int64_t chunks;
  int lanes;
};

template <typename scalar_t, int VEC>
__global__ void segment_max_concat_kernel(const scalar_t* __restrict__ feats,
                                          const int64_t* __restrict__ offsets, int64_t m,
                                          int64_t n, int64_t c, int64_t warps, RowSplit split,
                                          scalar_t* __restrict__ out) {
  using acc_t = at::opmath_type<scalar_t>;
  using V = Vec<scalar_t, VEC>;
  const int64_t warp = (static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x) / 32;
  const int lane = threadIdx.x % 32;
  const int group = lane / split.lanes, rows_in_flight = 32 / split.lanes;
  const int64_t width = 2 * c;
  if (warp < m) {  // the whole warp takes the branch: the shuffles below see every lane
    const SegmentRange seg = segment_range(offsets, warp, n, n);
    for (int64_t chunk0 = 0; chunk0 < split.chunks && seg.end > seg.begin;
         chunk0 += split.lanes) {
      const int64_t chunk = chunk0 + lane % split.lanes;
      const bool active = chunk < split.chunks;
      acc_t best[VEC];
      bool seen = false;
      for (int64_t j = seg.begin + group; active && j < seg.end; j += rows_in_flight) {
        const V v = *reinterpret_cast<const V*>(feats + j * c + chunk * VEC);
        *reinterpret_cast<V*>(out + j * width + chunk * VEC) = v;
#pragma unroll
        for (int e = 0; e < VEC; ++e) {
          const acc_t x = static_cast<acc_t>(v.v[e]);
          best[e] = seen ? max_or_nan(best[e], x) : x;
        }
        seen = true;
      }
      for (int step = split.lanes; step < 32; step *= 2) {
        const bool other_seen = __shfl_xor_sync(0xffffffffu, seen, step);
#pragma unroll
        for (int e = 0; e < VEC; ++e) {
          const acc_t other = __shfl_xor_sync(0xffffffffu, seen ? best[e] : acc_t(0), step);
          if (other_seen) best[e] = seen ? max_or_nan(best[e], other) : other;
        }
        seen = seen || other_seen;
      }
      if (!active) continue;
      V pooled;
#pragma unroll
      for (int e = 0; e < VEC; ++e) pooled.v[e] = static_cast<scalar_t>(best[e]);
      for (int64_t j = seg.begin + group; j < seg.end; j += rows_in_flight) {
        *reinterpret_cast<V*>(out + j * width + c + chunk * VEC) = pooled;
      }
    }
  }
  // The rows of no pillar: [0, head) and [tail, n), with zeros beside their values.
  const int64_t head = clamp_to(offsets[0], 0, n);
  const int64_t end = clamp_to(offsets[m], 0, n), tail = end > head ? end : head;
  const int64_t uncovered = head + (n - tail);
  V zeros;
#pragma unroll
  for (int e = 0; e < VEC; ++e) zeros.v[e] = scalar_t(0);
  for (int64_t i = warp * rows_in_flight + group; i < uncovered; i += warps * rows_in_flight) {
    const int64_t row = i < head ? i : tail + (i - head);
    for (int64_t chunk = lane % split.lanes; chunk < split.chunks; chunk += split.lanes) {
      *reinterpret_cast<V*>(out + row * width + chunk * VEC) =
          *reinterpret_cast<const V*>(feats + row * c + chunk * VEC);
      *reinterpret_cast<V*>(out + row * width + c + chunk * VEC) = zeros;
    }
  }
}

// The widest vector (16 bytes at most) that divides the channels and fits the alignment of
// feats and out; lanes per row: the row's vectors rounded up to a power of two, at most 32.
template <typename scalar_t>
int vector_width(const at::Tensor& feats, const at::Tensor& out, int64_t c) {
  for (int width = vec_width<scalar_t>(); width > 1; width /= 2) {
    const int bytes = width * static_cast<int>(sizeof(scalar_t));
    if (c % width == 0 && is_aligned(feats.data_ptr(), bytes) && is_aligned(out.data_ptr(), bytes)) {
      return width;
    }
  }
  return 1;
}

template <typename scalar_t, int VEC>
void launch(const at::Tensor& feats, const at::Tensor& offsets, const at::Tensor& out) {
  const int64_t n = feats.size(0), c = feats.size(1), m = offsets.size(0) - 1;
  const int64_t chunks = c / VEC;
  int lanes = 1;
  while (lanes < 32 && lanes < chunks) lanes *= 2;
  const int64_t rows_in_flight = 32 / lanes;
  // one warp per pillar, and enough for the uncovered rows when there are fewer pillars
  const int64_t warps = std::max<int64_t>(m, std::min<int64_t>(
      (n + rows_in_flight - 1) / rows_in_flight, int64_t(1) << 20));
  const int warps_per_block = kThreads / 32;
  const int64_t blocks = (warps + warps_per_block - 1) / warps_per_block;
  TORCH_CHECK(blocks < (int64_t(1) << 31), "segment_max_concat: too many pillars");
  segment_max_concat_kernel<scalar_t, VEC>
      <<<static_cast<unsigned int>(blocks), kThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(
          feats.data_ptr<scalar_t>(), offsets.data_ptr<int64_t>(), m, n, c,
          blocks * warps_per_block, RowSplit{chunks, lanes}, out.data_ptr<scalar_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

void segment_max_concat_cuda(const at::Tensor& feats, const at::Tensor& offsets,
                             const at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(),
                                  "segment_max_concat", [&] {
    switch (vector_width<scalar_t>(feats, out, feats.size(1))) {
      case 8: launch<scalar_t, 8>(feats, offsets, out); break;
      case 4: launch<scalar_t, 4>(feats, offsets, out); break;
      case 2: launch<scalar_t, 2>(feats, offsets, out); break;
      default: launch<scalar_t, 1>(feats, offsets, out); break;
    }
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("segment_max_concat", with_kernel<segment_max_concat, segment_max_concat_cuda>);
}

}  // namespace polarstream
