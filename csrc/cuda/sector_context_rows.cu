// CUDA kernel of polarstream::sector_context_rows: one launch for up to kRowsLayersPerLaunch
// layers, each given exactly the blocks it needs (a block finds its layer from the table's first
// blocks). A thread takes kWarpChannelGroup channels of one output cell: it finds the cell's
// bilinear taps once (warped_rows' warp_taps, csrc/warp_taps.h) and samples each channel at them
// (tap_sample, csrc/cuda/warp_sample.cuh), so every value is warped_rows' bit for bit while the
// trigonometry of the warp is done once per 8 channels instead of once per value. The sector is
// read on the device, so the launch is the same for every sector (what a CUDA graph replays).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include <algorithm>

#include "../host/sector_context_rows.h"
#include "cuda_utils.cuh"
#include "warp_sample.cuh"

namespace polarstream {
namespace {

constexpr int kRowsLayersPerLaunch = 16;  // layers per launch: their table stays well under 4 KB

template <typename acc_t>
struct LayerRows {
  const void* map;
  void* out;
  int64_t channels, height, width, sector_rows, rows;
  int64_t groups, units;   // channel groups of kWarpChannelGroup, threads (cells x groups)
  int64_t mb, mc, mh, mw;  // strides of the map
  int64_t ob, oc, ok, ow;  // strides of the output
  acc_t dr, dth;           // cell sizes of the layer's grid
  int64_t first_block;     // the blocks of the layers before this one
  bool channels_last;      // thread order: channel groups innermost when true
};

template <typename acc_t>
struct LayerTable {
  LayerRows<acc_t> layer[kRowsLayersPerLaunch];
};

template <typename scalar_t, typename acc_t>
__global__ void sector_context_rows_kernel(LayerTable<acc_t> table, int count, int64_t batch,
                                           const int64_t* __restrict__ sector,
                                           const double* __restrict__ ego, int64_t num_sectors,
                                           acc_t r0, acc_t th0) {
  const LayerRows<acc_t>& g = table.layer[layer_of_block(table, count, blockIdx.x)];
  const int64_t u = (blockIdx.x - g.first_block) * blockDim.x + threadIdx.x;
  if (u >= g.units) return;
  const scalar_t* map = static_cast<const scalar_t*>(g.map);
  scalar_t* out = static_cast<scalar_t*>(g.out);
  int64_t s = *sector % num_sectors;
  if (s < 0) s += num_sectors;
  const int64_t next_row = wrap_row((s + 1) * g.sector_rows, g.height);
  const Index4 idx = index4(u, g.groups, g.rows, g.width, g.channels_last);
  const int64_t b = idx.b, c0 = idx.c * kWarpChannelGroup, k = idx.row, col = idx.col;
  // as warped_rows: the motion in the op-math type
  const acc_t dx = static_cast<acc_t>(ego[3 * b]), dy = static_cast<acc_t>(ego[3 * b + 1]);
  const acc_t yaw = static_cast<acc_t>(ego[3 * b + 2]);
  const BilinearTaps<acc_t> tp = warp_taps<acc_t>(
      k == 0 ? next_row : g.height - 1, col, g.height, g.width, r0, g.dr, th0, g.dth, dx, dy,
      std::cos(yaw), std::sin(yaw));
  const int64_t c_end =
      c0 + kWarpChannelGroup < g.channels ? c0 + kWarpChannelGroup : g.channels;
  for (int64_t c = c0; c < c_end; ++c) {
    const acc_t value = tp.finite ? tap_sample(map + b * g.mb + c * g.mc, g.mh, g.mw, tp, g.width)
                                  : acc_t(NAN);
    out[b * g.ob + c * g.oc + k * g.ok + col * g.ow] = static_cast<scalar_t>(value);
  }
}

void sector_context_rows_cuda(at::TensorList prev_maps, const at::Tensor& sector,
                              const at::Tensor& ego, c10::ArrayRef<double> low,
                              c10::ArrayRef<double> high, double azimuth_offset,
                              int64_t num_sectors, at::TensorList outs) {
  const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const at::Tensor sector_id = sector.reshape({1});
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, prev_maps[0].scalar_type(),
                                  "sector_context_rows", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const int64_t batch = prev_maps[0].size(0);
    for (size_t first = 0; first < prev_maps.size(); first += kRowsLayersPerLaunch) {
      const int count =
          static_cast<int>(std::min<size_t>(kRowsLayersPerLaunch, prev_maps.size() - first));
      LayerTable<acc_t> table{};
      int64_t blocks = 0;
      for (int j = 0; j < count; ++j) {
        const at::Tensor& m = prev_maps[first + j];
        const at::Tensor& o = outs[first + j];
        const int64_t groups = (m.size(1) + kWarpChannelGroup - 1) / kWarpChannelGroup;
        const int64_t units = batch * groups * o.size(2) * m.size(3);
        table.layer[j] = LayerRows<acc_t>{
            m.data_ptr(), o.data_ptr(), m.size(1), m.size(2), m.size(3),
            m.size(2) / num_sectors, o.size(2), groups, units, m.stride(0), m.stride(1),
            m.stride(2), m.stride(3), o.stride(0), o.stride(1), o.stride(2), o.stride(3),
            static_cast<acc_t>((high[0] - low[0]) / m.size(3)),
            static_cast<acc_t>((high[1] - low[1]) / m.size(2)), blocks,
            m.suggest_memory_format() == at::MemoryFormat::ChannelsLast};
        blocks += (units + kThreads - 1) / kThreads;
      }
      if (blocks == 0) continue;
      TORCH_CHECK(blocks < (int64_t(1) << 31), "sector_context_rows: ", blocks,
                  " blocks of ", kThreads, " threads exceed one launch");
      sector_context_rows_kernel<scalar_t, acc_t><<<static_cast<unsigned int>(blocks), kThreads,
                                                    0, stream>>>(
          table, count, batch, sector_id.data_ptr<int64_t>(), ego.data_ptr<double>(),
          num_sectors, static_cast<acc_t>(low[0]), static_cast<acc_t>(low[1] + azimuth_offset));
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    }
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("sector_context_rows", with_kernel<sector_context_rows, sector_context_rows_cuda>);
}

}  // namespace polarstream
