// Host functions of polarstream::segment_max, segment_max_values and segment_max_to_canvas:
// checks (segment values and coords too, unless check is false) and the outputs.
#include "segment_max.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>

#include "canvas_args.h"
#include "checks.h"

namespace polarstream {

namespace {

// out [M, C] of the pillar maxima (and argmax [M, C] when with_argmax).
std::tuple<at::Tensor, at::Tensor> pillar_rows_max(SegmentMaxKernel kernel,
                                                   const at::Tensor& feats_in,
                                                   const at::Tensor& order,
                                                   const at::Tensor& offsets, bool check,
                                                   bool with_argmax) {
  check_segment_reduce_args(feats_in, order, offsets);
  const c10::DeviceGuard guard(feats_in.device());
  if (check) check_segment_values(order, offsets, feats_in.size(0));
  const at::Tensor feats = feats_in.contiguous();
  const int64_t m = offsets.size(0) - 1, c = feats.size(1);
  at::Tensor out = at::empty({m, c}, feats.options());
  at::Tensor argmax =
      with_argmax ? at::empty({m, c}, feats.options().dtype(at::kLong)) : at::Tensor();
  const PillarDestination rows{nullptr, c, 0, 0, 0, 0, 0, 0, 0};
  kernel(feats, order.contiguous(), offsets.contiguous(), out, rows, argmax);
  return {out, argmax};
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> segment_max(SegmentMaxKernel kernel, const at::Tensor& feats,
                                               const at::Tensor& order, const at::Tensor& offsets,
                                               bool check) {
  return pillar_rows_max(kernel, feats, order, offsets, check, true);
}

at::Tensor segment_max_values(SegmentMaxKernel kernel, const at::Tensor& feats,
                              const at::Tensor& order, const at::Tensor& offsets, bool check) {
  return std::get<0>(pillar_rows_max(kernel, feats, order, offsets, check, false));
}

at::Tensor segment_max_to_canvas(SegmentMaxKernel kernel, const at::Tensor& feats_in,
                                 const c10::optional<at::Tensor>& order, const at::Tensor& offsets,
                                 const at::Tensor& coords, int64_t batch_size, int64_t height,
                                 int64_t width, bool channels_last, bool check) {
  const bool grouped = !order.has_value();
  if (grouped) {
    check_row_segment_args(feats_in, offsets);
  } else {
    check_segment_reduce_args(feats_in, *order, offsets);
  }
  check_canvas_coords(coords, offsets.size(0) - 1, "offsets", feats_in, "feats", batch_size,
                      height, width);
  const c10::DeviceGuard guard(feats_in.device());
  if (check) {
    if (grouped) {
      check_row_segment_values(offsets, feats_in.size(0));
    } else {
      check_segment_values(*order, offsets, feats_in.size(0));
    }
    check_coords_inside(coords, batch_size, height, width);
  }
  const at::Tensor feats = feats_in.contiguous();
  at::Tensor canvas = zero_canvas(feats, batch_size, feats.size(1), height, width, channels_last);
  const at::Tensor cells = kernel_coords(coords, check);
  const PillarDestination dest{cells.data_ptr<int32_t>(), feats.size(1), batch_size, height,
                               width, canvas.stride(0), canvas.stride(1), canvas.stride(2),
                               canvas.stride(3)};
  kernel(feats, grouped ? at::Tensor() : order->contiguous(), offsets.contiguous(), canvas, dest,
         at::Tensor());
  return canvas;
}

}  // namespace polarstream
