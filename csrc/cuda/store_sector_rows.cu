// CUDA kernel of polarstream::store_sector_rows_: one launch for up to kStoreLayersPerLaunch layers
// (blockIdx.y = layer, a grid-stride loop over the layer's input elements); each element goes to
// the sector's rows of the map and, in the input's last row, to the trailing rows. The sector is
// read on the device, so the launch is the same for every sector (what a CUDA graph replays). An
// element's (b, c, row, col) come from multiply-shift dividers (FastIndex4) below 2^31 elements
// instead of 64-bit division: on an H200 this took the store of an n = 4 sector of the paper
// network from 525 to 446 us (benchmarks/RESULTS.md); the copy is still far from the bandwidth.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include <algorithm>

#include "../host/store_sector_rows.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

constexpr int kStoreLayersPerLaunch = 16;  // layers per launch: their table stays well under 4 KB

struct LayerStore {
  const void* input;
  void* trailing;
  void* map;  // nullptr: no map
  int64_t channels, rows, width, num_sectors;
  int64_t ib, ic, ih, iw;  // strides of the input
  int64_t tb, tc, tw;      // strides of the trailing rows
  int64_t mb, mc, mh, mw;  // strides of the map
  bool channels_last;      // thread order: channels innermost when true
  FastIndex4 index;        // the same order, for fewer than 2^31 elements
};

struct StoreTable {
  LayerStore layer[kStoreLayersPerLaunch];
};

template <typename scalar_t>
__global__ void store_sector_rows_kernel(StoreTable table, int64_t batch,
                                         const int64_t* __restrict__ sector) {
  const LayerStore& g = table.layer[blockIdx.y];
  const scalar_t* input = static_cast<const scalar_t*>(g.input);
  scalar_t* trailing = static_cast<scalar_t*>(g.trailing);
  scalar_t* map = static_cast<scalar_t*>(g.map);
  const int64_t s = *sector;
  const bool to_map = map != nullptr && 0 <= s && s < g.num_sectors;  // else no map rows
  const auto store = [&](const Index4& idx) {
    const int64_t b = idx.b, c = idx.c, r = idx.row, col = idx.col;
    const scalar_t v = input[b * g.ib + c * g.ic + r * g.ih + col * g.iw];
    if (to_map) map[b * g.mb + c * g.mc + (s * g.rows + r) * g.mh + col * g.mw] = v;
    if (r == g.rows - 1) trailing[b * g.tb + c * g.tc + col * g.tw] = v;
  };
  const int64_t numel = batch * g.channels * g.rows * g.width;
  if (FastIndex4::fits(numel)) {
    PS_CUDA_LOOP(i, numel) store(g.index(static_cast<uint32_t>(i)));
  } else {
    PS_CUDA_LOOP(i, numel) store(index4(i, g.channels, g.rows, g.width, g.channels_last));
  }
}

void store_sector_rows_cuda(at::TensorList trailing, at::TensorList maps, at::TensorList inputs,
                            const at::Tensor& sector) {
  const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const at::Tensor sector_id = sector.reshape({1});
  const int64_t batch = inputs[0].size(0);
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, inputs[0].scalar_type(),
                                  "store_sector_rows_", [&] {
    for (size_t first = 0; first < inputs.size(); first += kStoreLayersPerLaunch) {
      const size_t count = std::min<size_t>(kStoreLayersPerLaunch, inputs.size() - first);
      StoreTable table{};
      int64_t most = 0;
      for (size_t j = 0; j < count; ++j) {
        const at::Tensor& x = inputs[first + j];
        const at::Tensor& t = trailing[first + j];
        const bool with_map = !maps.empty();
        const at::Tensor& m = with_map ? maps[first + j] : x;  // strides unused without a map
        const bool channels_last = x.suggest_memory_format() == at::MemoryFormat::ChannelsLast;
        table.layer[j] = LayerStore{
            x.data_ptr(), t.data_ptr(), with_map ? m.data_ptr() : nullptr, x.size(1),
            x.size(2), x.size(3), with_map ? m.size(2) / x.size(2) : 0, x.stride(0),
            x.stride(1), x.stride(2), x.stride(3), t.stride(0), t.stride(1), t.stride(3),
            m.stride(0), m.stride(1), m.stride(2), m.stride(3), channels_last,
            FastIndex4(x.size(1), x.size(2), x.size(3), channels_last)};
        most = std::max(most, x.numel());
      }
      const dim3 grid(blocks_for(most), static_cast<unsigned int>(count));
      store_sector_rows_kernel<scalar_t><<<grid, kThreads, 0, stream>>>(
          table, batch, sector_id.data_ptr<int64_t>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    }
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("store_sector_rows_", with_kernel<store_sector_rows_, store_sector_rows_cuda>);
}

}  // namespace polarstream
