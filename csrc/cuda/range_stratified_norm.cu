// CUDA kernels of polarstream::range_stratified_norm_train and range_stratified_norm_apply:
// a two-level (count, mean, M2) reduction for the per-(n, s, g) statistics, in float64 as on the
// CPU (lidar features sit far from zero: an fp32 mean rounds off what the variance needs), each
// thread summing about a shift (ShiftedMoments) rather than dividing per element, and
// one vectorised normalize + affine (+ ReLU) pass in the op-math type.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include "../host/range_stratified_norm.h"
#include "stratified_norm.cuh"

namespace polarstream {
namespace {

// A running (count, mean, M2) kept by each thread as sums of d = v - shift and d^2 about the
// first value it saw: no division per element (MeanM2::push divides by the count each time),
// exact in exact arithmetic and as stable as Welford's form, the shift being a member of the set
// ((shift - mean)^2 <= M2). Merges (the block's tree, the finalize) go through MeanM2's
// (Chan et al.); a merged value is stored with shift = mean, s1 = 0, s2 = M2.
template <typename T>
struct ShiftedMoments {
  T n, shift, s1, s2;

  __device__ void push(T v) {
    if (n == T(0)) shift = v;
    const T d = v - shift;
    n += T(1);
    s1 += d;
    s2 += d * d;
  }

  __device__ MeanM2<T> moments() const {
    if (n == T(0)) return {T(0), T(0), T(0)};
    const T m = s1 / n, m2 = s2 - s1 * m;
    return {n, shift + m, m2 < T(0) ? T(0) : m2};  // (NaN stays NaN)
  }

  __device__ void merge(const ShiftedMoments& o) {
    MeanM2<T> a = moments();
    a.merge(o.moments());
    *this = {a.n, a.mean, T(0), a.m2};
  }
};

template <typename scalar_t, typename acc_t>
struct StatsVisit {
  const scalar_t* x;
  __device__ ShiftedMoments<acc_t> identity() const {
    return {acc_t(0), acc_t(0), acc_t(0), acc_t(0)};
  }
  __device__ int context(int64_t, int64_t, int64_t) const { return 0; }
  __device__ void operator()(ShiftedMoments<acc_t>& a, int64_t off, int) const {
    a.push(static_cast<acc_t>(x[off]));
  }
};

// One thread per (n, s, g): merges the float64 partials of the group's channels and the chunks,
// then rounds mean and variance to the op-math type as the CPU does (invstd from the rounded
// variance, as the CPU's rsqrt(var + eps)).
template <typename acc_t>
__global__ void finalize_stats_kernel(StrataGeometry g,
                                      const ShiftedMoments<double>* __restrict__ partials,
                                      int64_t chunks, acc_t eps, acc_t* __restrict__ mean,
                                      acc_t* __restrict__ invstd, acc_t* __restrict__ var) {
  PS_CUDA_LOOP(k, g.stat_batches * g.strata * g.groups) {
    const int64_t gi = k % g.groups, ns = k / g.groups;
    MeanM2<double> acc{0.0, 0.0, 0.0};
    for (int64_t c = gi * g.group_size; c < (gi + 1) * g.group_size; ++c)
      for (int64_t ch = 0; ch < chunks; ++ch)
        acc.merge(partials[(ns * g.channels + c) * chunks + ch].moments());
    const acc_t v = static_cast<acc_t>(acc.n > 0.0 ? acc.m2 / acc.n : 0.0);
    mean[k] = static_cast<acc_t>(acc.mean);
    var[k] = v;
    invstd[k] = acc_t(1) / std::sqrt(v + eps);
  }
}

template <typename scalar_t, typename acc_t>
struct ApplyOp {
  const scalar_t* x;
  scalar_t* y;
  const acc_t *mean, *invstd, *weight, *bias;
  StrataGeometry g;
  bool relu;

