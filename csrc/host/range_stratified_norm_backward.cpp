// Host functions of the fused range-stratified normalization backward: checks of the gradient,
// the forward output and the statistics, and the outputs.
#include "range_stratified_norm_backward.h"

#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {
namespace {

// Checks a tensor that must match x elementwise and returns it in x's memory format.
at::Tensor like_x(const at::Tensor& t, const char* name, const at::Tensor& x) {
  check_dtype(t, x.scalar_type(), name);
  check_same_device(x, "x", t, name);
  TORCH_CHECK(t.sizes() == x.sizes(), name, " must have the shape of x ", x.sizes(), ", got ",
              t.sizes());
  return t.contiguous(x.suggest_memory_format());
}

// The forward output when given, checked like x.
c10::optional<at::Tensor> optional_like_x(const c10::optional<at::Tensor>& t, const at::Tensor& x) {
  if (!t.has_value()) return c10::nullopt;
  return like_x(*t, "out", x);
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> range_stratified_norm_backward_reduce(
    StratifiedNormReduceKernel kernel, const at::Tensor& grad_in, const at::Tensor& x_in,
    const at::Tensor& mean_in, const c10::optional<at::Tensor>& out_in, int64_t num_strata) {
  const StrataGeometry g = strata_geometry_from_stats(x_in, mean_in, num_strata);
  const c10::DeviceGuard guard(x_in.device());
  const at::Tensor x = x_in.contiguous(x_in.suggest_memory_format());
  const at::Tensor dy = like_x(grad_in, "grad_out", x);
  const c10::optional<at::Tensor> out = optional_like_x(out_in, x);
  const at::Tensor mean = mean_in.contiguous();
  at::Tensor sum_dy = at::empty({g.stat_batches, g.strata, g.channels}, mean.options());
  at::Tensor sum_dy_xmu = at::empty_like(sum_dy);
  kernel(dy, x, mean, out, g, sum_dy, sum_dy_xmu);
  return {sum_dy, sum_dy_xmu};
}

at::Tensor range_stratified_norm_backward_apply(StratifiedNormBackwardApplyKernel kernel,
                                                const at::Tensor& grad_in, const at::Tensor& x_in,
                                                const at::Tensor& mean_in,
                                                const c10::optional<at::Tensor>& out_in,
                                                const at::Tensor& k_dy, const at::Tensor& k_x,
                                                const at::Tensor& k_c, int64_t num_strata) {
  const StrataGeometry g = strata_geometry_from_stats(x_in, mean_in, num_strata);
  check_stats_like(k_dy, "k_dy", g, true, mean_in.scalar_type(), x_in);
  check_stats_like(k_x, "k_x", g, false, mean_in.scalar_type(), x_in);
  check_stats_like(k_c, "k_c", g, false, mean_in.scalar_type(), x_in);
  const c10::DeviceGuard guard(x_in.device());
  const at::Tensor x = x_in.contiguous(x_in.suggest_memory_format());
  const at::Tensor dy = like_x(grad_in, "grad_out", x);
  const c10::optional<at::Tensor> out = optional_like_x(out_in, x);
  at::Tensor dx = at::empty_like(x);
  kernel(dy, x, mean_in.contiguous(), out, k_dy.contiguous(), k_x.contiguous(), k_c.contiguous(),
         g, dx);
  return dx;
}

}  // namespace polarstream
