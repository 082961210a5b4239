// The halo of a context-padded conv input, shared by the CPU and CUDA kernels of
// fill_context_halo_: every element of padded [B, C, H + 2 p, W + 2 q] outside its interior
// [p, p + H) x [q, q + W), written from the trailing / leading rows [B, C, p, W] above / below the
// interior (zeros for a missing source) and zeros in the q side columns, as context_pad writes it;
// with a ReLU input [B, C, H, W], also the interior as its ReLU (NaN stays NaN, as torch.relu),
// after the per-channel bias when there is one (added in the op-math type and rounded, as a
// conv's bias add rounds it).
#pragma once

#include <ATen/OpMathType.h>
#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>

#include <cstdint>

#include "cuda/vec.cuh"
#include "grid.h"

namespace polarstream {

// The ReLU the interior gets: positive values and NaN kept (as torch.relu; nvcc may compile it
// to a max that returns the GPU's canonical NaN, so a NaN's payload is not kept), the rest +0.
template <typename scalar_t>
PS_HOST_DEVICE inline scalar_t relu_value(scalar_t v) {
  const scalar_t zero(0);
  return (v > zero || v != v) ? v : zero;
}

// v + bias, as torch adds a bias tensor: in the op-math type (float for Half and BFloat16),
// rounded once.
template <typename scalar_t>
PS_HOST_DEVICE inline scalar_t biased(scalar_t v, scalar_t bias) {
  using acc_t = at::opmath_type<scalar_t>;
  return static_cast<scalar_t>(static_cast<acc_t>(v) + static_cast<acc_t>(bias));
}

template <typename scalar_t>
struct ContextHalo {
  scalar_t* out;
  int64_t sb, sc, sh, sw;          // padded's element strides
  const scalar_t* rows[2];         // trailing, leading; nullptr: zeros
  int64_t rb[2], rc[2], rh[2], rw[2];
  int64_t batch, channels, height, width, pad_rows, pad_cols;  // height, width: the interior's
  bool channels_inner;             // channels vary fastest (channels_last padded)
  const scalar_t* relu_input;      // the interior's source; nullptr: the interior is kept
  int64_t xb, xc, xh, xw;
  const scalar_t* relu_bias;       // [channels], added before the ReLU; nullptr: none

  // Halo cells of one (batch, channel) plane: the p rows above and below, whole, then the q
  // columns on each side of the H interior rows.
  PS_HOST_DEVICE int64_t cells() const {
    return 2 * pad_rows * (width + 2 * pad_cols) + height * 2 * pad_cols;
  }
  PS_HOST_DEVICE int64_t size() const { return batch * channels * cells(); }
  // Interior elements written (all of them with a ReLU input, else none).
  PS_HOST_DEVICE int64_t interior_size() const {
    return relu_input == nullptr ? 0 : batch * channels * height * width;
  }

  // Writes interior element e in [0, interior_size()) (in padded's memory order): the ReLU of
  // the input's element.
  template <typename index_t>
  PS_HOST_DEVICE void write_interior(index_t e) const {
    const index_t channels_ = static_cast<index_t>(channels), h = static_cast<index_t>(height);
    const index_t w = static_cast<index_t>(width);
    if (channels_inner) {
      const index_t t = e / channels_;
      write_interior_at(t / (w * h), e % channels_, (t / w) % h, t % w);
    } else {
      const index_t t = e / w;
      write_interior_at(t / (h * channels_), (t / h) % channels_, t % h, e % w);
    }
  }

  // Writes the interior elements (b, c + j, row, col), j < VEC: the ReLU of the input's (plus
  // the bias of channel c + j; VEC > 1 only where channels are innermost and every tensor holds
  // aligned VEC-element vectors).
  template <int VEC = 1, typename index_t>
  PS_HOST_DEVICE void write_interior_at(index_t b, index_t c, index_t row, index_t col) const {
    Vec<scalar_t, VEC> v = *reinterpret_cast<const Vec<scalar_t, VEC>*>(
        relu_input + static_cast<int64_t>(b) * xb + static_cast<int64_t>(c) * xc +
        static_cast<int64_t>(row) * xh + static_cast<int64_t>(col) * xw);
    if (relu_bias != nullptr) {
      for (int j = 0; j < VEC; ++j) v.v[j] = biased(v.v[j], relu_bias[static_cast<int64_t>(c) + j]);
    }
    for (int j = 0; j < VEC; ++j) v.v[j] = relu_value(v.v[j]);
    *reinterpret_cast<Vec<scalar_t, VEC>*>(
        out + static_cast<int64_t>(b) * sb + static_cast<int64_t>(c) * sc +
        static_cast<int64_t>(row + pad_rows) * sh + static_cast<int64_t>(col + pad_cols) * sw) = v;
  }

