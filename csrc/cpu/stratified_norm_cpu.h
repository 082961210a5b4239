// Loops of the CPU range-stratified normalization kernels. Tensors are addressed through their
// strides, so one loop serves contiguous and channels_last layouts.
#pragma once

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>

#include "../stratified_norm.h"

namespace polarstream {

// Element strides (b, c, h, w) of a 4-D tensor.
struct Strides4 {
  int64_t b, c, h, w;
  explicit Strides4(const at::Tensor& t) : b(t.stride(0)), c(t.stride(1)), h(t.stride(2)), w(t.stride(3)) {}
};

// Calls f(n, s, c, offsets) in parallel once per (n, s, c), where offsets(fn) calls fn(offset)
// for every element offset of x's band s, channel c and the batches of statistic n.
template <typename F>
void for_each_channel_band(const StrataGeometry& g, const Strides4& st, const F& f) {
  const int64_t total = g.stat_batches * g.strata * g.channels;
  at::parallel_for(0, total, 1, [&](int64_t begin, int64_t end) {
    for (int64_t k = begin; k < end; ++k) {
      const int64_t c = k % g.channels, s = (k / g.channels) % g.strata,
                    n = k / (g.channels * g.strata);
      auto offsets = [&](const auto& fn) {
        for (int64_t bl = 0; bl < g.batches_per_stat; ++bl) {
          const int64_t b = n * g.batches_per_stat + bl;
          for (int64_t h = 0; h < g.height; ++h) {
            const int64_t base = b * st.b + c * st.c + h * st.h + s * g.band * st.w;
            for (int64_t j = 0; j < g.band; ++j) fn(base + j * st.w);
          }
        }
      };
      f(n, s, c, offsets);
    }
  });
}

// Calls f(offset, n, s, c) in parallel for every element of x.
template <typename F>
void for_each_element(const StrataGeometry& g, const Strides4& st, const F& f) {
  at::parallel_for(0, g.batch * g.channels * g.height, 16, [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t h = t % g.height, c = (t / g.height) % g.channels,
                    b = t / (g.height * g.channels);
      const int64_t n = g.batches_per_stat == 0 ? 0 : b / g.batches_per_stat;
      const int64_t row = b * st.b + c * st.c + h * st.h;
      for (int64_t s = 0; s < g.strata; ++s)
        for (int64_t j = 0; j < g.band; ++j) f(row + (s * g.band + j) * st.w, n, s, c);
    }
  });
}

}  // namespace polarstream
