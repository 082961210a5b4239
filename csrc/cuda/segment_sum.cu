// CUDA kernel of polarstream::segment_sum: per-pillar sums in ascending point order.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../checks.h"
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

  __device__ void init(State& s) const { s.sum = acc_t(0); }
  __device__ void update(State& s, acc_t v, int64_t) const { s.sum += v; }
  __device__ void finish(const State& s, int64_t i) const { out[i] = static_cast<scalar_t>(s.sum); }
};

at::Tensor segment_sum_cuda(const at::Tensor& feats_in, const at::Tensor& order,
                            const at::Tensor& offsets) {
  check_segment_reduce_args(feats_in, order, offsets);
  c10::cuda::CUDAGuard guard(feats_in.device());
  const at::Tensor feats = feats_in.contiguous();
  at::Tensor out = at::empty({offsets.size(0) - 1, feats.size(1)}, feats.options());
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_sum", [&] {
    launch_segment_reduce(feats.data_ptr<scalar_t>(), order.contiguous(), offsets.contiguous(),
                          feats.size(0), feats.size(1), SumReducer<scalar_t>{out.data_ptr<scalar_t>()});
  });
  return out;
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("segment_sum", &segment_sum_cuda);
}

}  // namespace polarstream
