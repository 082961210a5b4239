// CUDA kernel of polarstream::segment_max: per-pillar max with the lowest-index argmax.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../host/segment_max.h"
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

void segment_max_cuda(const at::Tensor& feats, const at::Tensor& order,
                      const at::Tensor& offsets, at::Tensor& out, at::Tensor& argmax) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(), "segment_max", [&] {
    launch_segment_reduce(feats.data_ptr<scalar_t>(), feats.size(0), order, offsets, feats.size(1),
                          MaxReducer<scalar_t>{out.data_ptr<scalar_t>(), argmax.data_ptr<int64_t>()});
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("segment_max", with_kernel<segment_max, segment_max_cuda>);
}

}  // namespace polarstream
