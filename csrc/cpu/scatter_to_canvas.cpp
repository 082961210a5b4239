// CPU kernel of polarstream::scatter_to_canvas: pillar features -> dense [B, C, H, W] canvas.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include "../canvas.h"
#include "../host/scatter_to_canvas.h"

namespace polarstream {

namespace {

template <typename scalar_t>
void scatter_kernel(const at::Tensor& feats, const at::Tensor& coords, at::Tensor& canvas) {
  const int64_t m = feats.size(0);
  const int64_t c = feats.size(1);
  const scalar_t* f = feats.data_ptr<scalar_t>();
  const int32_t* crd = coords.data_ptr<int32_t>();
  // Strides make one loop serve contiguous and channels_last canvases.
  const int64_t sb = canvas.stride(0), sc = canvas.stride(1), sh = canvas.stride(2),
                sw = canvas.stride(3);
  const int64_t batch = canvas.size(0), height = canvas.size(2), width = canvas.size(3);
  scalar_t* out = canvas.data_ptr<scalar_t>();
  at::parallel_for(0, m, 512, [&](int64_t begin, int64_t end) {
    for (int64_t p = begin; p < end; ++p) {
      const int32_t* q = crd + 3 * p;
      if (!cell_inside(q, batch, height, width)) continue;
      scalar_t* cell = out + q[0] * sb + q[1] * sh + q[2] * sw;
      for (int64_t k = 0; k < c; ++k) cell[k * sc] = f[p * c + k];
    }
  });
}

void scatter_to_canvas_cpu(const at::Tensor& feats, const at::Tensor& coords,
                           at::Tensor& canvas) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, feats.scalar_type(),
                                  "scatter_to_canvas",
                                  [&] { scatter_kernel<scalar_t>(feats, coords, canvas); });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("scatter_to_canvas", with_kernel<scatter_to_canvas, scatter_to_canvas_cpu>);
}

}  // namespace polarstream
