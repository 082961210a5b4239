// range_stratified_norm_backward_reduce and range_stratified_norm_backward_apply: the host
// functions shared by the backends and the kernels each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include <cstdint>
#include <tuple>

#include "../stratified_norm.h"
#include "bind.h"

namespace polarstream {

// Per (n, s, c) sums [Nb, S, C] of dy and of dy * (x - mean), dy zeroed where the forward output
// out (when given) is <= 0. dy, x and out share x's memory format; mean is contiguous.
using StratifiedNormReduceKernel = void (*)(const at::Tensor& dy, const at::Tensor& x,
                                            const at::Tensor& mean,
                                            const c10::optional<at::Tensor>& out,
                                            const StrataGeometry& g, at::Tensor& sum_dy,
                                            at::Tensor& sum_dy_xmu);

// dx = dy * k_dy + (x - mean) * k_x + k_c (dy zeroed where out <= 0); statistics contiguous.
using StratifiedNormBackwardApplyKernel = void (*)(const at::Tensor& dy, const at::Tensor& x,
                                                   const at::Tensor& mean,
                                                   const c10::optional<at::Tensor>& out,
                                                   const at::Tensor& k_dy, const at::Tensor& k_x,
                                                   const at::Tensor& k_c, const StrataGeometry& g,
                                                   at::Tensor& dx);

std::tuple<at::Tensor, at::Tensor> range_stratified_norm_backward_reduce(
    StratifiedNormReduceKernel kernel, const at::Tensor& grad_out, const at::Tensor& x,
    const at::Tensor& mean, const c10::optional<at::Tensor>& out, int64_t num_strata);

at::Tensor range_stratified_norm_backward_apply(StratifiedNormBackwardApplyKernel kernel,
                                                const at::Tensor& grad_out, const at::Tensor& x,
                                                const at::Tensor& mean,
                                                const c10::optional<at::Tensor>& out,
                                                const at::Tensor& k_dy, const at::Tensor& k_x,
                                                const at::Tensor& k_c, int64_t num_strata);

}  // namespace polarstream
