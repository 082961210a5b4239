// CUDA kernel of polarstream::warped_rows: a thread takes kWarpChannelGroup channels of one
// output cell, the cell's bilinear taps computed once with the same warp_taps as on the CPU and
// each channel sampled at them (csrc/cuda/warp_sample.cuh): the trigonometry of the warp once per
// 8 channels instead of once per value, the values unchanged.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include "../host/warped_rows.h"
#include "cuda_utils.cuh"
#include "warp_sample.cuh"

namespace polarstream {
namespace {

struct WarpGeometry {
  int64_t batch, channels, height, width, rows;
  int64_t groups;          // channel groups of kWarpChannelGroup
  int64_t mb, mc, mh, mw;  // strides of prev_map
  int64_t ob, oc, oh, ow;  // strides of the output
  bool channels_last;      // decides the thread order (channel groups innermost when true)
};

template <typename scalar_t, typename acc_t>
__global__ void warped_rows_kernel(WarpGeometry g, const scalar_t* __restrict__ map,
                                   const int64_t* __restrict__ row_ids,
                                   const acc_t* __restrict__ ego, acc_t r0, acc_t dr, acc_t th0,
                                   acc_t dth, scalar_t* __restrict__ out) {
  PS_CUDA_LOOP(u, g.batch * g.groups * g.rows * g.width) {
    const Index4 idx = index4(u, g.groups, g.rows, g.width, g.channels_last);
    const int64_t b = idx.b, c0 = idx.c * kWarpChannelGroup, k = idx.row, col = idx.col;
    const acc_t* e = ego + 3 * b;
    const BilinearTaps<acc_t> tp =
        warp_taps<acc_t>(wrap_row(row_ids[k], g.height), col, g.height, g.width, r0, dr, th0,
                         dth, e[0], e[1], std::cos(e[2]), std::sin(e[2]));
    const int64_t c_end = c0 + kWarpChannelGroup < g.channels ? c0 + kWarpChannelGroup : g.channels;
    for (int64_t c = c0; c < c_end; ++c) {
      const acc_t value = tp.finite ? tap_sample(map + b * g.mb + c * g.mc, g.mh, g.mw, tp,
                                                 g.width)
                                    : acc_t(NAN);
      out[b * g.ob + c * g.oc + k * g.oh + col * g.ow] = static_cast<scalar_t>(value);
    }
  }
}

void warped_rows_cuda(const at::Tensor& prev_map, const at::Tensor& rows, const at::Tensor& ego,
                      c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                      double azimuth_offset, at::Tensor& out) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const WarpGeometry g{prev_map.size(0), prev_map.size(1), prev_map.size(2), prev_map.size(3),
                       rows.size(0), (prev_map.size(1) + kWarpChannelGroup - 1) / kWarpChannelGroup,
                       prev_map.stride(0), prev_map.stride(1), prev_map.stride(2),
                       prev_map.stride(3), out.stride(0), out.stride(1), out.stride(2),
                       out.stride(3),
                       prev_map.suggest_memory_format() == at::MemoryFormat::ChannelsLast};
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, prev_map.scalar_type(), "warped_rows", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const acc_t dr = (high[0] - low[0]) / g.width, dth = (high[1] - low[1]) / g.height;
    warped_rows_kernel<scalar_t, acc_t>
        <<<blocks_for(g.batch * g.groups * g.rows * g.width), kThreads, 0, stream>>>(
        g, prev_map.data_ptr<scalar_t>(), rows.data_ptr<int64_t>(), ego.data_ptr<acc_t>(),
        static_cast<acc_t>(low[0]), dr, static_cast<acc_t>(low[1] + azimuth_offset), dth,
        out.data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("warped_rows", with_kernel<warped_rows, warped_rows_cuda>);
}

}  // namespace polarstream
