// CPU kernel of polarstream::box_iou_bev: exact IoU / IoF of rotated BEV boxes.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../box_args.h"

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

at::Tensor box_iou_bev_cpu(const at::Tensor& boxes1, const at::Tensor& boxes2, bool aligned,
                           bool iof) {
  check_boxes(boxes1, "boxes1");
  check_boxes(boxes2, "boxes2");
  check_same_device(boxes1, "boxes1", boxes2, "boxes2");
  TORCH_CHECK(boxes1.scalar_type() == boxes2.scalar_type(),
              "boxes1 and boxes2 must have the same dtype, got ", boxes1.scalar_type(), " and ",
              boxes2.scalar_type());
  TORCH_CHECK(!aligned || boxes1.size(0) == boxes2.size(0),
              "aligned=True needs as many boxes1 as boxes2, got ", boxes1.size(0), " and ",
              boxes2.size(0));
  at::Tensor out = aligned ? at::empty({boxes1.size(0)}, boxes1.options())
                           : at::empty({boxes1.size(0), boxes2.size(0)}, boxes1.options());
  if (out.numel() == 0) return out;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, boxes1.scalar_type(), "box_iou_bev",
                                  [&] { iou_kernel<scalar_t>(boxes1, boxes2, aligned, iof, out); });
  return out;
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("box_iou_bev", &box_iou_bev_cpu);
}

}  // namespace polarstream
