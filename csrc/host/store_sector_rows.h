// store_sector_rows_: the host function shared by the backends and the kernel each backend
// supplies.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include "bind.h"

namespace polarstream {

// For every layer l: trailing[l] [B, C_l, 1, W_l] <- the last row of inputs[l] [B, C_l, h_l, W_l]
// and, when maps is not empty, rows [sector * h_l, (sector + 1) * h_l) of maps[l]
// [B, C_l, H_l, W_l] <- inputs[l] (checked shapes, one dtype, any strides; not all empty).
// sector is one int64 on the inputs' device (checked on the CPU; on a GPU a value outside
// [0, H_l / h_l) writes no map rows).
using StoreSectorRowsKernel = void (*)(at::TensorList trailing, at::TensorList maps,
                                       at::TensorList inputs, const at::Tensor& sector);

void store_sector_rows_(StoreSectorRowsKernel kernel, at::TensorList trailing,
                        at::TensorList maps, at::TensorList inputs, const at::Tensor& sector);

}  // namespace polarstream
