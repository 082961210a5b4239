// Box tensors as the box ops accept them: [N, 5] (x, y, l, w, yaw) or [N, 7]
// (x, y, z, l, w, h, yaw), any floating dtype, any strides. Shared by every backend.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <cstdint>

#include "box_geometry.h"
#include "checks.h"

namespace polarstream {

inline void check_boxes(const at::Tensor& boxes, const char* name) {
  check_dim(boxes, 2, name);
  TORCH_CHECK(boxes.size(1) == 5 || boxes.size(1) == 7, name,
              " must be [N, 5] (x, y, l, w, yaw) or [N, 7] (x, y, z, l, w, h, yaw), got shape ",
              boxes.sizes());
  check_floating(boxes, name);
}

// Scores [N] of the same floating dtype and device as their boxes.
inline void check_scores(const at::Tensor& scores, const char* name, const at::Tensor& boxes,
                         const char* boxes_name) {
  check_dim(scores, 1, name);
  check_same_device(scores, name, boxes, boxes_name);
  TORCH_CHECK(scores.scalar_type() == boxes.scalar_type(), name, " must have the dtype of ",
              boxes_name, " (", boxes.scalar_type(), "), got ", scores.scalar_type());
  TORCH_CHECK(scores.size(0) == boxes.size(0), name, " must have one entry per box: ",
              boxes_name, " has ", boxes.size(0), " rows, ", name, " has ", scores.size(0));
}

// Optional labels [N] (int32 / int64) on the device of their boxes.
inline void check_labels(const at::Tensor& labels, const char* name, const at::Tensor& boxes,
                         const char* boxes_name) {
  check_dim(labels, 1, name);
  check_integral(labels, name);
  check_same_device(labels, name, boxes, boxes_name);
  TORCH_CHECK(labels.size(0) == boxes.size(0), name, " must have one entry per box: ",
              boxes_name, " has ", boxes.size(0), " rows, ", name, " has ", labels.size(0));
}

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
PS_HOST_DEVICE geometry::Box<acc_t> load_box(const scalar_t* data, const BoxLayout& layout,
                                             int64_t i) {
  const scalar_t* row = data + i * layout.row_stride;
  const int64_t cs = layout.col_stride;
  return geometry::Box<acc_t>{static_cast<acc_t>(row[0]), static_cast<acc_t>(row[cs]),
                              acc_t(0.5) * static_cast<acc_t>(row[layout.l_col * cs]),
                              acc_t(0.5) * static_cast<acc_t>(row[layout.w_col * cs]),
                              static_cast<acc_t>(row[layout.yaw_col * cs])};
}

}  // namespace polarstream
