// CUDA kernels of the fused range-stratified normalization backward: a two-level reduction of
// sum(dy) and sum(dy * (x - mean)) per (n, s, c), in float64 as on the CPU, and one vectorised
// pass for
// dx = dy * k_dy + (x - mean) * k_x + k_c (dy zeroed where the ReLU output out <= 0).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include "../host/range_stratified_norm_backward.h"
#include "stratified_norm.cuh"

namespace polarstream {
namespace {

// Sums in float64: ``mean`` (the op-math type) is read as the CPU reads it.
template <typename scalar_t, typename acc_t>
struct GradVisit {
  const scalar_t *dy, *x, *out;
  const acc_t* mean;
  StrataGeometry g;
  __device__ GradSums<double> identity() const { return {0.0, 0.0}; }
  __device__ double context(int64_t n, int64_t s, int64_t c) const {
    return static_cast<double>(mean[(n * g.strata + s) * g.groups + c / g.group_size]);
  }
  __device__ void operator()(GradSums<double>& a, int64_t off, double mu) const {
    if (out != nullptr && !(static_cast<double>(out[off]) > 0.0)) return;
    const double d = static_cast<double>(dy[off]);
    a.dy += d;
    a.dy_xmu += d * (static_cast<double>(x[off]) - mu);
  }
};

template <typename acc_t>
__global__ void finalize_sums_kernel(int64_t sets, const GradSums<double>* __restrict__ partials,
                                     int64_t chunks, acc_t* __restrict__ sum_dy,
                                     acc_t* __restrict__ sum_dy_xmu) {
  PS_CUDA_LOOP(k, sets) {
    GradSums<double> acc{0.0, 0.0};
    for (int64_t ch = 0; ch < chunks; ++ch) acc.merge(partials[k * chunks + ch]);
    sum_dy[k] = static_cast<acc_t>(acc.dy);
    sum_dy_xmu[k] = static_cast<acc_t>(acc.dy_xmu);
  }
}

template <typename scalar_t, typename acc_t>
struct BackwardOp {
  const scalar_t *dy, *x, *out;
  scalar_t* dx;
  const acc_t *mean, *k_dy, *k_x, *k_c;
  StrataGeometry g;

  template <int VEC, bool CL>
  __device__ void apply(int64_t i, int64_t n, int64_t s, int64_t c) const {
    using V = Vec<scalar_t, VEC>;
    const V d = *reinterpret_cast<const V*>(dy + i);
    const V xv = *reinterpret_cast<const V*>(x + i);
    V o;
    if (out != nullptr) o = *reinterpret_cast<const V*>(out + i);
    V r;
#pragma unroll
    for (int j = 0; j < VEC; ++j) {
      const int64_t cj = CL ? c + j : c;
      const int64_t gi = (n * g.strata + s) * g.groups + cj / g.group_size;
      acc_t dj = static_cast<acc_t>(d.v[j]);
      if (out != nullptr && !(static_cast<acc_t>(o.v[j]) > acc_t(0))) dj = acc_t(0);
      const acc_t v = dj * k_dy[(n * g.strata + s) * g.channels + cj] +
                      (static_cast<acc_t>(xv.v[j]) - mean[gi]) * k_x[gi] + k_c[gi];
      r.v[j] = static_cast<scalar_t>(v);
    }
    *reinterpret_cast<V*>(dx + i) = r;
  }
};

void backward_reduce_cuda(const at::Tensor& dy, const at::Tensor& x, const at::Tensor& mean,
                          const c10::optional<at::Tensor>& out, const StrataGeometry& g,
                          at::Tensor& sum_dy, at::Tensor& sum_dy_xmu) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const bool channels_last = x.suggest_memory_format() == at::MemoryFormat::ChannelsLast;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_backward_reduce", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const GradVisit<scalar_t, acc_t> visit{dy.data_ptr<scalar_t>(), x.data_ptr<scalar_t>(),
                                           out.has_value() ? out->data_ptr<scalar_t>() : nullptr,
                                           mean.data_ptr<acc_t>(), g};
    at::Tensor partials;
    const int64_t chunks =
        launch_partial_reduce<GradSums<double>>(g, channels_last, visit, x, partials, stream);
    if (sum_dy.numel() > 0) {
      finalize_sums_kernel<acc_t><<<blocks_for(sum_dy.numel()), kThreads, 0, stream>>>(
          sum_dy.numel(), reinterpret_cast<const GradSums<double>*>(partials.data_ptr<uint8_t>()),
          chunks, sum_dy.data_ptr<acc_t>(), sum_dy_xmu.data_ptr<acc_t>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    }
  });
}

void backward_apply_cuda(const at::Tensor& dy, const at::Tensor& x, const at::Tensor& mean,
                         const c10::optional<at::Tensor>& out, const at::Tensor& k_dy,
                         const at::Tensor& k_x, const at::Tensor& k_c, const StrataGeometry& g,
                         at::Tensor& dx) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const bool channels_last = x.suggest_memory_format() == at::MemoryFormat::ChannelsLast;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_backward_apply", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const BackwardOp<scalar_t, acc_t> op{dy.data_ptr<scalar_t>(), x.data_ptr<scalar_t>(),
                                         out.has_value() ? out->data_ptr<scalar_t>() : nullptr,
                                         dx.data_ptr<scalar_t>(), mean.data_ptr<acc_t>(),
                                         k_dy.data_ptr<acc_t>(), k_x.data_ptr<acc_t>(),
                                         k_c.data_ptr<acc_t>(), g};
    constexpr int bytes = sizeof(scalar_t) * vec_width<scalar_t>();
    const bool aligned = is_aligned(op.dy, bytes) && is_aligned(op.x, bytes) &&
                         is_aligned(op.dx, bytes) && (op.out == nullptr || is_aligned(op.out, bytes));
    launch_elementwise<scalar_t>(g, channels_last, aligned, x.numel(), op, stream);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("range_stratified_norm_backward_reduce",
         with_kernel<range_stratified_norm_backward_reduce, backward_reduce_cuda>);
  m.impl("range_stratified_norm_backward_apply",
         with_kernel<range_stratified_norm_backward_apply, backward_apply_cuda>);
}

}  // namespace polarstream