  template <int VEC, bool CL>
  __device__ void apply(int64_t i, int64_t n, int64_t s, int64_t c) const {
    const Vec<scalar_t, VEC> in = *reinterpret_cast<const Vec<scalar_t, VEC>*>(x + i);
    Vec<scalar_t, VEC> out;
#pragma unroll
    for (int j = 0; j < VEC; ++j) {
      const int64_t cj = CL ? c + j : c;
      const int64_t gi = (n * g.strata + s) * g.groups + cj / g.group_size;
      const int64_t p = s * g.channels + cj;
      const acc_t scale = invstd[gi] * (weight != nullptr ? weight[p] : acc_t(1));
      acc_t v = (static_cast<acc_t>(in.v[j]) - mean[gi]) * scale + (bias != nullptr ? bias[p] : acc_t(0));
      if (relu && v < acc_t(0)) v = acc_t(0);
      out.v[j] = static_cast<scalar_t>(v);
    }
    *reinterpret_cast<Vec<scalar_t, VEC>*>(y + i) = out;
  }
};

template <typename scalar_t>
void apply_launch(const at::Tensor& x, const at::Tensor& mean, const at::Tensor& invstd,
                  const c10::optional<at::Tensor>& weight, const c10::optional<at::Tensor>& bias,
                  const StrataGeometry& g, bool relu, at::Tensor& out, cudaStream_t stream) {
  using acc_t = at::opmath_type<scalar_t>;
  const ApplyOp<scalar_t, acc_t> op{x.data_ptr<scalar_t>(), out.data_ptr<scalar_t>(),
                                    mean.data_ptr<acc_t>(), invstd.data_ptr<acc_t>(),
                                    weight.has_value() ? weight->data_ptr<acc_t>() : nullptr,
                                    bias.has_value() ? bias->data_ptr<acc_t>() : nullptr, g, relu};
  constexpr int bytes = sizeof(scalar_t) * vec_width<scalar_t>();
  const bool aligned = is_aligned(op.x, bytes) && is_aligned(op.y, bytes);
  launch_elementwise<scalar_t>(g, x.suggest_memory_format() == at::MemoryFormat::ChannelsLast,
                               aligned, x.numel(), op, stream);
}

void train_cuda(const at::Tensor& x, const c10::optional<at::Tensor>& weight,
                const c10::optional<at::Tensor>& bias, const StrataGeometry& g, double eps,
                bool relu, at::Tensor& out, at::Tensor& mean, at::Tensor& invstd, at::Tensor& var) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const bool channels_last = x.suggest_memory_format() == at::MemoryFormat::ChannelsLast;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_train", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    at::Tensor partials;
    const int64_t chunks = launch_partial_reduce<ShiftedMoments<double>>(
        g, channels_last, StatsVisit<scalar_t, double>{x.data_ptr<scalar_t>()}, x, partials, stream);
    if (mean.numel() > 0) {
      finalize_stats_kernel<acc_t><<<blocks_for(mean.numel()), kThreads, 0, stream>>>(
          g, reinterpret_cast<const ShiftedMoments<double>*>(partials.data_ptr<uint8_t>()), chunks,
          static_cast<acc_t>(eps), mean.data_ptr<acc_t>(), invstd.data_ptr<acc_t>(),
          var.data_ptr<acc_t>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    }
    apply_launch<scalar_t>(x, mean, invstd, weight, bias, g, relu, out, stream);
  });
}

void apply_cuda(const at::Tensor& x, const at::Tensor& mean, const at::Tensor& invstd,
                const c10::optional<at::Tensor>& weight, const c10::optional<at::Tensor>& bias,
                const StrataGeometry& g, bool relu, at::Tensor& out) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_apply", [&] {
    apply_launch<scalar_t>(x, mean, invstd, weight, bias, g, relu, out, stream);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("range_stratified_norm_train", with_kernel<range_stratified_norm_train, train_cuda>);
  m.impl("range_stratified_norm_apply", with_kernel<range_stratified_norm_apply, apply_cuda>);
}

}  // namespace polarstream
