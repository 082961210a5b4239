// Host function of polarstream::context_pad: checks x [B, C, H, W] and the optional trailing /
// leading rows [B, C, pad_rows, W], and allocates the padded output.
#include "context_pad.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <limits>

#include "checks.h"

namespace polarstream {
namespace {

void check_context_pad_args(const at::Tensor& x, const c10::optional<at::Tensor>& trailing,
                            const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                            int64_t pad_cols) {
  check_dim(x, 4, "x");
  check_floating(x, "x");
  TORCH_CHECK(pad_rows >= 0, "pad_rows must be non-negative, got ", pad_rows);
  TORCH_CHECK(pad_cols >= 0, "pad_cols must be non-negative, got ", pad_cols);
  // The padded sizes H + 2 pad_rows and W + 2 pad_cols must be int64.
  constexpr int64_t kMax = std::numeric_limits<int64_t>::max();
  TORCH_CHECK(pad_rows <= (kMax - x.size(2)) / 2, "pad_rows too large: H + 2 * pad_rows = ",
              x.size(2), " + 2 * ", pad_rows, " overflows int64");
  TORCH_CHECK(pad_cols <= (kMax - x.size(3)) / 2, "pad_cols too large: W + 2 * pad_cols = ",
              x.size(3), " + 2 * ", pad_cols, " overflows int64");
  const char* names[2] = {"trailing", "leading"};
  const c10::optional<at::Tensor>* sources[2] = {&trailing, &leading};
  for (int k = 0; k < 2; ++k) {
    if (!sources[k]->has_value()) continue;
    const at::Tensor& t = sources[k]->value();
    check_dim(t, 4, names[k]);
    check_dtype(t, x.scalar_type(), names[k]);
    check_same_device(x, "x", t, names[k]);
    TORCH_CHECK(t.size(0) == x.size(0) && t.size(1) == x.size(1) && t.size(2) == pad_rows &&
                    t.size(3) == x.size(3),
                names[k], " must be [B, C, pad_rows, W] = [", x.size(0), ", ", x.size(1), ", ",
                pad_rows, ", ", x.size(3), "], got ", t.sizes());
  }
}

}  // namespace

at::Tensor context_pad(ContextPadKernel kernel, const at::Tensor& x,
                       const c10::optional<at::Tensor>& trailing,
                       const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                       int64_t pad_cols) {
  check_context_pad_args(x, trailing, leading, pad_rows, pad_cols);
  const c10::DeviceGuard guard(x.device());
  at::Tensor out = at::empty(
      {x.size(0), x.size(1), x.size(2) + 2 * pad_rows, x.size(3) + 2 * pad_cols},
      x.options().memory_format(x.suggest_memory_format()));
  if (out.numel() > 0) kernel(x, trailing, leading, pad_rows, pad_cols, out);
  return out;
}

}  // namespace polarstream
