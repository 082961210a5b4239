// CPU kernel of polarstream::segment_max_concat: per pillar, the channel maxima of its rows
// (ascending, branch-free as in segment_max.cpp, NaN wins), then each of its rows written with
// them beside its own values; the rows of no pillar get zeros beside theirs.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../host/segment_max_concat.h"
#include "../segments.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void write_row(const scalar_t* feats_row, const scalar_t* tail, int64_t c, scalar_t* out_row) {
  std::copy(feats_row, feats_row + c, out_row);
  if (tail == nullptr) {
    std::fill(out_row + c, out_row + 2 * c, scalar_t(0));
  } else {
    std::copy(tail, tail + c, out_row + c);
  }
}

template <typename scalar_t>
void segment_max_concat_kernel(const at::Tensor& feats, const at::Tensor& offsets,
                               const at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t n = feats.size(0), c = feats.size(1), m = offsets.size(0) - 1;
  const scalar_t* f = feats.data_ptr<scalar_t>();
  const int64_t* off = offsets.data_ptr<int64_t>();
  scalar_t* o = out.data_ptr<scalar_t>();
  at::parallel_for(0, m, 256, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> best(c);
    std::vector<scalar_t> pooled(c);
    for (int64_t p = begin; p < end; ++p) {
      const SegmentRange seg = segment_range(off, p, n, n);
      if (seg.end == seg.begin) continue;
      const scalar_t* first = f + seg.begin * c;
      for (int64_t k = 0; k < c; ++k) best[k] = static_cast<acc_t>(first[k]);
      for (int64_t j = seg.begin + 1; j < seg.end; ++j) {
        const scalar_t* __restrict__ row = f + j * c;
        // !(v <= best) holds for v > best and for a NaN v; a NaN best is never replaced
        for (int64_t k = 0; k < c; ++k) {
          const acc_t v = static_cast<acc_t>(row[k]);
          best[k] = (!(v <= best[k]) & (best[k] == best[k])) ? v : best[k];
        }
      }
      for (int64_t k = 0; k < c; ++k) pooled[k] = static_cast<scalar_t>(best[k]);
      for (int64_t j = seg.begin; j < seg.end; ++j) {
        write_row(f + j * c, pooled.data(), c, o + j * 2 * c);
      }
    }
  });
  // The rows of no pillar: before the first segment and from the end of the last one.
  const int64_t head = n > 0 && m >= 0 ? clamp_to(off[0], 0, n) : 0;
  const int64_t tail = std::max(head, n > 0 ? clamp_to(off[m], 0, n) : int64_t(0));
  const auto uncovered = [&](int64_t from, int64_t to) {
    at::parallel_for(from, to, 1024, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) write_row<scalar_t>(f + i * c, nullptr, c, o + i * 2 * c);
    });
  };
  uncovered(0, head);
  uncovered(tail, n);
}

void segment_max_concat_cpu(const at::Tensor& feats, const at::Tensor& offsets,
                            const at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(),
                                  "segment_max_concat", [&] {
    segment_max_concat_kernel<scalar_t>(feats, offsets, out);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("segment_max_concat", with_kernel<segment_max_concat, segment_max_concat_cpu>);
}

}  // namespace polarstream
