// CPU kernel of polarstream::segment_max: per-pillar max and argmax over CSR segments.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>


#include "segments.h"

namespace polarstream {
namespace {

// Points of a segment are visited in ascending index, so a strict comparison keeps the lowest
// index on ties; NaN beats every number and the first NaN wins.
template <typename scalar_t>
void segment_max_kernel(const at::Tensor& feats, const at::Tensor& order,
                        const at::Tensor& offsets, at::Tensor& out, at::Tensor& argmax) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t m = offsets.size(0) - 1;
  const int64_t c = feats.size(1);
  const scalar_t* f = feats.data_ptr<scalar_t>();
  const int64_t* ord = order.data_ptr<int64_t>();
  const int64_t* off = offsets.data_ptr<int64_t>();
  scalar_t* o = out.data_ptr<scalar_t>();
  int64_t* a = argmax.data_ptr<int64_t>();
  at::parallel_for(0, m, 256, [&](int64_t begin, int64_t end) {
    for (int64_t p = begin; p < end; ++p) {
      scalar_t* orow = o + p * c;
      int64_t* arow = a + p * c;
      if (off[p] == off[p + 1]) {
        std::fill(orow, orow + c, scalar_t(0));
        std::fill(arow, arow + c, int64_t(-1));
        continue;
      }
      const int64_t first = ord[off[p]];
      std::copy(f + first * c, f + (first + 1) * c, orow);
      std::fill(arow, arow + c, first);
      for (int64_t j = off[p] + 1; j < off[p + 1]; ++j) {
        const int64_t point = ord[j];
        const scalar_t* frow = f + point * c;
        // Branch-free so that the compiler can vectorise the channel loop.
        for (int64_t k = 0; k < c; ++k) {
          const acc_t best = static_cast<acc_t>(orow[k]);
          const acc_t v = static_cast<acc_t>(frow[k]);
          const bool take = (v > best) | ((v != v) & (best == best));
          orow[k] = take ? frow[k] : orow[k];
          arow[k] = take ? point : arow[k];
        }
      }
    }
  });
}

std::tuple<at::Tensor, at::Tensor> segment_max_cpu(const at::Tensor& feats_in,
                                                   const at::Tensor& order,
                                                   const at::Tensor& offsets) {
  check_segment_reduce_args(feats_in, order, offsets);
  const at::Tensor feats = feats_in.contiguous();
  check_segments_cpu(order, offsets, feats.size(0));
  const int64_t m = offsets.size(0) - 1;
  at::Tensor out = at::empty({m, feats.size(1)}, feats.options());
  at::Tensor argmax = at::empty({m, feats.size(1)}, feats.options().dtype(at::kLong));
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_max",
                                  [&] { segment_max_kernel<scalar_t>(feats, order, offsets, out, argmax); });
  return {out, argmax};
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("segment_max", &segment_max_cpu);
}

}  // namespace polarstream
