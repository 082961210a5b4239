// CPU kernel of polarstream::box_iou_bev: exact IoU / IoF of rotated BEV boxes.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include "../box_layout.h"
#include "../host/box_iou_bev.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void iou_kernel(const at::Tensor& a, const at::Tensor& b, bool aligned, bool iof, at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const scalar_t* pa = a.data_ptr<scalar_t>();
  const scalar_t* pb = b.data_ptr<scalar_t>();
  const BoxLayout la = box_layout(a), lb = box_layout(b);
  const int64_t n = a.size(0), m = b.size(0);
  scalar_t* o = out.data_ptr<scalar_t>();
  if (aligned) {
    at::parallel_for(0, n, 256, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        o[i] = static_cast<scalar_t>(geometry::overlap(load_box<acc_t>(pa, la, i),
                                                       load_box<acc_t>(pb, lb, i), iof));
      }
    });
    return;
  }
  at::parallel_for(0, n, std::max<int64_t>(1, 4096 / std::max<int64_t>(m, 1)),
                   [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      const geometry::Box<acc_t> box_a = load_box<acc_t>(pa, la, i);
      for (int64_t j = 0; j < m; ++j) {
        o[i * m + j] =
            static_cast<scalar_t>(geometry::overlap(box_a, load_box<acc_t>(pb, lb, j), iof));
      }
    }
  });
}

void iou_cpu(const at::Tensor& boxes1, const at::Tensor& boxes2, bool aligned, bool iof,
             at::Tensor& out) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, boxes1.scalar_type(), "box_iou_bev",
                                  [&] { iou_kernel<scalar_t>(boxes1, boxes2, aligned, iof, out); });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("box_iou_bev", with_kernel<box_iou_bev, iou_cpu>);
}

}  // namespace polarstream
