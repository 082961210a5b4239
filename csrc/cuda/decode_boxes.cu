// CUDA kernel of polarstream::decode_boxes: one thread per candidate does the whole decoding
// (and the rotation to the output frame) that took about thirty ATen launches, in the order of
// the CPU kernel's operations (csrc/cpu/decode_boxes.cpp). Every operation is rounded to the
// maps' dtype as ATen's CUDA kernels round it (their op-math type in between: float for half
// and bfloat16), with the same libdevice functions and no contraction (--fmad=false), so that the
// results are those of the ATen sequence on the GPU. The frame is read on the device: one launch
// serves every sector of a CUDA graph.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <torch/library.h>

#include <cmath>

#include "../host/decode_boxes.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
struct MapAt {  // one map of the sample: data + c * sc + row * sh + col * sw
  const scalar_t* data;
  int64_t sc, sh, sw;

  __device__ at::opmath_type<scalar_t> operator()(int c, int64_t row, int64_t col) const {
    return static_cast<at::opmath_type<scalar_t>>(data[c * sc + row * sh + col * sw]);
  }
};

template <typename scalar_t>
MapAt<scalar_t> map_at(const at::Tensor& map, int64_t sample) {
  return {map.data_ptr<scalar_t>() + sample * map.stride(0), map.stride(1), map.stride(2),
          map.stride(3)};
}

template <typename scalar_t>
struct Maps {
  MapAt<scalar_t> offset, height, size, rotation, velocity;
};

// An op-math value rounded to the maps' dtype, as an ATen kernel stores its result.
template <typename scalar_t>
__device__ __forceinline__ at::opmath_type<scalar_t> rounded(at::opmath_type<scalar_t> v) {
  return static_cast<at::opmath_type<scalar_t>>(static_cast<scalar_t>(v));
}

// torch.remainder of floating values (ATen's CUDA remainder); both operands in the maps' dtype.
template <typename acc_t>
__device__ __forceinline__ acc_t remainder_of(acc_t a, acc_t b) {
  acc_t mod = ::fmod(a, b);
  if (mod != acc_t(0) && ((b < acc_t(0)) != (mod < acc_t(0)))) mod += b;
  return mod;
}

// (yaw + pi) mod 2 pi - pi: the scalars of an add in op math, that of remainder in the dtype.
template <typename scalar_t>
__device__ __forceinline__ at::opmath_type<scalar_t> wrapped_yaw(at::opmath_type<scalar_t> yaw) {
  using acc_t = at::opmath_type<scalar_t>;
  const acc_t pi = static_cast<acc_t>(M_PI);
  const acc_t two_pi = static_cast<acc_t>(static_cast<scalar_t>(2 * M_PI));
  const acc_t shifted = rounded<scalar_t>(yaw + pi);
  return rounded<scalar_t>(rounded<scalar_t>(remainder_of(shifted, two_pi)) - pi);
}

template <typename scalar_t>
struct Rotated {
  at::opmath_type<scalar_t> x, y;
};

// (cos x - sin y, sin x + cos y), each product and sum rounded.
template <typename scalar_t>
__device__ __forceinline__ Rotated<scalar_t> rotated(at::opmath_type<scalar_t> x,
                                                     at::opmath_type<scalar_t> y,
                                                     at::opmath_type<scalar_t> cos,
                                                     at::opmath_type<scalar_t> sin) {
  return {rounded<scalar_t>(rounded<scalar_t>(cos * x) - rounded<scalar_t>(sin * y)),
          rounded<scalar_t>(rounded<scalar_t>(sin * x) + rounded<scalar_t>(cos * y))};
}

