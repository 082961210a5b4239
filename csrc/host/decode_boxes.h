// decode_boxes: the host function shared by the backends and the kernel each backend supplies.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <optional>
#include <tuple>

#include "bind.h"

namespace polarstream {

// The regression maps of a detection head, each [B, C_m, H, W] of one floating dtype (any
// strides): offset (C = 2: dx, dy), height (1), size (3: log w, log l, log h), rotation
// (2: sin, cos) and velocity (2: vx, vy).
struct DecodeMaps {
  const at::Tensor& offset;
  const at::Tensor& height;
  const at::Tensor& size;
  const at::Tensor& rotation;
  const at::Tensor& velocity;
};

// Writes boxes [K, 7] (x, y, z, l, w, h, yaw), velocities [K, 2] (maps' dtype, contiguous) and
// labels [K] int64 of the K > 0 candidates flat [K] int64 (class * H * W + cell; clamped into
// [0, num_classes * H * W) by the kernel) of sample `sample`. centres [H * W, 2] float64
// contiguous; frame: undefined, or [3] float64 contiguous (cos, sin, angle) of the rotation that
// takes the boxes to the output frame.
using DecodeBoxesKernel = void (*)(const at::Tensor& flat, const DecodeMaps& maps,
                                   const at::Tensor& centres, int64_t sample,
                                   int64_t num_classes, bool rotation_invariant,
                                   const at::Tensor& frame, at::Tensor& boxes,
                                   at::Tensor& velocities, at::Tensor& labels);

std::tuple<at::Tensor, at::Tensor, at::Tensor> decode_boxes(
    DecodeBoxesKernel kernel, const at::Tensor& flat, const at::Tensor& offset,
    const at::Tensor& height, const at::Tensor& size, const at::Tensor& rotation,
    const at::Tensor& velocity, const at::Tensor& centres, int64_t sample, int64_t num_classes,
    bool rotation_invariant, const std::optional<at::Tensor>& frame, bool check);

}  // namespace polarstream