  // Writes halo unit e in [0, size() / VEC): VEC consecutive channels of one cell (VEC > 1 only
  // as for write_interior_at). The index arithmetic is done in index_t (int64_t, or uint32_t
  // when size() and every dimension fit, which is much cheaper on a GPU).
  template <int VEC = 1, typename index_t>
  PS_HOST_DEVICE void write(index_t e) const {
    using Unit = Vec<scalar_t, VEC>;
    const index_t n = static_cast<index_t>(cells());
    const index_t channels_ = static_cast<index_t>(channels / VEC);
    index_t b, c, k;
    if (channels_inner) {
      c = e % channels_ * VEC;
      const index_t t = e / channels_;
      k = t % n;
      b = t / n;
    } else {
      k = e % n;
      const index_t t = e / n;
      c = t % channels_;
      b = t / channels_;
    }
    const index_t p = static_cast<index_t>(pad_rows), q = static_cast<index_t>(pad_cols);
    const index_t h = static_cast<index_t>(height), w = static_cast<index_t>(width);
    const index_t padded_width = w + 2 * q, edge = p * padded_width;
    index_t row, col, src_row = 0;
    int src = -1;
    if (k < 2 * edge) {  // a row above (src 0) or below (src 1) the interior
      src = k >= edge ? 1 : 0;
      const index_t r = src ? k - edge : k;
      src_row = r / padded_width;
      col = r % padded_width;
      row = src ? p + h + src_row : src_row;
    } else {  // a side column of an interior row
      const index_t r = k - 2 * edge;
      row = p + r / (2 * q);
      const index_t j = r % (2 * q);
      col = j < q ? j : w + j;
    }
    Unit value;
    for (int j = 0; j < VEC; ++j) value.v[j] = scalar_t(0);
    if (src >= 0 && rows[src] != nullptr && col >= q && col < q + w) {
      value = *reinterpret_cast<const Unit*>(
          rows[src] + static_cast<int64_t>(b) * rb[src] + static_cast<int64_t>(c) * rc[src] +
          static_cast<int64_t>(src_row) * rh[src] + static_cast<int64_t>(col - q) * rw[src]);
    }
    *reinterpret_cast<Unit*>(out + static_cast<int64_t>(b) * sb + static_cast<int64_t>(c) * sc +
                             static_cast<int64_t>(row) * sh + static_cast<int64_t>(col) * sw) =
        value;
  }
};

// The halo of `padded` (checked by the host function) with its sources.
template <typename scalar_t>
ContextHalo<scalar_t> context_halo(const at::Tensor& padded,
                                   const c10::optional<at::Tensor>& trailing,
                                   const c10::optional<at::Tensor>& leading, int64_t pad_rows,
                                   int64_t pad_cols,
                                   const c10::optional<at::Tensor>& relu_input,
                                   const c10::optional<at::Tensor>& relu_bias) {
  ContextHalo<scalar_t> h{};
  h.out = padded.data_ptr<scalar_t>();
  h.sb = padded.stride(0);
  h.sc = padded.stride(1);
  h.sh = padded.stride(2);
  h.sw = padded.stride(3);
  const c10::optional<at::Tensor>* sources[2] = {&trailing, &leading};
  for (int s = 0; s < 2; ++s) {
    const bool given = sources[s]->has_value() && sources[s]->value().defined();
    const at::Tensor* t = given ? &sources[s]->value() : nullptr;
    h.rows[s] = t ? t->data_ptr<scalar_t>() : nullptr;
    h.rb[s] = t ? t->stride(0) : 0;
    h.rc[s] = t ? t->stride(1) : 0;
    h.rh[s] = t ? t->stride(2) : 0;
    h.rw[s] = t ? t->stride(3) : 0;
  }
  h.batch = padded.size(0);
  h.channels = padded.size(1);
  h.height = padded.size(2) - 2 * pad_rows;
  h.width = padded.size(3) - 2 * pad_cols;
  h.pad_rows = pad_rows;
  h.pad_cols = pad_cols;
  h.channels_inner = padded.stride(1) == 1 && padded.size(1) > 1;
  const bool relu = relu_input.has_value() && relu_input->defined();
  h.relu_input = relu ? relu_input->data_ptr<scalar_t>() : nullptr;
  h.xb = relu ? relu_input->stride(0) : 0;
  h.xc = relu ? relu_input->stride(1) : 0;
  h.xh = relu ? relu_input->stride(2) : 0;
  h.xw = relu ? relu_input->stride(3) : 0;
  const bool bias = relu && relu_bias.has_value() && relu_bias->defined();
  h.relu_bias = bias ? relu_bias->data_ptr<scalar_t>() : nullptr;
  return h;
}

}  // namespace polarstream