template <typename scalar_t>
__global__ void decode_boxes_kernel(const int64_t* __restrict__ flat, int64_t count,
                                    int64_t cells, int64_t width, int64_t last_flat,
                                    Maps<scalar_t> maps, const double* __restrict__ centres,
                                    bool rotation_invariant, const double* __restrict__ frame,
                                    scalar_t* __restrict__ boxes,
                                    scalar_t* __restrict__ velocities,
                                    int64_t* __restrict__ labels) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= count) return;
  const int64_t q = min(max(flat[i], int64_t(0)), last_flat);
  const int64_t cell = q % cells, row = cell / width, col = cell % width;
  const acc_t cx = rounded<scalar_t>(
      static_cast<acc_t>(static_cast<scalar_t>(centres[2 * cell])) + maps.offset(0, row, col));
  const acc_t cy = rounded<scalar_t>(
      static_cast<acc_t>(static_cast<scalar_t>(centres[2 * cell + 1])) + maps.offset(1, row, col));
  acc_t yaw = rounded<scalar_t>(::atan2(maps.rotation(0, row, col), maps.rotation(1, row, col)));
  acc_t vx = maps.velocity(0, row, col), vy = maps.velocity(1, row, col);
  if (rotation_invariant) {
    const acc_t azimuth = rounded<scalar_t>(::atan2(cy, cx));
    yaw = rounded<scalar_t>(yaw + azimuth);
    const Rotated<scalar_t> v = rotated<scalar_t>(vx, vy, rounded<scalar_t>(::cos(azimuth)),
                                                  rounded<scalar_t>(::sin(azimuth)));
    vx = v.x;
    vy = v.y;
  }
  yaw = wrapped_yaw<scalar_t>(yaw);
  const acc_t max_log = static_cast<acc_t>(6.0);
  acc_t dims[3];
#pragma unroll
  for (int d = 0; d < 3; ++d) {  // exp(clamp(log size, max=6)); NaN stays NaN
    const acc_t s = maps.size(d, row, col);
    dims[d] = rounded<scalar_t>(::exp(::isnan(s) ? s : (s < max_log ? s : max_log)));
  }
  acc_t x = cx, y = cy;
  if (frame != nullptr) {  // the frame's values in the dtype, as Detections.rotated_by reads them
    const acc_t cos = static_cast<acc_t>(static_cast<scalar_t>(frame[0]));
    const acc_t sin = static_cast<acc_t>(static_cast<scalar_t>(frame[1]));
    const acc_t angle = static_cast<acc_t>(static_cast<scalar_t>(frame[2]));
    const Rotated<scalar_t> centre = rotated<scalar_t>(x, y, cos, sin);
    x = centre.x;
    y = centre.y;
    yaw = wrapped_yaw<scalar_t>(rounded<scalar_t>(yaw + angle));
    const Rotated<scalar_t> v = rotated<scalar_t>(vx, vy, cos, sin);
    vx = v.x;
    vy = v.y;
  }
  scalar_t* box = boxes + 7 * i;
  box[0] = static_cast<scalar_t>(x);
  box[1] = static_cast<scalar_t>(y);
  box[2] = static_cast<scalar_t>(maps.height(0, row, col));
  box[3] = static_cast<scalar_t>(dims[1]);
  box[4] = static_cast<scalar_t>(dims[0]);
  box[5] = static_cast<scalar_t>(dims[2]);
  box[6] = static_cast<scalar_t>(yaw);
  velocities[2 * i] = static_cast<scalar_t>(vx);
  velocities[2 * i + 1] = static_cast<scalar_t>(vy);
  labels[i] = q / cells;
}

void decode_boxes_cuda(const at::Tensor& flat, const DecodeMaps& maps, const at::Tensor& centres,
                       int64_t sample, int64_t num_classes, bool rotation_invariant,
                       const at::Tensor& frame, at::Tensor& boxes, at::Tensor& velocities,
                       at::Tensor& labels) {
  const int64_t count = flat.size(0), width = maps.offset.size(3);
  const int64_t cells = maps.offset.size(2) * width;
  const at::Tensor candidates = flat.contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, maps.offset.scalar_type(),
                                  "decode_boxes", [&] {
    const Maps<scalar_t> m{map_at<scalar_t>(maps.offset, sample),
                           map_at<scalar_t>(maps.height, sample),
                           map_at<scalar_t>(maps.size, sample),
                           map_at<scalar_t>(maps.rotation, sample),
                           map_at<scalar_t>(maps.velocity, sample)};
    decode_boxes_kernel<scalar_t><<<blocks_for(count), kThreads, 0,
                                    c10::cuda::getCurrentCUDAStream()>>>(
        candidates.data_ptr<int64_t>(), count, cells, width, num_classes * cells - 1, m,
        centres.data_ptr<double>(), rotation_invariant,
        frame.defined() ? frame.data_ptr<double>() : nullptr, boxes.data_ptr<scalar_t>(),
        velocities.data_ptr<scalar_t>(), labels.data_ptr<int64_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("decode_boxes", with_kernel<decode_boxes, decode_boxes_cuda>);
}

}  // namespace polarstream
