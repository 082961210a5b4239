// CUDA kernel of polarstream::segment_max: per-pillar max with the lowest-index argmax.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../checks.h"
#include "segment_reduce.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
struct MaxReducer {
  using acc_t = at::opmath_type<scalar_t>;
  struct State {
    acc_t best;
    int64_t index;
  };
  scalar_t* out;
  int64_t* argmax;

  __device__ void init(State& s) const {
    s.best = acc_t(0);
    s.index = -1;
  }
  // Strict comparison in ascending point order keeps the lowest index on ties; NaN wins.
  __device__ void update(State& s, acc_t v, int64_t point) const {
    if (s.index < 0 || (!isnan(s.best) && (isnan(v) || v > s.best))) {
      s.best = v;
      s.index = point;
    }
  }
  __device__ void finish(const State& s, int64_t i) const {
    out[i] = static_cast<scalar_t>(s.best);
    argmax[i] = s.index;
  }
};

std::tuple<at::Tensor, at::Tensor> segment_max_cuda(const at::Tensor& feats_in,
                                                    const at::Tensor& order,
                                                    const at::Tensor& offsets) {
  check_segment_reduce_args(feats_in, order, offsets);
  c10::cuda::CUDAGuard guard(feats_in.device());
  const at::Tensor feats = feats_in.contiguous();
  const int64_t m = offsets.size(0) - 1;
  at::Tensor out = at::empty({m, feats.size(1)}, feats.options());
  at::Tensor argmax = at::empty({m, feats.size(1)}, feats.options().dtype(at::kLong));
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_max", [&] {
    launch_segment_reduce(feats.data_ptr<scalar_t>(), order.contiguous(), offsets.contiguous(),
                          feats.size(0), feats.size(1),
                          MaxReducer<scalar_t>{out.data_ptr<scalar_t>(), argmax.data_ptr<int64_t>()});
  });
  return {out, argmax};
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("segment_max", &segment_max_cuda);
}

}  // namespace polarstream
