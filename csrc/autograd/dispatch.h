// Dispatcher calls shared by the C++ autograd kernels: an op's typed handle, and a call of it
// below the Autograd key (the forward of an autograd kernel runs the backends' kernels).
#pragma once

#include <ATen/core/LegacyTypeDispatch.h>
#include <ATen/core/dispatch/Dispatcher.h>

#include <utility>

namespace polarstream {

// The handle of op `name` (e.g. "polarstream::context_pad") with the C++ signature Signature.
template <typename Signature>
c10::TypedOperatorHandle<Signature> op_handle(const char* name) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(name, "").typed<Signature>();
}

// op(args...) on the kernels below the Autograd key.
template <typename Signature, typename... Args>
decltype(auto) call_below_autograd(const c10::TypedOperatorHandle<Signature>& op, Args&&... args) {
  const at::AutoDispatchBelowADInplaceOrView guard;
  return op.call(std::forward<Args>(args)...);
}

}  // namespace polarstream
