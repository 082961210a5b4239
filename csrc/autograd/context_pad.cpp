// Autograd of polarstream::context_pad, in C++ so that an eager call (a backbone makes one per
// conv and sector) never enters Python. The gradient of x and of each source is a slice of the
// output's gradient. fill_context_halo_ (inference only) refuses tensors that require grad.
#include <torch/autograd.h>
#include <torch/library.h>

#include <optional>

#include "dispatch.h"

namespace polarstream {
namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

at::Tensor context_pad_below_autograd(const at::Tensor& x, const std::optional<at::Tensor>& trailing,
                                      const std::optional<at::Tensor>& leading, int64_t pad_rows,
                                      int64_t pad_cols) {
  static const auto op =
      op_handle<decltype(context_pad_below_autograd)>("polarstream::context_pad");
  return call_below_autograd(op, x, trailing, leading, pad_rows, pad_cols);
}

bool defined(const std::optional<at::Tensor>& t) { return t.has_value() && t->defined(); }

class ContextPadFunction : public torch::autograd::Function<ContextPadFunction> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x,
                            const std::optional<at::Tensor>& trailing,
                            const std::optional<at::Tensor>& leading, int64_t pad_rows,
                            int64_t pad_cols) {
    // The op checks the arguments first, so that bad input gets its message.
    at::Tensor out = context_pad_below_autograd(x, trailing, leading, pad_rows, pad_cols);
    ctx->saved_data["height"] = x.size(2);
    ctx->saved_data["width"] = x.size(3);
    ctx->saved_data["pad_rows"] = pad_rows;
    ctx->saved_data["pad_cols"] = pad_cols;
    ctx->saved_data["has_trailing"] = defined(trailing);
    ctx->saved_data["has_leading"] = defined(leading);
    return out;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const at::Tensor& grad = grads[0];
    if (!grad.defined()) return {at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor()};
    const int64_t h = ctx->saved_data["height"].toInt(), w = ctx->saved_data["width"].toInt();
    const int64_t p = ctx->saved_data["pad_rows"].toInt(), q = ctx->saved_data["pad_cols"].toInt();
    const at::Tensor inner = grad.slice(3, q, q + w);
    return {inner.slice(2, p, p + h),
            ctx->saved_data["has_trailing"].toBool() ? inner.slice(2, 0, p) : at::Tensor(),
            ctx->saved_data["has_leading"].toBool() ? inner.slice(2, p + h, p + h + p) : at::Tensor(),
            at::Tensor(), at::Tensor()};
  }
};

at::Tensor context_pad_autograd(const at::Tensor& x, const std::optional<at::Tensor>& trailing,
                                const std::optional<at::Tensor>& leading, int64_t pad_rows,
                                int64_t pad_cols) {
  return ContextPadFunction::apply(x, trailing, leading, pad_rows, pad_cols);
}

bool needs_grad(const at::Tensor& t) { return t.requires_grad(); }
bool needs_grad(const std::optional<at::Tensor>& t) { return defined(t) && t->requires_grad(); }

// fill_context_halo_ writes into its buffer with no gradient; it says so rather than cut a graph.
void fill_context_halo_autograd(const at::Tensor& padded, const std::optional<at::Tensor>& trailing,
                                const std::optional<at::Tensor>& leading, int64_t pad_rows,
                                int64_t pad_cols, const std::optional<at::Tensor>& relu_input,
                                const std::optional<at::Tensor>& relu_bias) {
  TORCH_CHECK(!(at::GradMode::is_enabled() &&
                (needs_grad(padded) || needs_grad(trailing) || needs_grad(leading) ||
                 needs_grad(relu_input) || needs_grad(relu_bias))),
              "fill_context_halo_ has no gradient (it is for inference); under autograd use "
              "context_pad");
  static const auto op =
      op_handle<void(const at::Tensor&, const std::optional<at::Tensor>&,
                     const std::optional<at::Tensor>&, int64_t, int64_t,
                     const std::optional<at::Tensor>&,
                     const std::optional<at::Tensor>&)>("polarstream::fill_context_halo_");
  call_below_autograd(op, padded, trailing, leading, pad_rows, pad_cols, relu_input, relu_bias);
  padded.unsafeGetTensorImpl()->bump_version();  // tensors saved before see the write
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, Autograd, m) {
  m.impl("context_pad", context_pad_autograd);
  m.impl("fill_context_halo_", fill_context_halo_autograd);
}

}  // namespace polarstream
