// Autograd of polarstream::warped_rows, in C++ so that an eager call (one per conv and sector
// with bidirectional context) never enters Python. The gradient of prev_map is
// polarstream::warped_rows_backward of the output's gradient.
#include <torch/autograd.h>
#include <torch/library.h>

#include <vector>

#include "dispatch.h"

namespace polarstream {
namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

at::Tensor warped_rows_below_autograd(const at::Tensor& prev_map, const at::Tensor& rows,
                                      const at::Tensor& ego, c10::ArrayRef<double> low,
                                      c10::ArrayRef<double> high, double azimuth_offset) {
  static const auto op =
      op_handle<decltype(warped_rows_below_autograd)>("polarstream::warped_rows");
  return call_below_autograd(op, prev_map, rows, ego, low, high, azimuth_offset);
}

at::Tensor call_warped_rows_backward(const at::Tensor& grad, const at::Tensor& rows,
                                     const at::Tensor& ego, c10::ArrayRef<double> low,
                                     c10::ArrayRef<double> high, double azimuth_offset,
                                     c10::SymInt height) {
  static const auto op =
      op_handle<decltype(call_warped_rows_backward)>("polarstream::warped_rows_backward");
  return op.call(grad, rows, ego, low, high, azimuth_offset, std::move(height));
}

class WarpedRowsFunction : public torch::autograd::Function<WarpedRowsFunction> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& prev_map,
                            const at::Tensor& rows, const at::Tensor& ego,
                            c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                            double azimuth_offset) {
    // The op checks the arguments first, so that bad input gets its message.
    at::Tensor out = warped_rows_below_autograd(prev_map, rows, ego, low, high, azimuth_offset);
    ctx->save_for_backward({rows, ego});
    ctx->saved_data["low"] = std::vector<double>(low.begin(), low.end());
    ctx->saved_data["high"] = std::vector<double>(high.begin(), high.end());
    ctx->saved_data["azimuth_offset"] = azimuth_offset;
    ctx->saved_data["height"] = prev_map.sym_size(2);
    return out;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const variable_list saved = ctx->get_saved_variables();
    at::Tensor grad_map;
    if (grads[0].defined()) {
      const std::vector<double> low = ctx->saved_data["low"].toDoubleVector();
      const std::vector<double> high = ctx->saved_data["high"].toDoubleVector();
      grad_map = call_warped_rows_backward(grads[0], saved[0], saved[1], low, high,
                                      ctx->saved_data["azimuth_offset"].toDouble(),
                                      ctx->saved_data["height"].toSymInt());
    }
    return {grad_map, at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

at::Tensor warped_rows_autograd(const at::Tensor& prev_map, const at::Tensor& rows,
                                const at::Tensor& ego, c10::ArrayRef<double> low,
                                c10::ArrayRef<double> high, double azimuth_offset) {
  return WarpedRowsFunction::apply(prev_map, rows, ego, low, high, azimuth_offset);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, Autograd, m) {
  m.impl("warped_rows", warped_rows_autograd);
}

}  // namespace polarstream
