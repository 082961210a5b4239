// Host functions of polarstream::range_stratified_norm_train and range_stratified_norm_apply:
// the strata geometry, the affine parameters in the statistics dtype and the outputs.
#include "range_stratified_norm.h"

#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {
namespace {

// Checks an optional affine parameter [S, C] and returns it in the statistics dtype, contiguous.
c10::optional<at::Tensor> affine_param(const c10::optional<at::Tensor>& t, const char* name,
                                       const StrataGeometry& g, const at::Tensor& x) {
  if (!t.has_value()) return c10::nullopt;
  check_floating(*t, name);
  check_same_device(x, "x", *t, name);
  TORCH_CHECK(t->dim() == 2 && t->size(0) == g.strata && t->size(1) == g.channels, name,
              " must be [num_strata, C] = [", g.strata, ", ", g.channels, "], got ", t->sizes());
  return t->to(stats_dtype(x.scalar_type())).contiguous();
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> range_stratified_norm_train(
    StratifiedNormTrainKernel kernel, const at::Tensor& x_in,
    const c10::optional<at::Tensor>& weight_in, const c10::optional<at::Tensor>& bias_in,
    int64_t num_strata, int64_t num_groups, bool per_sample, double eps, bool relu) {
  const StrataGeometry g =
      strata_geometry(x_in, num_strata, num_groups, per_sample ? x_in.size(0) : 1);
  TORCH_CHECK(eps >= 0, "eps must be non-negative, got ", eps);
  const c10::DeviceGuard guard(x_in.device());
  const auto weight = affine_param(weight_in, "weight", g, x_in);
  const auto bias = affine_param(bias_in, "bias", g, x_in);
  const at::Tensor x = x_in.contiguous(x_in.suggest_memory_format());
  const auto opts = x.options().dtype(stats_dtype(x.scalar_type()));
  at::Tensor mean = at::empty({g.stat_batches, g.strata, g.groups}, opts);
  at::Tensor invstd = at::empty_like(mean), var = at::empty_like(mean);
  at::Tensor out = at::empty_like(x);
  kernel(x, weight, bias, g, eps, relu, out, mean, invstd, var);
  return {out, mean, invstd, var};
}

at::Tensor range_stratified_norm_apply(StratifiedNormApplyKernel kernel, const at::Tensor& x_in,
                                       const at::Tensor& mean_in, const at::Tensor& invstd_in,
                                       const c10::optional<at::Tensor>& weight_in,
                                       const c10::optional<at::Tensor>& bias_in,
                                       int64_t num_strata, bool relu) {
  const StrataGeometry g = strata_geometry_from_stats(x_in, mean_in, num_strata);
  check_stats_like(invstd_in, "invstd", g, false, mean_in.scalar_type(), x_in);
  const c10::DeviceGuard guard(x_in.device());
  const auto weight = affine_param(weight_in, "weight", g, x_in);
  const auto bias = affine_param(bias_in, "bias", g, x_in);
  const at::Tensor x = x_in.contiguous(x_in.suggest_memory_format());
  at::Tensor out = at::empty_like(x);
  kernel(x, mean_in.contiguous(), invstd_in.contiguous(), weight, bias, g, relu, out);
  return out;
}

}  // namespace polarstream
