// Host function of polarstream::warped_rows_backward: checks, the float accumulator map and its
// conversion to grad's dtype and memory format.
#include "warped_rows_backward.h"

#include <ATen/ops/zeros.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

at::Tensor warped_rows_backward(WarpedRowsBackwardKernel kernel, const at::Tensor& grad,
                                const at::Tensor& rows_in, const at::Tensor& ego_in,
                                c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                                double azimuth_offset, int64_t height) {
  check_warped_rows_args(grad, "grad", rows_in, ego_in, low, high);
  TORCH_CHECK(grad.size(2) == rows_in.size(0), "grad must have one row per entry of rows, got ",
              grad.size(2), " and ", rows_in.size(0));
  TORCH_CHECK(height > 0, "height must be positive, got ", height);
  check_warped_rows_grid(low, high, azimuth_offset, height, grad.size(3));
  const c10::DeviceGuard guard(grad.device());
  const at::Tensor rows = rows_in.to(at::kLong).contiguous();
  const auto acc_type = grad.scalar_type() == at::kDouble ? at::kDouble : at::kFloat;
  at::Tensor acc_map =
      at::zeros({grad.size(0), grad.size(1), height, grad.size(3)}, grad.options().dtype(acc_type));
  if (grad.numel() > 0) {
    kernel(grad, rows, ego_in.to(acc_type).contiguous(), low, high, azimuth_offset, acc_map);
  }
  return acc_map.to(grad.scalar_type()).contiguous(grad.suggest_memory_format());
}

}  // namespace polarstream
