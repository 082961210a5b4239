// Host function of polarstream::sector_points: checks and the outputs.
#include "sector_points.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include "checks.h"

namespace polarstream {

std::tuple<at::Tensor, at::Tensor> sector_points(SectorPointsKernel kernel,
                                                 const at::Tensor& points_in,
                                                 const at::Tensor& count,
                                                 const at::Tensor& sector,
                                                 const at::Tensor& rotations) {
  check_dim(points_in, 2, "points");
  TORCH_CHECK_VALUE(points_in.scalar_type() == at::kFloat || points_in.scalar_type() == at::kDouble,
                    "points must be float32 or float64 (point coordinates stay at full "
                    "precision), got ", points_in.scalar_type());
  TORCH_CHECK_VALUE(points_in.size(1) >= 2, "points must have at least 2 columns (x, y), got ",
                    points_in.sizes());
  TORCH_CHECK_VALUE(count.scalar_type() == at::kLong && count.numel() == 1,
                    "count must be one int64 value, got ", count.scalar_type(), " of shape ",
                    count.sizes());
  check_same_device(points_in, "points", count, "count");
  TORCH_CHECK_VALUE(sector.scalar_type() == at::kLong && sector.numel() == 1,
                    "sector must be one int64 value, got ", sector.scalar_type(), " of shape ",
                    sector.sizes());
  check_same_device(points_in, "points", sector, "sector");
  check_dim(rotations, 2, "rotations");
  check_dtype(rotations, at::kDouble, "rotations");
  TORCH_CHECK_VALUE(rotations.size(0) >= 1 && rotations.size(1) >= 2,
                    "rotations must be [S >= 1, >= 2] (cos, sin of each sector), got ",
                    rotations.sizes());
  check_same_device(points_in, "points", rotations, "rotations");
  const c10::DeviceGuard guard(points_in.device());
  const at::Tensor points = points_in.contiguous();
  at::Tensor canonical = at::empty_like(points, at::MemoryFormat::Contiguous);
  at::Tensor xy = at::empty({points.size(0), 2}, points.options());
  if (points.size(0) > 0) {
    kernel(points, count.reshape({1}).contiguous(), sector.reshape({1}).contiguous(),
           rotations.contiguous(), canonical, xy);
  }
  return {canonical, xy};
}

}  // namespace polarstream
