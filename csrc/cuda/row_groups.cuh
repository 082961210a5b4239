// A warp's pillar max over consecutive feature rows, shared by segment_max_concat and the
// consecutive-row form of segment_max_to_canvas.
//
// The warp takes one pillar (its rows [begin, end) of feats [N, C]); its lanes split into groups
// of `lanes` lanes, lane l reading the 16-byte (VEC-wide) chunk (l % lanes) + k * lanes of a row.
// Group g takes the g-th contiguous block of the pillar's rows and keeps their max in ascending
// row order; the groups' maxima then meet through warp shuffles, the lower group first, so that
// every lane ends with what one pass over the rows in ascending order gives: the first of equal
// values (+0 before -0 stays +0), and the first NaN once one is met. The rows are consecutive
// (no order to look up), so every load of a group's rows can be in flight at once.
#pragma once

#include <ATen/OpMathType.h>

#include <cstdint>

#include "../segments.h"
#include "vec.cuh"

namespace polarstream {

// The lanes' split of a row of `chunks` vectors: `lanes` (a power of two <= 32) per row.
struct RowSplit {
  int64_t chunks;
  int lanes;

  __host__ __device__ int groups() const { return 32 / lanes; }
};

inline RowSplit row_split(int64_t chunks) {
  int lanes = 1;
  while (lanes < 32 && lanes < chunks) lanes *= 2;
  return {chunks, lanes};
}

// Whether v replaces the running max `best` of the rows before it (none seen yet: `empty`).
template <typename acc_t>
__device__ __forceinline__ bool takes_over(bool empty, acc_t best, acc_t v) {
  return empty || (!isnan(best) && (isnan(v) || v > best));
}

// The max of one chunk over a warp's pillar rows.
template <typename acc_t, int VEC>
struct ChunkMax {
  acc_t best[VEC];
  bool seen = false;  // false: the pillar has no row (best is unset)
};

// Every lane's group max of its chunk over its block of the rows [seg.begin, seg.end), then the
// groups' maxima combined; `visit(j, v)` sees each row j's vector v as it is read (only lanes
// whose chunk is inside the row, `active`, read). All lanes of the warp must call.
template <typename scalar_t, int VEC, typename Visit>
__device__ __forceinline__ ChunkMax<at::opmath_type<scalar_t>, VEC> pillar_chunk_max(
    const scalar_t* __restrict__ feats, int64_t c, SegmentRange seg, int64_t chunk, bool active,
    RowSplit split, int lane, Visit visit) {
  using acc_t = at::opmath_type<scalar_t>;
  using V = Vec<scalar_t, VEC>;
  ChunkMax<acc_t, VEC> m;
  const int groups = split.groups(), group = lane / split.lanes;
  const int64_t rows = seg.end - seg.begin, per_group = (rows + groups - 1) / groups;
  const int64_t first = seg.begin + group * per_group;
  const int64_t last = first + per_group < seg.end ? first + per_group : seg.end;
#pragma unroll 4
  for (int64_t j = first; active && j < last; ++j) {
    const V v = *reinterpret_cast<const V*>(feats + j * c + chunk * VEC);
    visit(j, v);
#pragma unroll
    for (int e = 0; e < VEC; ++e) {
      const acc_t x = static_cast<acc_t>(v.v[e]);
      if (takes_over(!m.seen, m.best[e], x)) m.best[e] = x;
    }
    m.seen = true;
  }
  // Group g meets group g ^ (step / lanes); the lower of the two holds the earlier rows.
  for (int step = split.lanes; step < 32; step *= 2) {
    const bool lower = (lane & step) == 0;
    const bool other_seen = __shfl_xor_sync(0xffffffffu, m.seen, step);
#pragma unroll
    for (int e = 0; e < VEC; ++e) {
      const acc_t other = __shfl_xor_sync(0xffffffffu, m.seen ? m.best[e] : acc_t(0), step);
      if (!other_seen) continue;
      if (!m.seen) {
        m.best[e] = other;
      } else {
        const acc_t earlier = lower ? m.best[e] : other, later = lower ? other : m.best[e];
        m.best[e] = takes_over(false, earlier, later) ? later : earlier;
      }
    }
    m.seen = m.seen || other_seen;
  }
  return m;
}

// The widest vector (16 bytes at most) that divides the channels and fits the alignment of
// both pointers.
template <typename scalar_t>
int row_vector_width(const void* feats, const void* out, int64_t c) {
  for (int width = vec_width<scalar_t>(); width > 1; width /= 2) {
    const int bytes = width * static_cast<int>(sizeof(scalar_t));
    if (c % width == 0 && is_aligned(feats, bytes) && is_aligned(out, bytes)) return width;
  }
  return 1;
}

}  // namespace polarstream
