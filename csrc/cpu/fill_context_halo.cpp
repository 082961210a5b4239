// CPU kernel of polarstream::fill_context_halo_: row by row, the same values as
// csrc/context_halo.h describes (the CUDA kernel's per-element form). One task per (batch, padded
// row): a row above or below the interior gets its source row (zeros without one) between zero
// side columns; an interior row gets its side columns zeroed. Channels run innermost when they
// are contiguous (channels_last), so that every row is written in address order. With a ReLU
// input the interior is written too (ContextHalo::write_interior, in padded's memory order).
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>

#include "../context_halo.h"
#include "../host/fill_context_halo.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void fill_rows(const ContextHalo<scalar_t>& h) {
  const int64_t p = h.pad_rows, q = h.pad_cols, padded_height = h.height + 2 * p;
  const int64_t padded_width = h.width + 2 * q;
  // Value of column col (of the padded row) from source row `src` (nullptr: zeros).
  const auto value = [&](const scalar_t* src, int s, int64_t c, int64_t col) {
    if (src == nullptr || col < q || col >= q + h.width) return scalar_t(0);
    return src[c * h.rc[s] + (col - q) * h.rw[s]];
  };
  const int64_t tasks = h.batch * padded_height;
  const int64_t cost = std::max<int64_t>(1, h.channels * padded_width);
  at::parallel_for(0, tasks, std::max<int64_t>(1, 16384 / cost), [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t b = t / padded_height, row = t % padded_height;
      scalar_t* out = h.out + b * h.sb + row * h.sh;
      const bool above = row < p, below = row >= p + h.height;
      if (!above && !below) {  // the side columns of an interior row
        for (int64_t c = 0; c < h.channels; ++c) {
          for (int64_t j = 0; j < q; ++j) {
            out[c * h.sc + j * h.sw] = scalar_t(0);
            out[c * h.sc + (q + h.width + j) * h.sw] = scalar_t(0);
          }
        }
        continue;
      }
      const int s = above ? 0 : 1;
      const int64_t src_row = above ? row : row - p - h.height;
      const scalar_t* src =
          h.rows[s] == nullptr ? nullptr : h.rows[s] + b * h.rb[s] + src_row * h.rh[s];
      if (h.channels_inner) {
        for (int64_t col = 0; col < padded_width; ++col) {
          for (int64_t c = 0; c < h.channels; ++c) out[col * h.sw + c * h.sc] = value(src, s, c, col);
        }
      } else {
        for (int64_t c = 0; c < h.channels; ++c) {
          for (int64_t col = 0; col < padded_width; ++col) out[c * h.sc + col * h.sw] = value(src, s, c, col);
        }
      }
    }
  });
}

template <typename scalar_t>
void fill_interior(const ContextHalo<scalar_t>& h) {
  const int64_t size = h.interior_size();
  at::parallel_for(0, size, 16384, [&](int64_t begin, int64_t end) {
    for (int64_t e = begin; e < end; ++e) h.template write_interior<int64_t>(e);
  });
}

void fill_context_halo_cpu(const at::Tensor& padded, const c10::optional<at::Tensor>& trailing,
                           const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                           int64_t pad_cols, const c10::optional<at::Tensor>& relu_input) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, padded.scalar_type(),
                                  "fill_context_halo_", [&] {
    const ContextHalo<scalar_t> halo =
        context_halo<scalar_t>(padded, trailing, leading, pad_rows, pad_cols, relu_input);
    fill_interior(halo);
    fill_rows(halo);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("fill_context_halo_", with_kernel<fill_context_halo_, fill_context_halo_cpu>);
}

}  // namespace polarstream
