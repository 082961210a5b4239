// context_pad: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include <cstdint>

#include "bind.h"

namespace polarstream {

// Writes to out [B, C, H + 2 pad_rows, W + 2 pad_cols] (x's memory format, not empty) the rows of
// trailing, x and leading stacked, zeros for a missing source and in the pad_cols side columns.
using ContextPadKernel = void (*)(const at::Tensor& x, const c10::optional<at::Tensor>& trailing,
                                  const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                                  int64_t pad_cols, at::Tensor& out);

at::Tensor context_pad(ContextPadKernel kernel, const at::Tensor& x,
                       const c10::optional<at::Tensor>& trailing,
                       const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                       int64_t pad_cols);

}  // namespace polarstream
