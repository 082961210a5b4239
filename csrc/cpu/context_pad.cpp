// CPU kernel of polarstream::context_pad: assembles the padded input of a conv from the sector,
// the rows above it (trailing) and below it (leading), zeros elsewhere.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>

#include "../host/context_pad.h"

namespace polarstream {
namespace {

// Strided view of one source: element (b, c, h, w) is at data[b*sb + c*sc + h*sh + w*sw].
template <typename scalar_t>
struct Source {
  const scalar_t* data = nullptr;
  int64_t sb = 0, sc = 0, sh = 0, sw = 0;
};

template <typename scalar_t>
Source<scalar_t> source_of(const c10::optional<at::Tensor>& t) {
  Source<scalar_t> s;
  if (t.has_value()) {
    s.data = t->data_ptr<scalar_t>();
    s.sb = t->stride(0);
    s.sc = t->stride(1);
    s.sh = t->stride(2);
    s.sw = t->stride(3);
  }
  return s;
}

template <typename scalar_t>
void context_pad_kernel(const at::Tensor& x, const c10::optional<at::Tensor>& trailing,
                        const c10::optional<at::Tensor>& leading, int64_t p, int64_t q,
                        at::Tensor& out) {
  const int64_t b_n = x.size(0), c_n = x.size(1), h = x.size(2), w = x.size(3);
  const int64_t hp = h + 2 * p;
  const Source<scalar_t> src[3] = {source_of<scalar_t>(trailing), source_of<scalar_t>(x),
                                   source_of<scalar_t>(leading)};
  scalar_t* o = out.data_ptr<scalar_t>();
  const int64_t ob = out.stride(0), oc = out.stride(1), oh = out.stride(2), ow = out.stride(3);
  if (oc == 1 && c_n > 1) {
    // channels_last: one task per output row (b, row), whose cells hold C contiguous channels.
    at::parallel_for(0, b_n * hp, 4, [&](int64_t begin, int64_t end) {
      for (int64_t t = begin; t < end; ++t) {
        const int64_t row = t % hp, b = t / hp;
        const int which = row < p ? 0 : (row < p + h ? 1 : 2);
        const int64_t src_row = which == 0 ? row : (which == 1 ? row - p : row - p - h);
        scalar_t* orow = o + b * ob + row * oh;
        const Source<scalar_t>& s = src[which];
        for (int64_t j = 0; j < q; ++j) {
          std::fill_n(orow + j * ow, c_n, scalar_t(0));
          std::fill_n(orow + (q + w + j) * ow, c_n, scalar_t(0));
        }
        if (s.data == nullptr) {
          for (int64_t j = 0; j < w; ++j) std::fill_n(orow + (q + j) * ow, c_n, scalar_t(0));
          continue;
        }
        const scalar_t* srow = s.data + b * s.sb + src_row * s.sh;
        for (int64_t j = 0; j < w; ++j) {
          const scalar_t* cell = srow + j * s.sw;
          scalar_t* ocell = orow + (q + j) * ow;
          if (s.sc == 1) {
            std::copy_n(cell, c_n, ocell);
          } else {
            for (int64_t c = 0; c < c_n; ++c) ocell[c] = cell[c * s.sc];
          }
        }
      }
    });
    return;
  }
  // One task per output row (b, c, row): it is read from one source row or zero.
  at::parallel_for(0, b_n * c_n * hp, 64, [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t row = t % hp, bc = t / hp, c = bc % c_n, b = bc / c_n;
      const int which = row < p ? 0 : (row < p + h ? 1 : 2);
      const int64_t src_row = which == 0 ? row : (which == 1 ? row - p : row - p - h);
      scalar_t* orow = o + b * ob + c * oc + row * oh;
      const Source<scalar_t>& s = src[which];
      for (int64_t j = 0; j < q; ++j) {
        orow[j * ow] = scalar_t(0);
        orow[(q + w + j) * ow] = scalar_t(0);
      }
      if (s.data == nullptr) {
        for (int64_t j = 0; j < w; ++j) orow[(q + j) * ow] = scalar_t(0);
        continue;
      }
      const scalar_t* srow = s.data + b * s.sb + c * s.sc + src_row * s.sh;
      for (int64_t j = 0; j < w; ++j) orow[(q + j) * ow] = srow[j * s.sw];
    }
  });
}

void context_pad_cpu(const at::Tensor& x, const c10::optional<at::Tensor>& trailing,
                     const c10::optional<at::Tensor>& leading, int64_t pad_rows, int64_t pad_cols,
                     at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "context_pad", [&] {
    context_pad_kernel<scalar_t>(x, trailing, leading, pad_rows, pad_cols, out);
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("context_pad", with_kernel<context_pad, context_pad_cpu>);
}

}  // namespace polarstream
