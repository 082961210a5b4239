// CUDA kernel of polarstream::warped_rows_backward: each gradient element adds its four bilinear
// contributions to a float accumulator map with atomics (fp64 for fp64 inputs).
#include <ATen/Context.h>
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include "../host/warped_rows_backward.h"
#include "../warp_taps.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

struct GradGeometry {
  int64_t batch, channels, height, width, rows;
  int64_t gb, gc, gh, gw;  // strides of grad
};

template <typename scalar_t, typename acc_t>
__global__ void warped_rows_backward_kernel(GradGeometry g, const scalar_t* __restrict__ grad,
                                            const int64_t* __restrict__ row_ids,
                                            const acc_t* __restrict__ ego, acc_t r0, acc_t dr,
                                            acc_t th0, acc_t dth, acc_t* __restrict__ acc_map) {
  PS_CUDA_LOOP(i, g.batch * g.channels * g.rows * g.width) {
    const int64_t col = i % g.width, k = (i / g.width) % g.rows;
    const int64_t c = (i / (g.width * g.rows)) % g.channels;
    const int64_t b = i / (g.width * g.rows * g.channels);
    const acc_t* e = ego + 3 * b;
    const acc_t cy = std::cos(e[2]), sy = std::sin(e[2]);
    const BilinearTaps<acc_t> tp = warp_taps<acc_t>(wrap_row(row_ids[k], g.height), col, g.height,
                                                    g.width, r0, dr, th0, dth, e[0], e[1], cy, sy);
    if (!tp.finite) continue;
    const acc_t gv = static_cast<acc_t>(grad[b * g.gb + c * g.gc + k * g.gh + col * g.gw]);
    acc_t* plane = acc_map + (b * g.channels + c) * g.height * g.width;
    const int64_t c1 = tp.col0 + 1;
    if (tp.col0 >= 0 && tp.col0 < g.width) {
      atomicAdd(plane + tp.row0 * g.width + tp.col0, gv * (1 - tp.frow) * (1 - tp.fcol));
      atomicAdd(plane + tp.row1 * g.width + tp.col0, gv * tp.frow * (1 - tp.fcol));
    }
    if (c1 >= 0 && c1 < g.width) {
      atomicAdd(plane + tp.row0 * g.width + c1, gv * (1 - tp.frow) * tp.fcol);
      atomicAdd(plane + tp.row1 * g.width + c1, gv * tp.frow * tp.fcol);
    }
  }
}

void warped_rows_backward_cuda(const at::Tensor& grad, const at::Tensor& rows,
                               const at::Tensor& ego, c10::ArrayRef<double> low,
                               c10::ArrayRef<double> high, double azimuth_offset,
                               at::Tensor& acc_map) {
  // The atomics add in a nondeterministic order: torch.use_deterministic_algorithms(True)
  // raises here (or warns with warn_only=True); the CPU backward is deterministic.
  at::globalContext().alertNotDeterministic("polarstream::warped_rows_backward (CUDA)");
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const GradGeometry g{grad.size(0), grad.size(1), acc_map.size(2), grad.size(3), grad.size(2),
                       grad.stride(0), grad.stride(1), grad.stride(2), grad.stride(3)};
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, grad.scalar_type(), "warped_rows_backward", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const acc_t dr = (high[0] - low[0]) / g.width, dth = (high[1] - low[1]) / g.height;
    warped_rows_backward_kernel<scalar_t, acc_t><<<blocks_for(grad.numel()), kThreads, 0, stream>>>(
        g, grad.data_ptr<scalar_t>(), rows.data_ptr<int64_t>(), ego.data_ptr<acc_t>(),
        static_cast<acc_t>(low[0]), dr, static_cast<acc_t>(low[1] + azimuth_offset), dth,
        acc_map.data_ptr<acc_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("warped_rows_backward", with_kernel<warped_rows_backward, warped_rows_backward_cuda>);
}

}  // namespace polarstream
