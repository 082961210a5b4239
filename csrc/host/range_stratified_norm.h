// range_stratified_norm_train and range_stratified_norm_apply: the host functions shared by the
// backends and the kernels each backend supplies (csrc/stratified_norm.h gives the geometry).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include <cstdint>
#include <tuple>

#include "../stratified_norm.h"
#include "bind.h"

namespace polarstream {

// Statistics of x (mean, invstd = 1 / sqrt(var + eps), biased var: [Nb, S, G] in the statistics
// dtype) and out = (x - mean) * invstd * weight + bias, then ReLU when relu. x and out share x's
// memory format; weight and bias ([S, C]) are contiguous in the statistics dtype.
using StratifiedNormTrainKernel = void (*)(const at::Tensor& x,
                                           const c10::optional<at::Tensor>& weight,
                                           const c10::optional<at::Tensor>& bias,
                                           const StrataGeometry& g, double eps, bool relu,
                                           at::Tensor& out, at::Tensor& mean, at::Tensor& invstd,
                                           at::Tensor& var);

// out = (x - mean) * invstd * weight + bias (then ReLU) with the given contiguous statistics.
using StratifiedNormApplyKernel = void (*)(const at::Tensor& x, const at::Tensor& mean,
                                           const at::Tensor& invstd,
                                           const c10::optional<at::Tensor>& weight,
                                           const c10::optional<at::Tensor>& bias,
                                           const StrataGeometry& g, bool relu, at::Tensor& out);

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> range_stratified_norm_train(
    StratifiedNormTrainKernel kernel, const at::Tensor& x, const c10::optional<at::Tensor>& weight,
    const c10::optional<at::Tensor>& bias, int64_t num_strata, int64_t num_groups,
    bool per_sample, double eps, bool relu);

at::Tensor range_stratified_norm_apply(StratifiedNormApplyKernel kernel, const at::Tensor& x,
                                       const at::Tensor& mean, const at::Tensor& invstd,
                                       const c10::optional<at::Tensor>& weight,
                                       const c10::optional<at::Tensor>& bias, int64_t num_strata,
                                       bool relu);

}  // namespace polarstream
