// CPU kernel of polarstream::warped_rows: rows of the current frame sampled bilinearly from the
// previous sweep's polar map at their ego-motion-warped positions (csrc/cpu/warped_rows_cpu.h).
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../host/warped_rows.h"
#include "warped_rows_cpu.h"

namespace polarstream {
namespace {

void warped_rows_cpu(const at::Tensor& prev_map, const at::Tensor& rows, const at::Tensor& ego,
                     c10::ArrayRef<double> low, c10::ArrayRef<double> high, double azimuth_offset,
                     at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, prev_map.scalar_type(), "warped_rows", [&] {
    sample_warped_rows<scalar_t>(prev_map, rows.data_ptr<int64_t>(), rows.size(0),
                                 ego.data_ptr<at::opmath_type<scalar_t>>(), low, high,
                                 azimuth_offset, out);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("warped_rows", with_kernel<warped_rows, warped_rows_cpu>);
}

}  // namespace polarstream
