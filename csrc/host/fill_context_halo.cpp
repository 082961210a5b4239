// Host function of polarstream::fill_context_halo_: checks padded [B, C, H + 2 pad_rows,
// W + 2 pad_cols], the optional trailing / leading rows [B, C, pad_rows, W], the optional
// relu_input [B, C, H, W] of the interior and its optional per-channel relu_bias [C]. Shape
// errors are ValueErrors in Python.
#include "fill_context_halo.h"

#include <ATen/MemoryOverlap.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

void fill_context_halo_(ContextHaloKernel kernel, const at::Tensor& padded,
                        const c10::optional<at::Tensor>& trailing,
                        const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                        int64_t pad_cols, const c10::optional<at::Tensor>& relu_input,
                        const c10::optional<at::Tensor>& relu_bias) {
  TORCH_CHECK_VALUE(padded.dim() == 4,
                    "padded must be [B, C, H + 2 * pad_rows, W + 2 * pad_cols], got ",
                    padded.sizes());
  check_floating(padded, "padded");
  TORCH_CHECK_VALUE(pad_rows >= 0 && pad_cols >= 0,
                    "pad_rows and pad_cols must be non-negative, got ", pad_rows, " and ",
                    pad_cols);
  const int64_t h = padded.size(2) - 2 * pad_rows, w = padded.size(3) - 2 * pad_cols;
  TORCH_CHECK_VALUE(padded.size(2) >= 2 * pad_rows && padded.size(3) >= 2 * pad_cols, "padded ",
                    padded.sizes(), " is smaller than its padding (", pad_rows, " rows, ",
                    pad_cols, " columns on each side)");
  const char* names[2] = {"trailing", "leading"};
  const c10::optional<at::Tensor>* sources[2] = {&trailing, &leading};
  for (int k = 0; k < 2; ++k) {
    if (!sources[k]->has_value()) continue;
    const at::Tensor& t = sources[k]->value();
    TORCH_CHECK_VALUE(t.dim() == 4 && t.size(0) == padded.size(0) &&
                          t.size(1) == padded.size(1) && t.size(2) == pad_rows && t.size(3) == w &&
                          t.scalar_type() == padded.scalar_type(),
                      names[k], " must be [B, C, pad_rows, W] = [", padded.size(0), ", ",
                      padded.size(1), ", ", pad_rows, ", ", w, "] in ", padded.scalar_type(),
                      ", got ", t.sizes(), " ", t.scalar_type());
    check_same_device(padded, "padded", t, names[k]);
  }
  const bool interior = relu_input.has_value() && relu_input->defined();
  if (interior) {
    const at::Tensor& x = relu_input.value();
    TORCH_CHECK_VALUE(x.dim() == 4 && x.size(0) == padded.size(0) && x.size(1) == padded.size(1) &&
                          x.size(2) == h && x.size(3) == w &&
                          x.scalar_type() == padded.scalar_type(),
                      "relu_input must be the interior's [B, C, H, W] = [", padded.size(0), ", ",
                      padded.size(1), ", ", h, ", ", w, "] in ", padded.scalar_type(), ", got ",
                      x.sizes(), " ", x.scalar_type());
    check_same_device(padded, "padded", x, "relu_input");
    // the interior is written: relu_input is it (in place) or apart from it, and the edges'
    // sources lie outside padded (without relu_input they may be rows of the interior)
    at::assert_no_partial_overlap(
        padded.slice(2, pad_rows, pad_rows + h).slice(3, pad_cols, pad_cols + w), x);
    for (int k = 0; k < 2; ++k) {
      if (sources[k]->has_value()) at::assert_no_overlap(padded, sources[k]->value());
    }
  }
  c10::optional<at::Tensor> bias;
  if (relu_bias.has_value() && relu_bias->defined()) {
    TORCH_CHECK_VALUE(interior, "relu_bias is added to relu_input: give both or neither");
    const at::Tensor& b = relu_bias.value();
    TORCH_CHECK_VALUE(b.dim() == 1 && b.size(0) == padded.size(1) &&
                          b.scalar_type() == padded.scalar_type(),
                      "relu_bias must be [C] = [", padded.size(1), "] in ", padded.scalar_type(),
                      ", got ", b.sizes(), " ", b.scalar_type());
    check_same_device(padded, "padded", b, "relu_bias");
    at::assert_no_overlap(padded, b);
    bias = b.contiguous();
  }
  at::assert_no_internal_overlap(padded);
  const c10::DeviceGuard guard(padded.device());
  const bool halo = pad_rows > 0 || (pad_cols > 0 && h > 0);
  if (padded.size(0) > 0 && padded.size(1) > 0 && (halo || (interior && h > 0 && w > 0))) {
    kernel(padded, trailing, leading, pad_rows, pad_cols, relu_input, bias);
  }
}

}  // namespace polarstream
