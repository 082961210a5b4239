// Host function of polarstream::sector_context_rows: checks the maps (one grid extent, shapes
// that differ per layer), the sector and the ego motion, and allocates one output per layer.
// The CPU reads the sector and checks its range; on a GPU it stays on the device.
#include "sector_context_rows.h"

#include <ATen/ops/empty.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <string>

#include "checks.h"

namespace polarstream {

std::vector<at::Tensor> sector_context_rows(SectorContextRowsKernel kernel,
                                            at::TensorList prev_maps, const at::Tensor& sector,
                                            const at::Tensor& ego, c10::ArrayRef<double> low,
                                            c10::ArrayRef<double> high, double azimuth_offset,
                                            int64_t num_sectors, bool seam) {
  TORCH_CHECK_VALUE(!prev_maps.empty(), "prev_maps must hold at least one map");
  TORCH_CHECK_VALUE(num_sectors >= 1, "num_sectors must be positive, got ", num_sectors);
  const at::Tensor& first = prev_maps[0];
  check_sector_index(sector, first);
  for (size_t l = 0; l < prev_maps.size(); ++l) {
    const at::Tensor& map = prev_maps[l];
    const std::string name = "prev_maps[" + std::to_string(l) + "]";
    check_warped_rows_args(map, name.c_str(), sector.reshape({1}), ego, low, high);
    check_warped_rows_grid(low, high, azimuth_offset, map.size(2), map.size(3));
    TORCH_CHECK_VALUE(map.scalar_type() == first.scalar_type(), name, " is ", map.scalar_type(),
                      ", prev_maps[0] ", first.scalar_type(), ": every map has one dtype");
    TORCH_CHECK_VALUE(map.size(0) == first.size(0), name, " has ", map.size(0),
                      " batches, prev_maps[0] ", first.size(0));
    TORCH_CHECK_VALUE(map.size(2) >= num_sectors && map.size(2) % num_sectors == 0, name,
                      " must have a whole number of rows per sector: H = ", map.size(2),
                      " rows for ", num_sectors, " sectors");
  }
  if (sector.device().is_cpu()) {
    const int64_t s = sector.item<int64_t>();
    TORCH_CHECK_VALUE(0 <= s && s < num_sectors, "sector must lie in [0, ", num_sectors,
                      "), got ", s);
  }
  const c10::DeviceGuard guard(first.device());
  const int64_t rows = seam ? 2 : 1;
  std::vector<at::Tensor> outs;
  outs.reserve(prev_maps.size());
  bool any = false;
  for (const at::Tensor& map : prev_maps) {
    outs.push_back(at::empty({map.size(0), map.size(1), rows, map.size(3)},
                             map.options().memory_format(map.suggest_memory_format())));
    any = any || outs.back().numel() > 0;
  }
  if (any) {
    kernel(prev_maps, sector, ego.to(at::kDouble).contiguous(), low, high, azimuth_offset,
           num_sectors, outs);
  }
  return outs;
}

}  // namespace polarstream
