// CPU kernel of polarstream::segment_max, segment_max_values and segment_max_to_canvas:
// per-pillar max (and argmax) over CSR segments, written to rows or to canvas cells.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <type_traits>
#include <vector>

#include "../host/segment_max.h"
#include "../segments.h"

namespace polarstream {
namespace {

// Index type of a point's position inside its segment: as wide as scalar_t's accumulation type,
// so that the value and position selects of the channel loop vectorise with the same lanes.
template <typename acc_t>
using position_t = std::conditional_t<sizeof(acc_t) == 8, int64_t, int32_t>;

// Points of a segment are visited in ascending index, so a strict comparison keeps the lowest
// index on ties; NaN beats every number and the first NaN wins. The winners' positions are only
// tracked (and argmax written) when with_argmax (segment_max).
template <typename scalar_t, bool with_argmax>
void segment_max_kernel(const at::Tensor& feats, const at::Tensor& order,
                        const at::Tensor& offsets, const at::Tensor& out,
                        const PillarDestination& dest, const at::Tensor& argmax) {
  using acc_t = at::opmath_type<scalar_t>;
  using pos_t = position_t<acc_t>;
  const int64_t m = offsets.size(0) - 1;
  const int64_t c = feats.size(1);
  const int64_t n = feats.size(0), total = order.defined() ? order.size(0) : n;
  const int64_t stride = dest.channel_stride();
  const scalar_t* f = feats.data_ptr<scalar_t>();
  const int64_t* ord = order.defined() ? order.data_ptr<int64_t>() : nullptr;
  const int64_t* off = offsets.data_ptr<int64_t>();
  scalar_t* o = out.data_ptr<scalar_t>();
  int64_t* a = with_argmax ? argmax.data_ptr<int64_t>() : nullptr;
  at::parallel_for(0, m, 256, [&](int64_t begin, int64_t end) {
    // Per channel, the running max (accumulation type) and the winner's position in the segment.
    std::vector<acc_t> best_buffer(c);
    std::vector<pos_t> position_buffer(with_argmax ? c : 0);
    acc_t* __restrict__ best = best_buffer.data();
    pos_t* __restrict__ pos = position_buffer.data();
    for (int64_t p = begin; p < end; ++p) {
      const int64_t base = dest.base(p);
      if (base < 0 && !with_argmax) continue;
      const SegmentRange seg = segment_range(off, p, total, n);
      const int64_t start = seg.begin, count = seg.end - seg.begin;
      if (count == 0) {
        if (base >= 0) {
          for (int64_t k = 0; k < c; ++k) o[base + k * stride] = scalar_t(0);
        }
        if constexpr (with_argmax) std::fill(a + p * c, a + (p + 1) * c, int64_t(-1));
        continue;
      }
      const scalar_t* first = f + segment_point(ord, start, n) * c;
      for (int64_t k = 0; k < c; ++k) best[k] = static_cast<acc_t>(first[k]);
      if constexpr (with_argmax) std::fill(pos, pos + c, pos_t(0));
      for (int64_t j = 1; j < count; ++j) {
        const scalar_t* __restrict__ frow = f + segment_point(ord, start + j, n) * c;
        const pos_t here = static_cast<pos_t>(j);
        // Branch-free so that the compiler can vectorise the channel loop. !(v <= best) holds
        // for v > best and for a NaN v; a NaN best (best != best) is never replaced.
        for (int64_t k = 0; k < c; ++k) {
          const acc_t v = static_cast<acc_t>(frow[k]);
          const bool take = !(v <= best[k]) & (best[k] == best[k]);
          best[k] = take ? v : best[k];
          if constexpr (with_argmax) pos[k] = take ? here : pos[k];
        }
      }
      if (base >= 0) {
        for (int64_t k = 0; k < c; ++k) o[base + k * stride] = static_cast<scalar_t>(best[k]);
      }
      if constexpr (with_argmax) {
        for (int64_t k = 0; k < c; ++k) a[p * c + k] = segment_point(ord, start + pos[k], n);
      }
    }
  });
}

void segment_max_cpu(const at::Tensor& feats, const at::Tensor& order, const at::Tensor& offsets,
                     const at::Tensor& out, const PillarDestination& dest,
                     const at::Tensor& argmax) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_max",
                                  [&] {
    if (argmax.defined()) {
      segment_max_kernel<scalar_t, true>(feats, order, offsets, out, dest, argmax);
    } else {
      segment_max_kernel<scalar_t, false>(feats, order, offsets, out, dest, argmax);
    }
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("segment_max", with_kernel<segment_max, segment_max_cpu>);
  m.impl("segment_max_values", with_kernel<segment_max_values, segment_max_cpu>);
  m.impl("segment_max_to_canvas", with_kernel<segment_max_to_canvas, segment_max_cpu>);
}

}  // namespace polarstream
