// Host function of polarstream::store_sector_rows_: checks every layer's input, trailing row and
// (optional) full-sweep map. Shape errors are ValueErrors in Python.
#include "store_sector_rows.h"

#include <ATen/MemoryOverlap.h>
#include <c10/core/DeviceGuard.h>
#include <c10/util/Exception.h>

#include <string>

#include "checks.h"

namespace polarstream {

void store_sector_rows_(StoreSectorRowsKernel kernel, at::TensorList trailing,
                        at::TensorList maps, at::TensorList inputs, const at::Tensor& sector) {
  TORCH_CHECK_VALUE(!inputs.empty(), "inputs must hold at least one tensor");
  TORCH_CHECK_VALUE(trailing.size() == inputs.size(), "trailing must hold one tensor per input (",
                    inputs.size(), "), got ", trailing.size());
  TORCH_CHECK_VALUE(maps.empty() || maps.size() == inputs.size(),
                    "maps must be empty or hold one tensor per input (", inputs.size(), "), got ",
                    maps.size());
  const at::Tensor& first = inputs[0];
  check_sector_index(sector, first);
  int64_t num_sectors = 0;  // of the maps, checked to agree between layers
  bool any = false;
  for (size_t l = 0; l < inputs.size(); ++l) {
    const std::string i = "[" + std::to_string(l) + "]";
    const at::Tensor& x = inputs[l];
    TORCH_CHECK_VALUE(x.dim() == 4 && x.size(2) >= 1, "inputs", i,
                      " must be [B, C, h >= 1, W], got ", x.sizes());
    check_floating(x, ("inputs" + i).c_str());
    TORCH_CHECK_VALUE(x.scalar_type() == first.scalar_type() && x.device() == first.device(),
                      "inputs", i, " is ", x.scalar_type(), " on ", x.device(), ", inputs[0] ",
                      first.scalar_type(), " on ", first.device(), ": one dtype and device");
    const at::Tensor& t = trailing[l];
    TORCH_CHECK_VALUE(t.dim() == 4 && t.size(0) == x.size(0) && t.size(1) == x.size(1) &&
                          t.size(2) == 1 && t.size(3) == x.size(3) &&
                          t.scalar_type() == x.scalar_type() && t.device() == x.device(),
                      "trailing", i, " must be [B, C, 1, W] = [", x.size(0), ", ", x.size(1),
                      ", 1, ", x.size(3), "] in ", x.scalar_type(), " on ", x.device(), ", got ",
                      t.sizes(), " ", t.scalar_type(), " on ", t.device());
    if (!maps.empty()) {
      const at::Tensor& m = maps[l];
      const int64_t h = x.size(2);
      TORCH_CHECK_VALUE(m.dim() == 4 && m.size(0) == x.size(0) && m.size(1) == x.size(1) &&
                            m.size(3) == x.size(3) && m.size(2) >= h && m.size(2) % h == 0 &&
                            m.scalar_type() == x.scalar_type() && m.device() == x.device(),
                        "maps", i, " must be [B, C, n * h, W] with [B, C, h, W] = ", x.sizes(),
                        " in ", x.scalar_type(), " on ", x.device(), ", got ", m.sizes(), " ",
                        m.scalar_type(), " on ", m.device());
      const int64_t n = m.size(2) / h;
      TORCH_CHECK_VALUE(l == 0 || n == num_sectors, "maps", i, " holds ", n,
                        " sectors of the input's height, maps[0] ", num_sectors);
      num_sectors = n;
    }
    // every element written by one thread, from a source that is not written (as copy_ checks)
    at::assert_no_internal_overlap(t);
    at::assert_no_overlap(t, x);
    if (!maps.empty()) {
      at::assert_no_internal_overlap(maps[l]);
      at::assert_no_overlap(maps[l], x);
      at::assert_no_overlap(maps[l], t);
    }
    any = any || x.numel() > 0;
  }
  if (sector.device().is_cpu() && !maps.empty()) {
    const int64_t s = sector.item<int64_t>();
    TORCH_CHECK_VALUE(0 <= s && s < num_sectors, "sector must lie in [0, ", num_sectors,
                      "), got ", s);
  }
  const c10::DeviceGuard guard(first.device());
  if (any) kernel(trailing, maps, inputs, sector);
}

}  // namespace polarstream
