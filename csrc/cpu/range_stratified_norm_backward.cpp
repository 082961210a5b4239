// CPU kernels of the fused range-stratified normalization backward:
// range_stratified_norm_backward_reduce gives per-(n, s, c) sum(dy) and sum(dy * (x - mean));
// range_stratified_norm_backward_apply gives dx = dy * k_dy + (x - mean) * k_x + k_c.
// With out (the forward output of a fused ReLU) given, dy is zero where out <= 0.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include "../host/range_stratified_norm_backward.h"
#include "stratified_norm_cpu.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void reduce_kernel(const at::Tensor& dy, const at::Tensor& x, const at::Tensor& mean,
                   const c10::optional<at::Tensor>& out, const StrataGeometry& g,
                   at::Tensor& sum_dy, at::Tensor& sum_dy_xmu) {
  using stat_t = at::opmath_type<scalar_t>;
  const scalar_t* dp = dy.data_ptr<scalar_t>();
  const scalar_t* xp = x.data_ptr<scalar_t>();
  const scalar_t* op = out.has_value() ? out->data_ptr<scalar_t>() : nullptr;
  const stat_t* mp = mean.data_ptr<stat_t>();
  stat_t* s1 = sum_dy.data_ptr<stat_t>();
  stat_t* s2 = sum_dy_xmu.data_ptr<stat_t>();
  for_each_channel_band(g, Strides4(x), [&](int64_t n, int64_t s, int64_t c, const auto& offsets) {
    const double mu = mp[(n * g.strata + s) * g.groups + c / g.group_size];
    GradSums<double> acc{0, 0};
    offsets([&](int64_t off) {
      if (op != nullptr && !(static_cast<double>(op[off]) > 0)) return;
      const double d = static_cast<double>(dp[off]);
      acc.dy += d;
      acc.dy_xmu += d * (static_cast<double>(xp[off]) - mu);
    });
    const int64_t i = (n * g.strata + s) * g.channels + c;
    s1[i] = static_cast<stat_t>(acc.dy);
    s2[i] = static_cast<stat_t>(acc.dy_xmu);
  });
}

template <typename scalar_t>
void apply_kernel(const at::Tensor& dy, const at::Tensor& x, const at::Tensor& mean,
                  const c10::optional<at::Tensor>& out, const at::Tensor& k_dy,
                  const at::Tensor& k_x, const at::Tensor& k_c, const StrataGeometry& g,
                  at::Tensor& dx) {
  using stat_t = at::opmath_type<scalar_t>;
  const scalar_t* dp = dy.data_ptr<scalar_t>();
  const scalar_t* xp = x.data_ptr<scalar_t>();
  const scalar_t* op = out.has_value() ? out->data_ptr<scalar_t>() : nullptr;
  const stat_t* mp = mean.data_ptr<stat_t>();
  const stat_t* kd = k_dy.data_ptr<stat_t>();
  const stat_t* kx = k_x.data_ptr<stat_t>();
  const stat_t* kc = k_c.data_ptr<stat_t>();
  scalar_t* gp = dx.data_ptr<scalar_t>();
  for_each_element(g, Strides4(x), [&](int64_t off, int64_t n, int64_t s, int64_t c) {
    const int64_t gi = (n * g.strata + s) * g.groups + c / g.group_size;
    stat_t d = static_cast<stat_t>(dp[off]);
    if (op != nullptr && !(static_cast<stat_t>(op[off]) > stat_t(0))) d = stat_t(0);
    const stat_t v = d * kd[(n * g.strata + s) * g.channels + c] +
                     (static_cast<stat_t>(xp[off]) - mp[gi]) * kx[gi] + kc[gi];
    gp[off] = static_cast<scalar_t>(v);
  });
}

void backward_reduce_cpu(const at::Tensor& dy, const at::Tensor& x, const at::Tensor& mean,
                         const c10::optional<at::Tensor>& out, const StrataGeometry& g,
                         at::Tensor& sum_dy, at::Tensor& sum_dy_xmu) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_backward_reduce", [&] {
    reduce_kernel<scalar_t>(dy, x, mean, out, g, sum_dy, sum_dy_xmu);
  });
}

void backward_apply_cpu(const at::Tensor& dy, const at::Tensor& x, const at::Tensor& mean,
                        const c10::optional<at::Tensor>& out, const at::Tensor& k_dy,
                        const at::Tensor& k_x, const at::Tensor& k_c, const StrataGeometry& g,
                        at::Tensor& dx) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_backward_apply", [&] {
    apply_kernel<scalar_t>(dy, x, mean, out, k_dy, k_x, k_c, g, dx);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("range_stratified_norm_backward_reduce",
         with_kernel<range_stratified_norm_backward_reduce, backward_reduce_cpu>);
  m.impl("range_stratified_norm_backward_apply",
         with_kernel<range_stratified_norm_backward_apply, backward_apply_cpu>);
}

}  // namespace polarstream
