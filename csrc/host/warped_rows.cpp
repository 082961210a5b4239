// Host function of polarstream::warped_rows: checks, the row ids and ego motion in the kernels'
// types, and the output in prev_map's memory format.
#include "warped_rows.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

at::Tensor warped_rows(WarpedRowsKernel kernel, const at::Tensor& prev_map,
                       const at::Tensor& rows_in, const at::Tensor& ego_in,
                       c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                       double azimuth_offset) {
  check_warped_rows_args(prev_map, "prev_map", rows_in, ego_in, low, high);
  check_warped_rows_grid(low, high, azimuth_offset, prev_map.size(2), prev_map.size(3));
  const c10::DeviceGuard guard(prev_map.device());
  const at::Tensor rows = rows_in.to(at::kLong).contiguous();
  at::Tensor out = at::empty({prev_map.size(0), prev_map.size(1), rows.size(0), prev_map.size(3)},
                             prev_map.options().memory_format(prev_map.suggest_memory_format()));
  if (out.numel() == 0) return out;
  TORCH_CHECK(prev_map.size(2) > 0, "prev_map must have at least one row to sample from");
  // The op-math type: float64 for float64 maps, float32 otherwise.
  const auto acc_type = prev_map.scalar_type() == at::kDouble ? at::kDouble : at::kFloat;
  kernel(prev_map, rows, ego_in.to(acc_type).contiguous(), low, high, azimuth_offset, out);
  return out;
}

}  // namespace polarstream
