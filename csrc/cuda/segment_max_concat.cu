// CUDA kernel of polarstream::segment_max_concat. Warp w takes pillar w: its lanes split into
// groups that read the pillar's consecutive rows in 16-byte vectors, copying each row to the
// output as it goes, and meet in the pillar's max (csrc/cuda/row_groups.cuh: the first of equal
// values and the first NaN, as one pass in row order gives); every row of the pillar then gets
// that max beside its own values. The rows of no pillar are shared out over all warps afterwards,
// in the same launch.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../host/segment_max_concat.h"
#include "cuda_utils.cuh"
#include "row_groups.cuh"

namespace polarstream {
namespace {

template <typename scalar_t, int VEC>
__global__ void segment_max_concat_kernel(const scalar_t* __restrict__ feats,
                                          const int64_t* __restrict__ offsets, int64_t m,
                                          int64_t n, int64_t c, int64_t warps, RowSplit split,
                                          scalar_t* __restrict__ out) {
  using V = Vec<scalar_t, VEC>;
  const int64_t warp = (static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x) / 32;
  const int lane = threadIdx.x % 32;
  const int group = lane / split.lanes, rows_in_flight = 32 / split.lanes;
  const int64_t width = 2 * c;
  if (warp < m) {  // the whole warp takes the branch: the shuffles see every lane
    const SegmentRange seg = segment_range(offsets, warp, n, n);
    for (int64_t chunk0 = 0; chunk0 < split.chunks && seg.end > seg.begin;
         chunk0 += split.lanes) {
      const int64_t chunk = chunk0 + lane % split.lanes;
      const bool active = chunk < split.chunks;
      const auto pooled = pillar_chunk_max<scalar_t, VEC>(
          feats, c, seg, chunk, active, split, lane, [&](int64_t j, const V& v) {
            *reinterpret_cast<V*>(out + j * width + chunk * VEC) = v;
          });
      if (!active) continue;
      V beside;
#pragma unroll
      for (int e = 0; e < VEC; ++e) beside.v[e] = static_cast<scalar_t>(pooled.best[e]);
      for (int64_t j = seg.begin + group; j < seg.end; j += rows_in_flight) {
        *reinterpret_cast<V*>(out + j * width + c + chunk * VEC) = beside;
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

template <typename scalar_t, int VEC>
void launch(const at::Tensor& feats, const at::Tensor& offsets, const at::Tensor& out) {
  const int64_t n = feats.size(0), c = feats.size(1), m = offsets.size(0) - 1;
  const int64_t chunks = c / VEC;
  const RowSplit split = row_split(chunks);
  const int64_t rows_in_flight = split.groups();
  // one warp per pillar, and enough for the uncovered rows when there are fewer pillars
  const int64_t warps = std::max<int64_t>(m, std::min<int64_t>(
      (n + rows_in_flight - 1) / rows_in_flight, int64_t(1) << 20));
  const int warps_per_block = kThreads / 32;
  const int64_t blocks = (warps + warps_per_block - 1) / warps_per_block;
  TORCH_CHECK(blocks < (int64_t(1) << 31), "segment_max_concat: too many pillars");
  segment_max_concat_kernel<scalar_t, VEC>
      <<<static_cast<unsigned int>(blocks), kThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(
          feats.data_ptr<scalar_t>(), offsets.data_ptr<int64_t>(), m, n, c,
          blocks * warps_per_block, split, out.data_ptr<scalar_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

void segment_max_concat_cuda(const at::Tensor& feats, const at::Tensor& offsets,
                             const at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(),
                                  "segment_max_concat", [&] {
    switch (row_vector_width<scalar_t>(feats.data_ptr(), out.data_ptr(), feats.size(1))) {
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
