// How the kernels' entry points hand results and errors to Rust (`nets::fused`).
#pragma once
#include <exception>
#include <string>

// The message of this thread's last failed call (read by `equibench_last_error`).
inline std::string& equibench_error() {
  thread_local std::string message;
  return message;
}

// Runs `make` and returns its result on the heap, owned by the caller from then on,
// or null with the exception's message kept: no C++ exception crosses into Rust.
template <typename F>
auto* guarded(F make) {
  using Result = decltype(make());
  try {
    return new Result(make());
  } catch (const std::exception& e) {
    equibench_error() = e.what();
    return static_cast<Result*>(nullptr);
  }
}
