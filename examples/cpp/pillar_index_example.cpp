// Calls polarstream::pillar_index and polarstream::segment_max through the dispatcher from C++,
// as a libtorch application would, and checks the results. Exit code 0 on success.
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/torch.h>

#include <iostream>

int main() {
  // Four points: two share a pillar, one is out of range, one sits alone.
  const torch::Tensor points = torch::tensor({{10.0f, 0.5f, 0.0f},
                                              {10.0f, 0.51f, 0.5f},
                                              {80.0f, 0.0f, 0.0f},
                                              {-5.0f, 5.0f, 0.0f}});
  const std::vector<double> low{0.3, -3.1488, -5.0}, high{50.476, 3.1488, 3.0};
  const std::vector<int64_t> shape{512, 512};

  auto pillar_index =
      c10::Dispatcher::singleton()
          .findSchemaOrThrow("polarstream::pillar_index", "")
          .typed<std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>(
              const at::Tensor&, const std::optional<at::Tensor>&, bool, c10::ArrayRef<double>,
              c10::ArrayRef<double>, c10::IntArrayRef, double)>();
  const auto [coords, inverse, counts, order, offsets] =
      pillar_index.call(points, std::nullopt, true, low, high, shape, 0.0);

  auto segment_max = c10::Dispatcher::singleton()
                         .findSchemaOrThrow("polarstream::segment_max", "")
                         .typed<std::tuple<at::Tensor, at::Tensor>(
                             const at::Tensor&, const at::Tensor&, const at::Tensor&, bool)>();
  // check = true: the segments are validated first (check = false skips that, for segments
  // that are well formed by construction, such as pillar_index's)
  const auto [pooled, argmax] = segment_max.call(points, order, offsets, true);

  std::cout << "coords (batch, azimuth row, range col):\n" << coords << "\ninverse: " << inverse
            << "\npillar max of (x, y, z):\n" << pooled << std::endl;
  const bool ok = coords.size(0) == 2 && inverse[0].item<int64_t>() == inverse[1].item<int64_t>() &&
                  inverse[2].item<int64_t>() == -1 && counts.sum().item<int64_t>() == 3 &&
                  argmax.max().item<int64_t>() <= 3;
  std::cout << (ok ? "ok" : "FAILED") << std::endl;
  return ok ? 0 : 1;
}
