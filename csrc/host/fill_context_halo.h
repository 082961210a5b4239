// fill_context_halo_: the host function shared by the backends and the kernel each backend
// supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include <cstdint>

#include "bind.h"

namespace polarstream {

// Writes the halo of padded [B, C, H + 2 pad_rows, W + 2 pad_cols] (csrc/context_halo.h; not
// empty) from trailing / leading [B, C, pad_rows, W] and, with relu_input [B, C, H, W], its
// interior as relu(relu_input + relu_bias) (relu_bias: [C] contiguous, or none); without it the
// interior is left as it is.
using ContextHaloKernel = void (*)(const at::Tensor& padded,
                                   const c10::optional<at::Tensor>& trailing,
                                   const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                                   int64_t pad_cols, const c10::optional<at::Tensor>& relu_input,
                                   const c10::optional<at::Tensor>& relu_bias);

void fill_context_halo_(ContextHaloKernel kernel, const at::Tensor& padded,
                        const c10::optional<at::Tensor>& trailing,
                        const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                        int64_t pad_cols, const c10::optional<at::Tensor>& relu_input,
                        const c10::optional<at::Tensor>& relu_bias);

}  // namespace polarstream
