// CPU kernel of polarstream::fill_context_halo_: the halo elements of csrc/context_halo.h, in
// parallel chunks.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include "../context_halo.h"
#include "../host/fill_context_halo.h"

namespace polarstream {
namespace {

void fill_context_halo_cpu(const at::Tensor& padded, const c10::optional<at::Tensor>& trailing,
                           const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                           int64_t pad_cols) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, padded.scalar_type(),
                                  "fill_context_halo_", [&] {
    const ContextHalo<scalar_t> halo =
        context_halo<scalar_t>(padded, trailing, leading, pad_rows, pad_cols);
    at::parallel_for(0, halo.size(), 16384, [&](int64_t begin, int64_t end) {
      for (int64_t e = begin; e < end; ++e) halo.write(e);
    });
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("fill_context_halo_", with_kernel<fill_context_halo_, fill_context_halo_cpu>);
}

}  // namespace polarstream
