// Rows of the box tensors that the box ops accept ([N, 5] (x, y, l, w, yaw) or [N, 7]
// (x, y, z, l, w, h, yaw), any floating dtype, any strides) as geometry boxes. Shared by every
// backend.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>

#include "box_geometry.h"

namespace polarstream {

// Element strides of a box tensor and the columns of its l, w and yaw fields.
struct BoxLayout {
  int64_t row_stride, col_stride;
  int64_t l_col, w_col, yaw_col;
};

inline BoxLayout box_layout(const at::Tensor& boxes) {
  const bool seven = boxes.size(1) == 7;
  return BoxLayout{boxes.stride(0), boxes.stride(1), seven ? 3 : 2, seven ? 4 : 3, seven ? 6 : 4};
}

// Row i of a box tensor as a geometry::Box in the accumulation type acc_t.
template <typename acc_t, typename scalar_t>
PS_BOX_INLINE geometry::Box<acc_t> load_box(const scalar_t* data, const BoxLayout& layout,
                                             int64_t i) {
  const scalar_t* row = data + i * layout.row_stride;
  const int64_t cs = layout.col_stride;
  return geometry::Box<acc_t>{static_cast<acc_t>(row[0]), static_cast<acc_t>(row[cs]),
                              acc_t(0.5) * static_cast<acc_t>(row[layout.l_col * cs]),
                              acc_t(0.5) * static_cast<acc_t>(row[layout.w_col * cs]),
                              static_cast<acc_t>(row[layout.yaw_col * cs])};
}

}  // namespace polarstream
