// Shared by the CPU and CUDA kernels of the range-stratified normalization ops: the geometry of
// the strata (built and checked by strata_geometry in csrc/host/checks.h) and the accumulators of
// the statistics and of the backward sums.
//
// x [B, C, H, W] is cut along W into S equal bands of width W / S. Statistics are kept per
// (n, s, g): n indexes the batch (stat_batches = B, per-sample statistics) or is 0 (stat_batches =
// 1, statistics over the whole batch); g indexes groups of C / G consecutive channels (G = C gives
// per-channel statistics). Affine parameters are per (s, c).
#pragma once

#include <c10/macros/Macros.h>

#include <cstdint>

namespace polarstream {

struct StrataGeometry {
  int64_t batch, channels, height, width;
  int64_t strata, band;           // S and the band width W / S
  int64_t groups, group_size;     // G and C / G
  int64_t stat_batches, batches_per_stat;  // Nb in {1, B} and B / Nb

  // Number of elements behind one statistic.
  int64_t count() const { return batches_per_stat * group_size * height * band; }
};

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
