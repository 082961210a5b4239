// Shared by the CPU and CUDA backends of the range-stratified normalization ops: the geometry of
// the strata, argument checks, and the (count, mean, M2) accumulator used for the statistics.
//
// x [B, C, H, W] is cut along W into S equal bands of width W / S. Statistics are kept per
// (n, s, g): n indexes the batch (stat_batches = B, per-sample statistics) or is 0 (stat_batches =
// 1, statistics over the whole batch); g indexes groups of C / G consecutive channels (G = C gives
// per-channel statistics). Affine parameters are per (s, c).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/macros/Macros.h>
#include <c10/util/Exception.h>
#include <c10/util/Optional.h>

#include "checks.h"

namespace polarstream {

struct StrataGeometry {
  int64_t batch, channels, height, width;
  int64_t strata, band;           // S and the band width W / S
  int64_t groups, group_size;     // G and C / G
  int64_t stat_batches, batches_per_stat;  // Nb in {1, B} and B / Nb

  // Number of elements behind one statistic.
  int64_t count() const { return batches_per_stat * group_size * height * band; }
};

// Statistics and accumulation dtype: float64 for float64 inputs, float32 otherwise.
inline at::ScalarType stats_dtype(at::ScalarType input) {
  return input == at::kDouble ? at::kDouble : at::kFloat;
}

inline StrataGeometry strata_geometry(const at::Tensor& x, int64_t num_strata, int64_t num_groups,
                                      int64_t stat_batches) {
  check_dim(x, 4, "x");
  check_floating(x, "x");
  StrataGeometry g;
  g.batch = x.size(0);
  g.channels = x.size(1);
  g.height = x.size(2);
  g.width = x.size(3);
  TORCH_CHECK(num_strata >= 1 && g.width % num_strata == 0,
              "num_strata must be positive and divide the width W = ", g.width, " of x, got ",
              num_strata);
  TORCH_CHECK(num_groups >= 1 && g.channels % num_groups == 0,
              "num_groups must be positive and divide the channels C = ", g.channels,
              " of x, got ", num_groups);
  TORCH_CHECK(stat_batches == 1 || stat_batches == g.batch,
              "statistics must be shared by the batch (1) or per sample (", g.batch, "), got ",
              stat_batches);
  g.strata = num_strata;
  g.band = g.width / num_strata;
  g.groups = num_groups;
  g.group_size = g.channels / num_groups;
  g.stat_batches = stat_batches;
  g.batches_per_stat = stat_batches == 0 ? 0 : g.batch / stat_batches;
  return g;
}

// Geometry of the ops that receive statistics mean [Nb, S, G].
inline StrataGeometry strata_geometry_from_stats(const at::Tensor& x, const at::Tensor& mean,
                                                 int64_t num_strata) {
  check_dim(mean, 3, "mean");
  check_dtype(mean, stats_dtype(x.scalar_type()), "mean");
  check_same_device(x, "x", mean, "mean");
  TORCH_CHECK(mean.size(1) == num_strata, "mean must be [Nb, num_strata, G] with num_strata = ",
              num_strata, ", got ", mean.sizes());
  TORCH_CHECK(mean.size(0) == 1 || (x.dim() >= 1 && mean.size(0) == x.size(0)),
              "mean must be [1 or B, S, G], got ", mean.sizes());
  return strata_geometry(x, num_strata, mean.size(2), mean.size(0));
}

// Checks a tensor with the layout of the statistics ([Nb, S, G], or [Nb, S, C] when per_channel).
inline void check_stats_like(const at::Tensor& t, const char* name, const StrataGeometry& g,
                             bool per_channel, at::ScalarType dtype, const at::Tensor& x) {
  const int64_t last = per_channel ? g.channels : g.groups;
  check_dtype(t, dtype, name);
  check_same_device(x, "x", t, name);
  TORCH_CHECK(t.dim() == 3 && t.size(0) == g.stat_batches && t.size(1) == g.strata &&
                  t.size(2) == last,
              name, " must be [", g.stat_batches, ", ", g.strata, ", ", last, "], got ", t.sizes());
}

// Checks an optional affine parameter [S, C] and returns it in the statistics dtype, contiguous.
inline c10::optional<at::Tensor> affine_param(const c10::optional<at::Tensor>& t, const char* name,
                                              const StrataGeometry& g, const at::Tensor& x) {
  if (!t.has_value()) return c10::nullopt;
  check_floating(*t, name);
  check_same_device(x, "x", *t, name);
  TORCH_CHECK(t->dim() == 2 && t->size(0) == g.strata && t->size(1) == g.channels, name,
              " must be [num_strata, C] = [", g.strata, ", ", g.channels, "], got ", t->sizes());
  return t->to(stats_dtype(x.scalar_type())).contiguous();
}

// Checks a tensor that must match x elementwise and returns it in x's memory format.
inline at::Tensor like_x(const at::Tensor& t, const char* name, const at::Tensor& x) {
  check_dtype(t, x.scalar_type(), name);
  check_same_device(x, "x", t, name);
  TORCH_CHECK(t.sizes() == x.sizes(), name, " must have the shape of x ", x.sizes(), ", got ",
              t.sizes());
  return t.contiguous(x.suggest_memory_format());
}

// Running (count, mean, M2) with Chan et al.'s merge: stable for large means.
template <typename T>
struct MeanM2 {
  T n, mean, m2;

  C10_HOST_DEVICE void push(T v) {
    n += T(1);
    const T d = v - mean;
    mean += d / n;
    m2 += d * (v - mean);
  }

  C10_HOST_DEVICE void merge(const MeanM2& o) {
    if (o.n == T(0)) return;
    if (n == T(0)) {
      *this = o;
      return;
    }
    const T total = n + o.n;
    const T d = o.mean - mean;
    const T f = o.n / total;
    mean += d * f;
    m2 += o.m2 + d * d * n * f;
    n = total;
  }
};

// Sums of the backward pass: sum(dy) and sum(dy * (x - mean)).
template <typename T>
struct GradSums {
  T dy, dy_xmu;

  C10_HOST_DEVICE void merge(const GradSums& o) {
    dy += o.dy;
    dy_xmu += o.dy_xmu;
  }
};

}  // namespace polarstream
