// CPU kernel of polarstream::fill_context_halo_: row by row, the same values as
// csrc/context_halo.h describes (the CUDA kernel's per-element form). One task per (batch, padded
// row): a row above or below the interior gets its source row (zeros without one) between zero
// side columns; an interior row gets its side columns zeroed. Channels run innermost when they
// are contiguous (channels_last), so that every row is written in address order. With a ReLU
// input the interior is written too, row by row in the same order (relu_value of
// csrc/context_halo.h, on the bits of 16-bit floats; with a bias, biased then relu_value per
// element; the CUDA kernel's per-element form is ContextHalo::write_interior).
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cstdint>
#include <type_traits>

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

// out[k] = relu_value(in[k]) for k < n (unit strides). For Half and BFloat16 on their bits: kept
// when the sign is clear or the value is NaN (above the infinity's bits), else +0; the same values
// in integer operations the compiler vectorises (the float comparisons of a 16-bit type convert
// every element, twenty times slower than a copy).
template <typename scalar_t>
void relu_run(scalar_t* out, const scalar_t* in, int64_t n) {
  if constexpr (std::is_same_v<scalar_t, at::Half> || std::is_same_v<scalar_t, at::BFloat16>) {
    constexpr uint16_t infinity = std::is_same_v<scalar_t, at::Half> ? 0x7c00 : 0x7f80;
    for (int64_t k = 0; k < n; ++k) {
      const uint16_t bits = in[k].x;
      out[k].x = ((bits & 0x8000) == 0 || (bits & 0x7fff) > infinity) ? bits : uint16_t(0);
    }
  } else {
    for (int64_t k = 0; k < n; ++k) out[k] = relu_value(in[k]);
  }
}

template <typename scalar_t>
void fill_interior(const ContextHalo<scalar_t>& h) {
  if (h.relu_input == nullptr || h.height == 0 || h.width == 0) return;
  const int64_t height = h.height, width = h.width, channels = h.channels;
  const int64_t sb = h.sb, sc = h.sc, sh = h.sh, sw = h.sw;
  const int64_t xb = h.xb, xc = h.xc, xh = h.xh, xw = h.xw;
  scalar_t* const base = h.out + h.pad_rows * sh + h.pad_cols * sw;
  const scalar_t* const input = h.relu_input;
  const scalar_t* const bias = h.relu_bias;
  const bool channels_inner = h.channels_inner;
  // One task per interior row: (batch, row) with the channels innermost, else (batch, channel,
  // row) along the columns; unit strides take the plain loop, which the compiler vectorises.
  const int64_t rows = (channels_inner ? h.batch : h.batch * channels) * height;
  const int64_t cost = std::max<int64_t>(1, (channels_inner ? channels : 1) * width);
  at::parallel_for(0, rows, std::max<int64_t>(1, 16384 / cost), [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t row = t % height, plane = t / height;
      const int64_t b = channels_inner ? plane : plane / channels;
      const int64_t c = channels_inner ? 0 : plane % channels;
      scalar_t* out = base + b * sb + c * sc + row * sh;
      const scalar_t* in = input + b * xb + c * xc + row * xh;
      if (bias != nullptr) {  // (b, c0, row) of a row; channel c0 + k at out[k * sc] for C > 1
        for (int64_t col = 0; col < width; ++col) {
          for (int64_t k = 0; k < (channels_inner ? channels : 1); ++k) {
            out[col * sw + k * sc] = relu_value(biased(in[col * xw + k * xc], bias[c + k]));
          }
        }
        continue;
      }
      if (!channels_inner) {
        if (sw == 1 && xw == 1) {
          relu_run(out, in, width);
        } else {
          for (int64_t col = 0; col < width; ++col) out[col * sw] = relu_value(in[col * xw]);
        }
        continue;
      }
      for (int64_t col = 0; col < width; ++col) {
        scalar_t* o = out + col * sw;
        const scalar_t* x = in + col * xw;
        if (sc == 1 && xc == 1) {
          relu_run(o, x, channels);
        } else {
          for (int64_t k = 0; k < channels; ++k) o[k * sc] = relu_value(x[k * xc]);
        }
      }
    }
  });
}

void fill_context_halo_cpu(const at::Tensor& padded, const c10::optional<at::Tensor>& trailing,
                           const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                           int64_t pad_cols, const c10::optional<at::Tensor>& relu_input,
                           const c10::optional<at::Tensor>& relu_bias) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, padded.scalar_type(),
                                  "fill_context_halo_", [&] {
    const ContextHalo<scalar_t> halo = context_halo<scalar_t>(padded, trailing, leading, pad_rows,
                                                              pad_cols, relu_input, relu_bias);
    fill_interior(halo);
    fill_rows(halo);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("fill_context_halo_", with_kernel<fill_context_halo_, fill_context_halo_cpu>);
}

}  // namespace polarstream
