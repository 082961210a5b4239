// What scatter_to_canvas and segment_max_to_canvas share on the host: the checks of the pillar
// coords, the zero canvas and the int32 coords the kernels read.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>

namespace polarstream {

// coords [M, 3] (batch, row, col; int32 or int64) for num_pillars = M pillars, on the device of
// feats, and a canvas size with no negative side. `pillars_from` names the argument that gives M.
void check_canvas_coords(const at::Tensor& coords, int64_t num_pillars, const char* pillars_from,
                         const at::Tensor& feats, const char* feats_name, int64_t batch_size,
                         int64_t height, int64_t width);

// Raises unless every used row (batch, row, col) of coords (batch != -1) lies in the canvas.
// Checks the values as given (int32 or int64), before they narrow to int32; one
// synchronisation on CUDA.
void check_coords_inside(const at::Tensor& coords, int64_t batch_size, int64_t height,
                         int64_t width);

// A zero canvas [batch_size, channels, height, width] like feats, channels_last when asked.
at::Tensor zero_canvas(const at::Tensor& feats, int64_t batch_size, int64_t channels,
                       int64_t height, int64_t width, bool channels_last);

// coords as the kernels read them: int32, contiguous. Unchecked int64 coords are clamped before
// they narrow, so that none wraps into the canvas.
at::Tensor kernel_coords(const at::Tensor& coords, bool checked);

}  // namespace polarstream
