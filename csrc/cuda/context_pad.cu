// CUDA kernel of polarstream::context_pad: one pass that writes every element of the padded output
// once, read from exactly one source (trailing rows, the sector, leading rows) or set to zero.
// Contiguous outputs store 16-byte vectors; channels_last outputs load and store 16-byte vectors of
// channels when C allows it.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "../host/context_pad.h"
#include "cuda_utils.cuh"
#include "vec.cuh"

namespace polarstream {
namespace {

struct PadShape {
  int64_t channels, height, width;  // of x
  int64_t pad_rows, pad_cols;
  int64_t out_height, out_width;
};

// The source row of output row `row` (0: trailing, 1: x, 2: leading) and its rows count.
template <typename scalar_t>
__device__ __forceinline__ const scalar_t* source_row(const PadShape& s, int64_t row,
                                                      const scalar_t* trailing, const scalar_t* x,
                                                      const scalar_t* leading, int64_t& src_row,
                                                      int64_t& src_rows) {
  if (row < s.pad_rows) {
    src_row = row;
    src_rows = s.pad_rows;
    return trailing;
  }
  if (row < s.pad_rows + s.height) {
    src_row = row - s.pad_rows;
    src_rows = s.height;
    return x;
  }
  src_row = row - s.pad_rows - s.height;
  src_rows = s.pad_rows;
  return leading;
}

// Contiguous layout: VEC consecutive output elements (possibly spanning rows) per thread.
template <typename scalar_t, int VEC, typename index_t>
__global__ void context_pad_nchw_kernel(PadShape s, const scalar_t* __restrict__ trailing,
                                        const scalar_t* __restrict__ x,
                                        const scalar_t* __restrict__ leading,
                                        scalar_t* __restrict__ out, index_t num_vec) {
  const index_t wp = s.out_width, hp = s.out_height;
  for (index_t v = blockIdx.x * static_cast<index_t>(blockDim.x) + threadIdx.x; v < num_vec;
       v += static_cast<index_t>(blockDim.x) * gridDim.x) {
    const index_t i = v * VEC;
    index_t col = i % wp, t = i / wp;
    index_t row = t % hp, bc = t / hp;
    Vec<scalar_t, VEC> r;
#pragma unroll
    for (int j = 0; j < VEC; ++j) {
      scalar_t value = scalar_t(0);
      if (col >= s.pad_cols && col < s.pad_cols + s.width) {
        int64_t src_row, src_rows;
        const scalar_t* src = source_row(s, row, trailing, x, leading, src_row, src_rows);
        if (src != nullptr)
          value = src[(static_cast<int64_t>(bc) * src_rows + src_row) * s.width + col - s.pad_cols];
      }
      r.v[j] = value;
      if (++col == wp) {
        col = 0;
        if (++row == hp) {
          row = 0;
          ++bc;
        }
      }
    }
    *reinterpret_cast<Vec<scalar_t, VEC>*>(out + i) = r;
  }
}

// channels_last layout: VEC consecutive channels of one cell per thread (C % VEC == 0).
template <typename scalar_t, int VEC, typename index_t>
__global__ void context_pad_nhwc_kernel(PadShape s, const scalar_t* __restrict__ trailing,
                                        const scalar_t* __restrict__ x,
                                        const scalar_t* __restrict__ leading,
                                        scalar_t* __restrict__ out, index_t num_vec) {
  using V = Vec<scalar_t, VEC>;
  const index_t c_n = s.channels, wp = s.out_width, hp = s.out_height;
  for (index_t v = blockIdx.x * static_cast<index_t>(blockDim.x) + threadIdx.x; v < num_vec;
       v += static_cast<index_t>(blockDim.x) * gridDim.x) {
    const index_t i = v * VEC;
    const index_t c = i % c_n, cell = i / c_n;
    const index_t col = cell % wp, t = cell / wp;
    const index_t row = t % hp, b = t / hp;
    V r;
#pragma unroll
    for (int j = 0; j < VEC; ++j) r.v[j] = scalar_t(0);
    if (col >= s.pad_cols && col < s.pad_cols + s.width) {
      int64_t src_row, src_rows;
      const scalar_t* src = source_row(s, row, trailing, x, leading, src_row, src_rows);
      if (src != nullptr) {
        const int64_t off =
            ((static_cast<int64_t>(b) * src_rows + src_row) * s.width + col - s.pad_cols) * c_n + c;
        r = *reinterpret_cast<const V*>(src + off);
      }
    }
    *reinterpret_cast<V*>(out + i) = r;
  }
}

template <typename scalar_t, int VEC, typename index_t>
void launch(bool channels_last, const PadShape& s, const scalar_t* trailing, const scalar_t* x,
            const scalar_t* leading, scalar_t* out, int64_t numel, cudaStream_t stream) {
  const index_t num_vec = static_cast<index_t>(numel / VEC);
  const unsigned int blocks = blocks_for(num_vec);
  if (channels_last) {
    context_pad_nhwc_kernel<scalar_t, VEC, index_t>
        <<<blocks, kThreads, 0, stream>>>(s, trailing, x, leading, out, num_vec);
  } else {
    context_pad_nchw_kernel<scalar_t, VEC, index_t>
        <<<blocks, kThreads, 0, stream>>>(s, trailing, x, leading, out, num_vec);
  }
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

void context_pad_cuda(const at::Tensor& x_in, const c10::optional<at::Tensor>& trailing_in,
                      const c10::optional<at::Tensor>& leading_in, int64_t pad_rows,
                      int64_t pad_cols, at::Tensor& out) {
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const auto fmt = x_in.suggest_memory_format();
  const bool channels_last = fmt == at::MemoryFormat::ChannelsLast;
  // Sources in the output's layout (a no-op for the usual case of matching layouts).
  const at::Tensor x = x_in.contiguous(fmt);
  const at::Tensor trailing = trailing_in.has_value() ? trailing_in->contiguous(fmt) : at::Tensor();
  const at::Tensor leading = leading_in.has_value() ? leading_in->contiguous(fmt) : at::Tensor();
  const PadShape s{x.size(1), x.size(2), x.size(3), pad_rows, pad_cols,
                   x.size(2) + 2 * pad_rows, x.size(3) + 2 * pad_cols};
  const int64_t numel = out.numel();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "context_pad", [&] {
    constexpr int kVec = vec_width<scalar_t>();
    const scalar_t* tp = trailing.defined() ? trailing.data_ptr<scalar_t>() : nullptr;
    const scalar_t* lp = leading.defined() ? leading.data_ptr<scalar_t>() : nullptr;
    const scalar_t* xp = x.data_ptr<scalar_t>();
    scalar_t* op = out.data_ptr<scalar_t>();
    constexpr int kBytes = sizeof(scalar_t) * kVec;
    const bool aligned = is_aligned(op, kBytes) && is_aligned(xp, kBytes) &&
                         (tp == nullptr || is_aligned(tp, kBytes)) &&
                         (lp == nullptr || is_aligned(lp, kBytes));
    const bool vec = channels_last ? (s.channels % kVec == 0 && aligned)
                                   : (numel % kVec == 0 && is_aligned(op, kBytes));
    const bool small = numel < (int64_t(1) << 31);
    if (vec && small) {
      launch<scalar_t, kVec, uint32_t>(channels_last, s, tp, xp, lp, op, numel, stream);
    } else if (vec) {
      launch<scalar_t, kVec, int64_t>(channels_last, s, tp, xp, lp, op, numel, stream);
    } else if (small) {
      launch<scalar_t, 1, uint32_t>(channels_last, s, tp, xp, lp, op, numel, stream);
    } else {
      launch<scalar_t, 1, int64_t>(channels_last, s, tp, xp, lp, op, numel, stream);
    }
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("context_pad", with_kernel<context_pad, context_pad_cuda>);
}

}  // namespace polarstream
