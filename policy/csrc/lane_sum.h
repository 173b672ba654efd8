// Sums over a run of elements in kLanes interleaved partial sums, added up at the end
// (point_mlp.cpp, group_norm_mish.cpp): a loop the compiler vectorises, where one
// running sum is a chain of dependent additions it may not reorder; the order of the
// additions is fixed by the run's length alone. Keep selects out of `term`: GCC 12 at
// -O3 with AVX2 miscompiles one there (apply a mask in a loop of its own first).
#pragma once
#include <cstdint>

namespace equibench_lanes {

constexpr int64_t kLanes = 16;

template <typename T, typename F>
__attribute__((always_inline)) inline T lane_sum(int64_t M, F term) {
  T acc[kLanes] = {};
  int64_t i = 0;
  for (; i + kLanes <= M; i += kLanes)
    for (int64_t j = 0; j < kLanes; ++j) acc[j] += term(i + j);
  for (int64_t j = 0; i < M; ++i, ++j) acc[j] += term(i);
  T s = 0;
  for (int64_t j = 0; j < kLanes; ++j) s += acc[j];
  return s;
}

}  // namespace equibench_lanes
