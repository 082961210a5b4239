// Autograd of polarstream::segment_max and polarstream::segment_sum, in C++ so that an eager call
// never enters Python (and the refusals of segment_max_to_canvas and segment_max_concat, which
// have no gradient). max: each output's gradient goes to its argmax point; sum: each pillar's
// gradient goes to every point of its segment. Both backward formulas are ATen ops (static
// shapes, no synchronisation), so they are differentiable again.
#include <torch/autograd.h>
#include <torch/library.h>

#include <tuple>
#include <utility>

#include "dispatch.h"

namespace polarstream {
namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

std::tuple<at::Tensor, at::Tensor> segment_max_below_autograd(const at::Tensor& feats,
                                                              const at::Tensor& order,
                                                              const at::Tensor& offsets,
                                                              bool check) {
  static const auto op =
      op_handle<decltype(segment_max_below_autograd)>("polarstream::segment_max");
  return call_below_autograd(op, feats, order, offsets, check);
}

at::Tensor segment_max_values_below_autograd(const at::Tensor& feats, const at::Tensor& order,
                                             const at::Tensor& offsets, bool check) {
  static const auto op = op_handle<decltype(segment_max_values_below_autograd)>(
      "polarstream::segment_max_values");
  return call_below_autograd(op, feats, order, offsets, check);
}

at::Tensor segment_max_to_canvas_below_autograd(const at::Tensor& feats,
                                                const c10::optional<at::Tensor>& order,
                                                const at::Tensor& offsets,
                                                const at::Tensor& coords, c10::SymInt batch_size,
                                                c10::SymInt height, c10::SymInt width,
                                                bool channels_last, bool check) {
  static const auto op = op_handle<decltype(segment_max_to_canvas_below_autograd)>(
      "polarstream::segment_max_to_canvas");
  return call_below_autograd(op, feats, order, offsets, coords, std::move(batch_size),
                             std::move(height), std::move(width), channels_last, check);
}

at::Tensor segment_max_concat_below_autograd(const at::Tensor& feats, const at::Tensor& offsets,
                                             bool check) {
  static const auto op = op_handle<decltype(segment_max_concat_below_autograd)>(
      "polarstream::segment_max_concat");
  return call_below_autograd(op, feats, offsets, check);
}

at::Tensor segment_sum_below_autograd(const at::Tensor& feats, const at::Tensor& order,
                                      const at::Tensor& offsets, bool check) {
  static const auto op =
      op_handle<decltype(segment_sum_below_autograd)>("polarstream::segment_sum");
  return call_below_autograd(op, feats, order, offsets, check);
}

class SegmentMaxFunction : public torch::autograd::Function<SegmentMaxFunction> {
 public:
  static variable_list forward(AutogradContext* ctx, const at::Tensor& feats,
                               const at::Tensor& order, const at::Tensor& offsets, bool check) {
    auto [out, argmax] = segment_max_below_autograd(feats, order, offsets, check);
    ctx->mark_non_differentiable({argmax});
    ctx->save_for_backward({argmax});
    ctx->saved_data["num_points"] = feats.sym_size(0);
    return {out, argmax};
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    variable_list out(4);
    const at::Tensor& grad_out = grads[0];
    if (!grad_out.defined()) return out;
    const at::Tensor argmax = ctx->get_saved_variables()[0];
    const at::Tensor hit = argmax.ge(0);
    at::Tensor grad = at::zeros_symint(
        {ctx->saved_data["num_points"].toSymInt(), grad_out.sym_size(1)}, grad_out.options());
    out[0] = grad.scatter_add(0, argmax.clamp_min(0),
                              grad_out.masked_fill(hit.logical_not(), 0));
    return out;
  }
};

class SegmentSumFunction : public torch::autograd::Function<SegmentSumFunction> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& feats,
                            const at::Tensor& order, const at::Tensor& offsets, bool check) {
    at::Tensor out = segment_sum_below_autograd(feats, order, offsets, check);
    ctx->save_for_backward({order, offsets});
    ctx->saved_data["num_points"] = feats.sym_size(0);
    return out;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    variable_list out(4);
    const at::Tensor& grad_out = grads[0];
    if (!grad_out.defined()) return out;
    const variable_list saved = ctx->get_saved_variables();
    const at::Tensor& order = saved[0];
    const at::Tensor& offsets = saved[1];
    const c10::SymInt n = ctx->saved_data["num_points"].toSymInt();
    const c10::SymInt channels = grad_out.sym_size(1);
    at::Tensor grad = at::zeros_symint({n, channels}, grad_out.options());
    if (n == 0 || order.sym_size(0) == 0) {
      out[0] = grad;
      return out;
    }
    // Per position of order: its segment (M after the last one) and whether it is a point of
    // a segment; the positions after the segments carry no gradient.
    const at::Tensor positions = at::arange(c10::Scalar(order.sym_size(0)), order.options());
    const at::Tensor pillar = at::searchsorted(offsets.slice(0, 1), positions, false, true);
    const c10::SymInt m = offsets.sym_size(0) - 1;
    const at::Tensor inside = positions.ge(offsets[0])
                                  .logical_and(pillar.lt(c10::Scalar(m)))
                                  .logical_and(order.ge(0))
                                  .logical_and(order.lt(c10::Scalar(n)));
    const at::Tensor padded = at::cat({grad_out, at::zeros_symint({1, channels}, grad_out.options())});
    const at::Tensor per_position =
        padded.index_select(0, pillar).masked_fill(inside.logical_not().unsqueeze(1), 0);
    out[0] = grad.index_add(0, order.clamp(c10::Scalar(0), c10::Scalar(n - 1)), per_position);
    return out;
  }
};

