// Warp-per-pillar reduction over CSR segments, shared by segment_max and segment_sum.
//
// Warp w reduces pillar w: lane l handles VEC consecutive channels at (l + 32 k) * VEC, k <
// kSlots, per pass (one coalesced VEC-wide load per row and slot; VEC = 1, 2 or 4 by the launch
// rule below), visiting the pillar's points in ascending index, so results are deterministic and
// equal to the CPU kernels' (same order, same accumulation type, whatever VEC). The segments are
// read through csrc/segments.h, so every read is in bounds whether or not the host checked them.
#pragma once

#include <ATen/OpMathType.h>

#include "../segments.h"
#include "cuda_utils.cuh"
#include "vec.cuh"

namespace polarstream {

constexpr int kSlots = 4;
constexpr int kWarpsPerBlock = kThreads / 32;

// Reducer concept: struct with `acc_t`, `State`, `init(State&)`, `update(State&, acc_t v, int64_t
// point)`, `finish(const State&, int64_t pillar, int64_t channel)`.
template <typename Reducer, typename scalar_t, int VEC>
__global__ void segment_reduce_kernel(const scalar_t* __restrict__ feats,
                                      const int64_t* __restrict__ order,
                                      const int64_t* __restrict__ offsets, int64_t num_pillars,
                                      int64_t total, int64_t num_points, int64_t channels,
                                      Reducer reducer) {
  using acc_t = at::opmath_type<scalar_t>;
  using V = Vec<scalar_t, VEC>;
  const int64_t pillar = (static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x) / 32;
  const int lane = threadIdx.x % 32;
  if (pillar >= num_pillars) return;
  const SegmentRange seg = segment_range(offsets, pillar, total, num_points);
  for (int64_t c0 = 0; c0 < channels; c0 += 32 * kSlots * VEC) {
    typename Reducer::State state[kSlots][VEC];
#pragma unroll
    for (int k = 0; k < kSlots; ++k) {
#pragma unroll
      for (int e = 0; e < VEC; ++e) reducer.init(state[k][e]);
    }
#pragma unroll 4
    for (int64_t j = seg.begin; j < seg.end; ++j) {
      const int64_t point = segment_point(order, j, num_points);
      const scalar_t* row = feats + point * channels;
#pragma unroll
      for (int k = 0; k < kSlots; ++k) {
        const int64_t c = c0 + (lane + 32 * k) * VEC;  // channels % VEC == 0: all VEC or none
        if (c < channels) {
          const V v = *reinterpret_cast<const V*>(row + c);
#pragma unroll
          for (int e = 0; e < VEC; ++e) reducer.update(state[k][e], static_cast<acc_t>(v.v[e]), point);
        }
      }
    }
#pragma unroll
    for (int k = 0; k < kSlots; ++k) {
      const int64_t c = c0 + (lane + 32 * k) * VEC;
      if (c < channels) {
#pragma unroll
        for (int e = 0; e < VEC; ++e) reducer.finish(state[k][e], pillar, c + e);
      }
    }
  }
}

// The vector width of the reduction: the widest of 4, 2, 1 that divides the channels, keeps the
// rows aligned and still gives every lane of a warp a vector (channels >= 32 * VEC).
template <typename scalar_t>
int segment_vector_width(const scalar_t* feats, int64_t channels) {
  for (int width = 4; width > 1; width /= 2) {
    if (width <= vec_width<scalar_t>() && channels % width == 0 && channels >= 32 * width &&
        is_aligned(feats, width * static_cast<int>(sizeof(scalar_t)))) {
      return width;
    }
  }
  return 1;
}

template <typename Reducer, typename scalar_t>
void launch_segment_reduce(const scalar_t* feats, int64_t num_points, const at::Tensor& order,
                           const at::Tensor& offsets, int64_t channels, const Reducer& reducer) {
  const int64_t num_pillars = offsets.size(0) - 1;
  if (num_pillars == 0 || channels == 0) return;
  const int64_t blocks = (num_pillars + kWarpsPerBlock - 1) / kWarpsPerBlock;
  TORCH_CHECK(blocks < (int64_t(1) << 31), "too many pillars");
  // an undefined order: the rows are grouped by pillar already (csrc/segments.h)
  const int64_t* order_ptr = order.defined() ? order.data_ptr<int64_t>() : nullptr;
  const int64_t total = order.defined() ? order.size(0) : num_points;
  const auto launch = [&](auto kernel) {
    kernel<<<static_cast<unsigned int>(blocks), kThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(
        feats, order_ptr, offsets.data_ptr<int64_t>(), num_pillars, total, num_points, channels,
        reducer);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  };
  switch (segment_vector_width(feats, channels)) {
    case 4: launch(segment_reduce_kernel<Reducer, scalar_t, 4>); break;
    case 2: launch(segment_reduce_kernel<Reducer, scalar_t, 2>); break;
    default: launch(segment_reduce_kernel<Reducer, scalar_t, 1>); break;
  }
}

}  // namespace polarstream
