// CPU kernel of polarstream::segment_sum: per-pillar sums over CSR segments, accumulated in the
// op-math type (fp32 for half types) in ascending point order, the same order as on CUDA.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <vector>

#include "../host/segment_sum.h"
#include "../segments.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void segment_sum_kernel(const at::Tensor& feats, const at::Tensor& order,
                        const at::Tensor& offsets, at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t m = offsets.size(0) - 1;
  const int64_t c = feats.size(1);
  const int64_t n = feats.size(0), total = order.size(0);
  const scalar_t* f = feats.data_ptr<scalar_t>();
  const int64_t* ord = order.data_ptr<int64_t>();
  const int64_t* off = offsets.data_ptr<int64_t>();
  scalar_t* o = out.data_ptr<scalar_t>();
  at::parallel_for(0, m, 256, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> acc(c);
    for (int64_t p = begin; p < end; ++p) {
      std::fill(acc.begin(), acc.end(), acc_t(0));
      const SegmentRange seg = segment_range(off, p, total, n);
      for (int64_t j = seg.begin; j < seg.end; ++j) {
        const scalar_t* frow = f + segment_point(ord, j, n) * c;
        for (int64_t k = 0; k < c; ++k) acc[k] += static_cast<acc_t>(frow[k]);
      }
      for (int64_t k = 0; k < c; ++k) o[p * c + k] = static_cast<scalar_t>(acc[k]);
    }
  });
}

void segment_sum_cpu(const at::Tensor& feats, const at::Tensor& order,
                     const at::Tensor& offsets, at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_sum",
                                  [&] { segment_sum_kernel<scalar_t>(feats, order, offsets, out); });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("segment_sum", with_kernel<segment_sum, segment_sum_cpu>);
}

}  // namespace polarstream