std::tuple<at::Tensor, at::Tensor> segment_max_autograd(const at::Tensor& feats,
                                                        const at::Tensor& order,
                                                        const at::Tensor& offsets, bool check) {
  const variable_list out = SegmentMaxFunction::apply(feats, order, offsets, check);
  return {out[0], out[1]};
}

// The backward needs the argmax: segment_max_values computes it (through segment_max) only when
// a gradient can flow, and otherwise runs the kernels that never write it.
at::Tensor segment_max_values_autograd(const at::Tensor& feats, const at::Tensor& order,
                                       const at::Tensor& offsets, bool check) {
  if (!(at::GradMode::is_enabled() && feats.requires_grad())) {
    return segment_max_values_below_autograd(feats, order, offsets, check);
  }
  return SegmentMaxFunction::apply(feats, order, offsets, check)[0];
}

// segment_max_to_canvas is for inference: it has no gradient, and says so rather than return a
// canvas that silently cuts the graph.
at::Tensor segment_max_to_canvas_autograd(const at::Tensor& feats,
                                          const c10::optional<at::Tensor>& order,
                                          const at::Tensor& offsets, const at::Tensor& coords,
                                          c10::SymInt batch_size, c10::SymInt height,
                                          c10::SymInt width, bool channels_last, bool check) {
  TORCH_CHECK(!(at::GradMode::is_enabled() && feats.requires_grad()),
              "segment_max_to_canvas has no gradient (it is for inference); under autograd use "
              "segment_max, then scatter_to_canvas");
  return segment_max_to_canvas_below_autograd(feats, order, offsets, coords,
                                              std::move(batch_size), std::move(height),
                                              std::move(width), channels_last, check);
}

// segment_max_concat too: inference only, refused under autograd.
at::Tensor segment_max_concat_autograd(const at::Tensor& feats, const at::Tensor& offsets,
                                       bool check) {
  TORCH_CHECK(!(at::GradMode::is_enabled() && feats.requires_grad()),
              "segment_max_concat has no gradient (it is for inference); under autograd use "
              "segment_max, then index_select and cat");
  return segment_max_concat_below_autograd(feats, offsets, check);
}

at::Tensor segment_sum_autograd(const at::Tensor& feats, const at::Tensor& order,
                                const at::Tensor& offsets, bool check) {
  return SegmentSumFunction::apply(feats, order, offsets, check);
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, Autograd, m) {
  m.impl("segment_max", segment_max_autograd);
  m.impl("segment_max_values", segment_max_values_autograd);
  m.impl("segment_max_to_canvas", segment_max_to_canvas_autograd);
  m.impl("segment_max_concat", segment_max_concat_autograd);
  m.impl("segment_sum", segment_sum_autograd);
}

}  // namespace polarstream
