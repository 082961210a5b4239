// CPU kernel of polarstream::store_sector_rows_: per layer, a copy of the input's last row into
// the trailing rows and of the whole input into the sector's rows of the map.
#include <torch/library.h>

#include "../host/store_sector_rows.h"

namespace polarstream {
namespace {

void store_sector_rows_cpu(at::TensorList trailing, at::TensorList maps, at::TensorList inputs,
                           const at::Tensor& sector) {
  const int64_t s = maps.empty() ? 0 : sector.item<int64_t>();  // checked with the maps
  for (size_t l = 0; l < inputs.size(); ++l) {
    const at::Tensor& x = inputs[l];
    const int64_t h = x.size(2);
    trailing[l].copy_(x.narrow(2, h - 1, 1));
    if (!maps.empty()) maps[l].narrow(2, s * h, h).copy_(x);
  }
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("store_sector_rows_", with_kernel<store_sector_rows_, store_sector_rows_cpu>);
}

}  // namespace polarstream
