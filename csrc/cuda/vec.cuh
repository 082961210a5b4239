// Aligned vectors for 16-byte loads and stores in the polarstream CUDA kernels.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <cstdint>

namespace polarstream {

template <typename T, int N>
struct alignas(sizeof(T) * N) Vec {
  T v[N];
};

// Elements per 16-byte vector.
template <typename T>
constexpr int vec_width() {
  return 16 / sizeof(T) > 0 ? static_cast<int>(16 / sizeof(T)) : 1;
}

inline bool is_aligned(const void* p, int bytes) {
  return reinterpret_cast<std::uintptr_t>(p) % bytes == 0;
}

// Whether every tensor can be read and written in Vec<T, width> along dimension `inner`: that
// dimension has stride 1 and a multiple of `width` elements, the strides of the other dimensions
// longer than one are multiples of `width`, and the data is aligned to the vector.
inline bool vectorizable_along(c10::ArrayRef<const at::Tensor*> tensors, int64_t inner,
                               int64_t width) {
  for (const at::Tensor* t : tensors) {
    if (t->stride(inner) != 1 || t->size(inner) % width != 0 ||
        !is_aligned(t->data_ptr(), static_cast<int>(width * t->element_size()))) {
      return false;
    }
    for (int64_t d = 0; d < t->dim(); ++d) {
      if (d != inner && t->size(d) > 1 && t->stride(d) % width != 0) return false;
    }
  }
  return true;
}

}  // namespace polarstream
