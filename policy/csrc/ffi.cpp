// The one error accessor of every kernel (see ffi.h).
#include "ffi.h"

extern "C" const char* equibench_last_error() { return equibench_error().c_str(); }
