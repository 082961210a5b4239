// Autograd of polarstream::scatter_to_canvas, in C++ so that an eager call never enters Python.
// The gradient of a pillar row is the canvas gradient at its cell (zero for a skipped row).
#include <ATen/TensorIndexing.h>
#include <torch/autograd.h>
#include <torch/library.h>

#include "dispatch.h"

namespace polarstream {
namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

at::Tensor scatter_below_autograd(const at::Tensor& feats, const at::Tensor& coords,
                                  c10::SymInt batch_size, c10::SymInt height, c10::SymInt width,
                                  bool channels_last, bool check) {
  static const auto op =
      op_handle<decltype(scatter_below_autograd)>("polarstream::scatter_to_canvas");
  return call_below_autograd(op, feats, coords, std::move(batch_size), std::move(height),
                             std::move(width), channels_last, check);
}

class ScatterToCanvasFunction : public torch::autograd::Function<ScatterToCanvasFunction> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& feats,
                            const at::Tensor& coords, c10::SymInt batch_size, c10::SymInt height,
                            c10::SymInt width, bool channels_last, bool check) {
    at::Tensor canvas = scatter_below_autograd(feats, coords, std::move(batch_size),
                                               std::move(height), std::move(width), channels_last,
                                               check);
    ctx->save_for_backward({coords});
    return canvas;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const at::Tensor& grad = grads[0];
    variable_list out(7);
    if (!grad.defined()) return out;
    const at::Tensor coords = ctx->get_saved_variables()[0].to(at::kLong);
    if (grad.sym_numel() == 0) {
      out[0] = at::zeros_symint({coords.sym_size(0), grad.sym_size(1)}, grad.options());
      return out;
    }
    // Per axis (batch, row, col): whether the coordinate is inside, and it clamped inside.
    at::Tensor inside, cell[3];
    const int dims[3] = {0, 2, 3};
    for (int k = 0; k < 3; ++k) {
      const c10::SymInt size = grad.sym_size(dims[k]);
      const at::Tensor c = coords.select(1, k);
      const at::Tensor ok = c.ge(0).logical_and(c.lt(c10::Scalar(size)));
      inside = k == 0 ? ok : inside.logical_and(ok);
      cell[k] = c.clamp(c10::Scalar(0), c10::Scalar(size - 1));
    }
    using at::indexing::Slice;
    const at::Tensor picked = grad.index({cell[0], Slice(), cell[1], cell[2]});  // [M, C]
    out[0] = picked.masked_fill(inside.logical_not().unsqueeze(1), 0);
    return out;
  }
};

at::Tensor scatter_to_canvas_autograd(const at::Tensor& feats, const at::Tensor& coords,
                                      c10::SymInt batch_size, c10::SymInt height,
                                      c10::SymInt width, bool channels_last, bool check) {
  return ScatterToCanvasFunction::apply(feats, coords, std::move(batch_size), std::move(height),
                                        std::move(width), channels_last, check);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, Autograd, m) {
  m.impl("scatter_to_canvas", scatter_to_canvas_autograd);
}

}  // namespace polarstream
