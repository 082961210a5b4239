// CPU kernel of polarstream::sector_context_rows: warped_rows' sampling loop
// (csrc/cpu/warped_rows_cpu.h) once per layer, with the layer's rows from the sector.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include <vector>

#include "../host/sector_context_rows.h"
#include "warped_rows_cpu.h"

namespace polarstream {
namespace {

void sector_context_rows_cpu(at::TensorList prev_maps, const at::Tensor& sector,
                             const at::Tensor& ego, c10::ArrayRef<double> low,
                             c10::ArrayRef<double> high, double azimuth_offset,
                             int64_t num_sectors, at::TensorList outs) {
  const int64_t s = sector.item<int64_t>();  // checked to lie in [0, num_sectors)
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, prev_maps[0].scalar_type(),
                                  "sector_context_rows", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const double* e = ego.data_ptr<double>();
    const std::vector<acc_t> motion(e, e + ego.numel());  // as warped_rows: in the op-math type
    for (size_t l = 0; l < prev_maps.size(); ++l) {
      at::Tensor out = outs[l];
      if (out.numel() == 0) continue;
      const int64_t height = prev_maps[l].size(2), h = height / num_sectors;
      const int64_t rows[2] = {(s + 1) * h, height - 1};
      sample_warped_rows<scalar_t>(prev_maps[l], rows, out.size(2), motion.data(), low, high,
                                   azimuth_offset, out);
    }
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("sector_context_rows", with_kernel<sector_context_rows, sector_context_rows_cpu>);
}

}  // namespace polarstream
