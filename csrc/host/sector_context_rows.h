// sector_context_rows: the host function shared by the backends and the kernel each backend
// supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <cstdint>
#include <vector>

#include "bind.h"

namespace polarstream {

// For every layer l, writes outs[l] [B, C_l, R, W_l] (prev_maps[l]'s memory format, not empty;
// R = 1, or 2 with the seam row): row 0 is the current frame's row (sector + 1) * h_l
// (h_l = H_l / num_sectors, the next sector's first row, modulo H_l), row 1 the row H_l - 1,
// each sampled from prev_maps[l] [B, C_l, H_l, W_l] exactly as warped_rows samples it.
// sector is one int64 on the maps' device (on a GPU taken modulo num_sectors there), ego
// [B, 3] float64 contiguous.
using SectorContextRowsKernel = void (*)(at::TensorList prev_maps, const at::Tensor& sector,
                                         const at::Tensor& ego, c10::ArrayRef<double> low,
                                         c10::ArrayRef<double> high, double azimuth_offset,
                                         int64_t num_sectors, at::TensorList outs);

std::vector<at::Tensor> sector_context_rows(SectorContextRowsKernel kernel,
                                            at::TensorList prev_maps, const at::Tensor& sector,
                                            const at::Tensor& ego, c10::ArrayRef<double> low,
                                            c10::ArrayRef<double> high, double azimuth_offset,
                                            int64_t num_sectors, bool seam);

}  // namespace polarstream
