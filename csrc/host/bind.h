// How a backend registers an op: the op's host function (csrc/host/<op>.cpp: argument checks and
// output allocation, shared by every backend) with the backend's kernel bound to its first
// parameter. In csrc/cpu/box_iou_bev.cpp:
//
//   m.impl("box_iou_bev", with_kernel<box_iou_bev, iou_cpu>);
#pragma once

namespace polarstream {

template <auto Host, auto Kernel, typename HostType = decltype(Host)>
struct BoundKernel;

template <auto Host, auto Kernel, typename R, typename K, typename... Args>
struct BoundKernel<Host, Kernel, R (*)(K, Args...)> {
  static R call(Args... args) { return Host(Kernel, args...); }
};

// The function to register: Host(Kernel, args...) for the op's arguments args.
template <auto Host, auto Kernel>
constexpr auto with_kernel = &BoundKernel<Host, Kernel>::call;

}  // namespace polarstream
