// CUDA kernel of polarstream::store_sector_rows_: one launch for up to kStoreLayersPerLaunch
// layers. Each layer gets exactly the blocks its input needs (a block finds its layer from the
// table's first blocks), and each thread copies one unit of the input: 16 bytes of consecutive
// elements along the innermost dimension (channels for channels_last) where every tensor of the
// layer allows it, else one element. A unit goes to the sector's rows of the map and, in the
// input's last row, to the trailing rows. The sector is read on the device, so the launch is the
// same for every sector (what a CUDA graph replays). A unit's (b, c, row, col) come from
// multiply-shift dividers (FastIndex4) below 2^31 units instead of 64-bit division.
//
// On an H200 the earlier form (one thread per element, every layer of a launch given the largest
// layer's blocks) copied the n = 4 sector of the paper network (21 M bf16 elements) at about
// 0.2 TB/s: most of its half a million blocks had nothing to do (benchmarks/RESULTS.md).
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include <algorithm>

#include "../host/store_sector_rows.h"
#include "cuda_utils.cuh"
#include "vec.cuh"

namespace polarstream {
namespace {

constexpr int kStoreLayersPerLaunch = 16;  // layers per launch: their table stays well under 4 KB

struct LayerStore {
  const void* input;
  void* trailing;
  void* map;  // nullptr: no map
  int64_t units, channels, rows, width, num_sectors;  // channels, width: in units along them
  int64_t ib, ic, ih, iw;  // element strides of the input
  int64_t tb, tc, tw;      // of the trailing rows
  int64_t mb, mc, mh, mw;  // of the map
  int64_t first_block;     // the blocks of the layers before this one
  bool channels_last;      // unit order: channels innermost when true
  bool vector;             // a unit is a 16-byte vector (else one element)
  FastIndex4 index;        // the unit order, for fewer than 2^31 units
};

struct StoreTable {
  LayerStore layer[kStoreLayersPerLaunch];
};

// Copies unit u of layer g: VEC consecutive elements along its innermost dimension.
template <typename scalar_t, int VEC>
__device__ void store_unit(const LayerStore& g, int64_t s, int64_t u) {
  using Unit = Vec<scalar_t, VEC>;
  Index4 p = FastIndex4::fits(g.units)
                 ? g.index(static_cast<uint32_t>(u))
                 : index4(u, g.channels, g.rows, g.width, g.channels_last);
  if (g.channels_last) {
    p.c *= VEC;
  } else {
    p.col *= VEC;
  }
  const Unit v = *reinterpret_cast<const Unit*>(static_cast<const scalar_t*>(g.input) +
                                                p.b * g.ib + p.c * g.ic + p.row * g.ih +
                                                p.col * g.iw);
  if (g.map != nullptr && 0 <= s && s < g.num_sectors) {  // else no map rows
    *reinterpret_cast<Unit*>(static_cast<scalar_t*>(g.map) + p.b * g.mb + p.c * g.mc +
                             (s * g.rows + p.row) * g.mh + p.col * g.mw) = v;
  }
  if (p.row == g.rows - 1) {
    *reinterpret_cast<Unit*>(static_cast<scalar_t*>(g.trailing) + p.b * g.tb + p.c * g.tc +
                             p.col * g.tw) = v;
  }
}

template <typename scalar_t>
__global__ void store_sector_rows_kernel(StoreTable table, int count,
                                         const int64_t* __restrict__ sector) {
  const LayerStore& g = table.layer[layer_of_block(table, count, blockIdx.x)];
  const int64_t u = (blockIdx.x - g.first_block) * blockDim.x + threadIdx.x;
  if (u >= g.units) return;
  if (g.vector) {
    store_unit<scalar_t, vec_width<scalar_t>()>(g, *sector, u);
  } else {
    store_unit<scalar_t, 1>(g, *sector, u);
  }
}

// Layer l's entry of the table, its units starting at block first_block.
template <typename scalar_t>
LayerStore layer_store(const at::Tensor& x, const at::Tensor& t, const at::Tensor* m,
                       int64_t first_block) {
  const bool channels_last = x.suggest_memory_format() == at::MemoryFormat::ChannelsLast;
  const int64_t inner = channels_last ? 1 : 3;
  constexpr int kVec = vec_width<scalar_t>();
  const bool vector = kVec > 1 && (m != nullptr ? vectorizable_along({&x, &t, m}, inner, kVec)
                                                : vectorizable_along({&x, &t}, inner, kVec));
  const int64_t unit = vector ? kVec : 1;
  const int64_t channels = channels_last ? x.size(1) / unit : x.size(1);
  const int64_t width = channels_last ? x.size(3) : x.size(3) / unit;
  const at::Tensor& ms = m != nullptr ? *m : x;  // strides unused without a map
  return LayerStore{x.data_ptr(), t.data_ptr(), m != nullptr ? m->data_ptr() : nullptr,
                    x.numel() / unit, channels, x.size(2), width,
                    m != nullptr ? m->size(2) / x.size(2) : 0,
                    x.stride(0), x.stride(1), x.stride(2), x.stride(3),
                    t.stride(0), t.stride(1), t.stride(3),
                    ms.stride(0), ms.stride(1), ms.stride(2), ms.stride(3),
                    first_block, channels_last, vector,
                    FastIndex4(channels, x.size(2), width, channels_last)};
}

void store_sector_rows_cuda(at::TensorList trailing, at::TensorList maps, at::TensorList inputs,
                            const at::Tensor& sector) {
  const cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const at::Tensor sector_id = sector.reshape({1});
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, inputs[0].scalar_type(),
                                  "store_sector_rows_", [&] {
    for (size_t first = 0; first < inputs.size(); first += kStoreLayersPerLaunch) {
      const int count =
          static_cast<int>(std::min<size_t>(kStoreLayersPerLaunch, inputs.size() - first));
      StoreTable table{};
      int64_t blocks = 0;
      for (int j = 0; j < count; ++j) {
        const at::Tensor* m = maps.empty() ? nullptr : &maps[first + j];
        table.layer[j] = layer_store<scalar_t>(inputs[first + j], trailing[first + j], m, blocks);
        blocks += (table.layer[j].units + kThreads - 1) / kThreads;
      }
      if (blocks == 0) continue;
      TORCH_CHECK(blocks < (int64_t(1) << 31), "store_sector_rows_: ", blocks,
                  " blocks of ", kThreads, " threads exceed one launch");
      store_sector_rows_kernel<scalar_t><<<static_cast<unsigned int>(blocks), kThreads, 0,
                                           stream>>>(table, count,
                                                     sector_id.data_ptr<int64_t>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    }
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("store_sector_rows_", with_kernel<store_sector_rows_, store_sector_rows_cuda>);
}

}  // namespace polarstream
