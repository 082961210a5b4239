// Autograd kernels of the sector step's context-state ops (sector_context_rows,
// store_sector_rows_): both are for inference and refuse tensors that require grad rather than
// cut a graph silently; the store bumps the versions of the tensors it writes.
#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <torch/autograd.h>
#include <torch/library.h>

#include <vector>

#include "dispatch.h"

namespace polarstream {
namespace {

bool any_needs_grad(at::TensorList tensors) {
  for (const at::Tensor& t : tensors) {
    if (t.requires_grad()) return true;
  }
  return false;
}

std::vector<at::Tensor> sector_context_rows_autograd(at::TensorList prev_maps,
                                                     const at::Tensor& sector,
                                                     const at::Tensor& ego,
                                                     c10::ArrayRef<double> low,
                                                     c10::ArrayRef<double> high,
                                                     double azimuth_offset, int64_t num_sectors,
                                                     bool seam) {
  TORCH_CHECK(!(at::GradMode::is_enabled() && (any_needs_grad(prev_maps) || ego.requires_grad())),
              "sector_context_rows has no gradient (it is for inference); under autograd use "
              "warped_rows");
  static const auto op =
      op_handle<std::vector<at::Tensor>(at::TensorList, const at::Tensor&, const at::Tensor&,
                                        c10::ArrayRef<double>, c10::ArrayRef<double>, double,
                                        int64_t, bool)>("polarstream::sector_context_rows");
  return call_below_autograd(op, prev_maps, sector, ego, low, high, azimuth_offset, num_sectors,
                             seam);
}

void store_sector_rows_autograd(at::TensorList trailing, at::TensorList maps,
                                at::TensorList inputs, const at::Tensor& sector) {
  TORCH_CHECK(!(at::GradMode::is_enabled() &&
                (any_needs_grad(trailing) || any_needs_grad(maps) || any_needs_grad(inputs))),
              "store_sector_rows_ has no gradient (it is for inference)");
  static const auto op =
      op_handle<void(at::TensorList, at::TensorList, at::TensorList, const at::Tensor&)>(
          "polarstream::store_sector_rows_");
  call_below_autograd(op, trailing, maps, inputs, sector);
  for (at::TensorList written : {trailing, maps}) {
    for (const at::Tensor& t : written) t.unsafeGetTensorImpl()->bump_version();
  }
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, Autograd, m) {
  m.impl("sector_context_rows", sector_context_rows_autograd);
  m.impl("store_sector_rows_", store_sector_rows_autograd);
}

}  // namespace polarstream
