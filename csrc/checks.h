// Argument checks shared by every backend. Each message names the offending argument.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <optional>
#include <string>

namespace polarstream {

inline void check_dim(const at::Tensor& t, int64_t dim, const char* name) {
  TORCH_CHECK(t.dim() == dim, name, " must have ", dim, " dimensions, got shape ", t.sizes());
}

inline void check_floating(const at::Tensor& t, const char* name) {
  TORCH_CHECK(
      at::isFloatingType(t.scalar_type()), name, " must be a floating point tensor, got ",
      t.scalar_type());
}

inline void check_dtype(const at::Tensor& t, at::ScalarType dtype, const char* name) {
  TORCH_CHECK(t.scalar_type() == dtype, name, " must be ", dtype, ", got ", t.scalar_type());
}

inline void check_integral(const at::Tensor& t, const char* name) {
  TORCH_CHECK(
      t.scalar_type() == at::kLong || t.scalar_type() == at::kInt, name,
      " must be int64 or int32, got ", t.scalar_type());
}

inline void check_same_device(const at::Tensor& a, const char* a_name, const at::Tensor& b,
                              const char* b_name) {
  TORCH_CHECK(
      a.device() == b.device(), a_name, " and ", b_name, " must be on the same device, got ",
      a.device(), " and ", b.device());
}

// Checks the CSR pillar segments produced by pillar_index / pillar_segments.
inline void check_segments(const at::Tensor& order, const at::Tensor& offsets) {
  check_dim(order, 1, "order");
  check_dim(offsets, 1, "offsets");
  check_dtype(order, at::kLong, "order");
  check_dtype(offsets, at::kLong, "offsets");
  TORCH_CHECK(offsets.size(0) >= 1, "offsets must have num_pillars + 1 >= 1 entries");
  check_same_device(order, "order", offsets, "offsets");
}

// Checks shared by segment_max and segment_sum on both backends.
inline void check_segment_reduce_args(const at::Tensor& feats, const at::Tensor& order,
                                      const at::Tensor& offsets) {
  check_dim(feats, 2, "feats");
  check_floating(feats, "feats");
  check_segments(order, offsets);
  check_same_device(feats, "feats", order, "order");
}

// Defined in arg_checks.cpp; shared by the CPU and CUDA kernels.
struct GridSpec;
GridSpec check_pillar_index_args(const at::Tensor& points, const std::optional<at::Tensor>& batch,
                                 bool polar, c10::ArrayRef<double> low,
                                 c10::ArrayRef<double> high, c10::IntArrayRef shape,
                                 double azimuth_offset);
void check_canvas_args(const at::Tensor& feats, const at::Tensor& coords, int64_t batch_size,
                       int64_t height, int64_t width);
void check_decoration_args(const at::Tensor& points, const at::Tensor& inverse,
                           const at::Tensor& coords, const at::Tensor& order,
                           const at::Tensor& offsets, bool polar, double azimuth_offset);

}  // namespace polarstream
