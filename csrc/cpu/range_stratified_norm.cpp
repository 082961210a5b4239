// CPU kernels of polarstream::range_stratified_norm_train (statistics + normalize) and
// polarstream::range_stratified_norm_apply (normalize with given statistics), with optional
// per-(stratum, channel) affine and ReLU. Statistics accumulate in float64.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/ops/add.h>
#include <ATen/ops/rsqrt.h>
#include <torch/library.h>

#include <vector>

#include "../host/range_stratified_norm.h"
#include "stratified_norm_cpu.h"

namespace polarstream {
namespace {

// mean [Nb, S, G] and biased variance of x, merged from per-(n, s, c) accumulators.
template <typename scalar_t>
void stats_kernel(const at::Tensor& x, const StrataGeometry& g, at::Tensor& mean, at::Tensor& var) {
  using stat_t = at::opmath_type<scalar_t>;
  const scalar_t* xp = x.data_ptr<scalar_t>();
  std::vector<MeanM2<double>> part(g.stat_batches * g.strata * g.channels);
  for_each_channel_band(g, Strides4(x), [&](int64_t n, int64_t s, int64_t c, const auto& offsets) {
    MeanM2<double> acc{0, 0, 0};
    offsets([&](int64_t off) { acc.push(static_cast<double>(xp[off])); });
    part[(n * g.strata + s) * g.channels + c] = acc;
  });
  stat_t* mp = mean.data_ptr<stat_t>();
  stat_t* vp = var.data_ptr<stat_t>();
  for (int64_t ns = 0; ns < g.stat_batches * g.strata; ++ns) {
    for (int64_t gi = 0; gi < g.groups; ++gi) {
      MeanM2<double> acc{0, 0, 0};
      for (int64_t c = gi * g.group_size; c < (gi + 1) * g.group_size; ++c)
        acc.merge(part[ns * g.channels + c]);
      mp[ns * g.groups + gi] = static_cast<stat_t>(acc.mean);
      vp[ns * g.groups + gi] = static_cast<stat_t>(acc.n > 0 ? acc.m2 / acc.n : 0.0);
    }
  }
}

// out = (x - mean) * invstd * weight + bias, then ReLU when asked.
template <typename scalar_t>
void apply_kernel(const at::Tensor& x, const at::Tensor& mean, const at::Tensor& invstd,
                  const c10::optional<at::Tensor>& weight, const c10::optional<at::Tensor>& bias,
                  const StrataGeometry& g, bool relu, at::Tensor& out) {
  using stat_t = at::opmath_type<scalar_t>;
  // Per-(n, s, c) mean, scale and shift.
  const int64_t k = g.stat_batches * g.strata * g.channels;
  std::vector<stat_t> mu(k), scale(k), shift(k);
  const stat_t* mp = mean.data_ptr<stat_t>();
  const stat_t* ip = invstd.data_ptr<stat_t>();
  const stat_t* wp = weight.has_value() ? weight->data_ptr<stat_t>() : nullptr;
  const stat_t* bp = bias.has_value() ? bias->data_ptr<stat_t>() : nullptr;
  for (int64_t i = 0; i < k; ++i) {
    const int64_t c = i % g.channels, ns = i / g.channels, sc = i % (g.strata * g.channels);
    const int64_t gi = ns * g.groups + c / g.group_size;
    mu[i] = mp[gi];
    scale[i] = ip[gi] * (wp ? wp[sc] : stat_t(1));
    shift[i] = bp ? bp[sc] : stat_t(0);
  }
  const scalar_t* xp = x.data_ptr<scalar_t>();
  scalar_t* op = out.data_ptr<scalar_t>();
  for_each_element(g, Strides4(x), [&](int64_t off, int64_t n, int64_t s, int64_t c) {
    const int64_t i = (n * g.strata + s) * g.channels + c;
    stat_t v = (static_cast<stat_t>(xp[off]) - mu[i]) * scale[i] + shift[i];
    if (relu && v < stat_t(0)) v = stat_t(0);
    op[off] = static_cast<scalar_t>(v);
  });
}

void train_cpu(const at::Tensor& x, const c10::optional<at::Tensor>& weight,
               const c10::optional<at::Tensor>& bias, const StrataGeometry& g, double eps,
               bool relu, at::Tensor& out, at::Tensor& mean, at::Tensor& invstd, at::Tensor& var) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_train", [&] {
    stats_kernel<scalar_t>(x, g, mean, var);
  });
  at::rsqrt_out(invstd, at::add(var, eps));
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_train", [&] {
    apply_kernel<scalar_t>(x, mean, invstd, weight, bias, g, relu, out);
  });
}

void apply_cpu(const at::Tensor& x, const at::Tensor& mean, const at::Tensor& invstd,
               const c10::optional<at::Tensor>& weight, const c10::optional<at::Tensor>& bias,
               const StrataGeometry& g, bool relu, at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "range_stratified_norm_apply", [&] {
    apply_kernel<scalar_t>(x, mean, invstd, weight, bias, g, relu, out);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("range_stratified_norm_train", with_kernel<range_stratified_norm_train, train_cpu>);
  m.impl("range_stratified_norm_apply", with_kernel<range_stratified_norm_apply, apply_cpu>);
}

}  // namespace polarstream
