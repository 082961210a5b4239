// CUDA kernel of polarstream::segment_sum: per-pillar sums in ascending point order.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../host/segment_sum.h"
#include "segment_reduce.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
struct SumReducer {
  using acc_t = at::opmath_type<scalar_t>;
  struct State {
    acc_t sum;
  };
  scalar_t* out;
  int64_t channels;

  __device__ void init(State& s) const { s.sum = acc_t(0); }
  __device__ void update(State& s, acc_t v, int64_t) const { s.sum += v; }
  __device__ void finish(const State& s, int64_t pillar, int64_t c) const {
    out[pillar * channels + c] = static_cast<scalar_t>(s.sum);
  }
};

void segment_sum_cuda(const at::Tensor& feats, const at::Tensor& order,
                      const at::Tensor& offsets, at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_sum", [&] {
    launch_segment_reduce(feats.data_ptr<scalar_t>(), feats.size(0), order, offsets, feats.size(1),
                          SumReducer<scalar_t>{out.data_ptr<scalar_t>(), feats.size(1)});
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("segment_sum", with_kernel<segment_sum, segment_sum_cuda>);
}

}  // namespace polarstream
