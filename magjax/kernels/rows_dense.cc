// magjax_rows_dense: y[N, out] = x[N, in] . w[in, out] + b[out] for a few rows N (a DDPM chain's slab), reading
// each weight once.
//
// GEMM libraries pack the kernel into tiles on every call, a second pass over weights a few rows use once; here
// the kernel comes packed already (``rows_dense.pack``: [ceil(out / 32), in, 32], the columns in blocks of 32,
// zero-padded, made once per sampler call), so each block is one contiguous stream. A block's 32 columns times
// up to 6 rows are 8-lane accumulators in registers (at most 12 of AVX2's 16), each weight vector multiplied by
// the rows' broadcast x; more rows run in groups of 6 over the block while it sits in L2. Blocks are handed to
// XLA's intra-op threads through the FFI thread pool; the calling thread takes blocks too, so the call never
// waits on a task that has not started.
#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <memory>
#include <thread>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

typedef float v8 __attribute__((vector_size(32)));

constexpr int kBlock = 32;  // columns per packed block
constexpr int kGroup = 6;   // rows per register block
constexpr int kAhead = 24;  // block rows prefetched ahead

inline v8 load(const float* p) {
  v8 v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

// columns c .. c + 8 * Vectors of block p ([in, 32]) for the rows x[0 .. Rows) (row stride xs) into out[r][c ..]; the
// loop over in unrolled Unrolled times with separate accumulators (more independent FMA chains when Rows * Vectors is small)
template <int Rows, int Vectors, int Unrolled>
inline void block_columns(const float* x, int64_t xs, const float* p, int c, int64_t in, float (*out)[kBlock]) {
  v8 a[Unrolled][Rows][Vectors];
#pragma GCC unroll 8
  for (int u = 0; u < Unrolled; ++u)
#pragma GCC unroll 8
    for (int r = 0; r < Rows; ++r)
#pragma GCC unroll 8
      for (int v = 0; v < Vectors; ++v) a[u][r][v] = v8{};
  int64_t i = 0;
  for (; i + Unrolled <= in; i += Unrolled) {
    if (c == 0)  // the block's next rows, ahead of use (the hardware prefetcher alone reads ~2x slower here)
#pragma GCC unroll 8
      for (int u = 0; u < Unrolled; ++u) {
        __builtin_prefetch(p + (i + u + kAhead) * kBlock, 0, 0);
        __builtin_prefetch(p + (i + u + kAhead) * kBlock + 16, 0, 0);
      }
#pragma GCC unroll 8
    for (int u = 0; u < Unrolled; ++u) {
      v8 q[Vectors];
#pragma GCC unroll 8
      for (int v = 0; v < Vectors; ++v) q[v] = load(p + (i + u) * kBlock + c + 8 * v);
#pragma GCC unroll 8
      for (int r = 0; r < Rows; ++r) {
        const float s = x[r * xs + i + u];
#pragma GCC unroll 8
        for (int v = 0; v < Vectors; ++v) a[u][r][v] += q[v] * s;
      }
    }
  }
  for (; i < in; ++i) {
#pragma GCC unroll 8
    for (int r = 0; r < Rows; ++r) {
      const float s = x[r * xs + i];
#pragma GCC unroll 8
      for (int v = 0; v < Vectors; ++v) a[0][r][v] += load(p + i * kBlock + c + 8 * v) * s;
    }
  }
#pragma GCC unroll 8
  for (int r = 0; r < Rows; ++r)
#pragma GCC unroll 8
    for (int v = 0; v < Vectors; ++v) {
      v8 t = a[0][r][v];
      for (int u = 1; u < Unrolled; ++u) t += a[u][r][v];
      std::memcpy(&out[r][c + 8 * v], &t, sizeof t);
    }
}

template <int R>
void rows(const float* x, int64_t xs, const float* p, int64_t in, float (*out)[kBlock]) {
  if constexpr (R == 1) {
    block_columns<1, 4, 2>(x, xs, p, 0, in, out);
  } else if constexpr (R <= 3) {
    block_columns<R, 4, 1>(x, xs, p, 0, in, out);
  } else {
    block_columns<R, 2, 1>(x, xs, p, 0, in, out);
    block_columns<R, 2, 1>(x, xs, p, 16, in, out);
  }
}

struct Work {
  const float *x, *w, *b;
  float* y;
  int64_t n, in, out, blocks;
  std::atomic<int64_t> next{0}, done{0};

  void block(int64_t j) const {
    const float* p = w + j * in * kBlock;
    const int64_t c0 = j * kBlock, cols = std::min<int64_t>(kBlock, out - c0);
    float tmp[kGroup][kBlock];
    for (int64_t r0 = 0; r0 < n; r0 += kGroup) {
      const float* xr = x + r0 * in;
      switch (std::min<int64_t>(kGroup, n - r0)) {
        case 1: rows<1>(xr, in, p, in, tmp); break;
        case 2: rows<2>(xr, in, p, in, tmp); break;
        case 3: rows<3>(xr, in, p, in, tmp); break;
        case 4: rows<4>(xr, in, p, in, tmp); break;
        case 5: rows<5>(xr, in, p, in, tmp); break;
        default: rows<6>(xr, in, p, in, tmp); break;
      }
      for (int64_t r = r0; r < std::min<int64_t>(n, r0 + kGroup); ++r)
        for (int64_t c = 0; c < cols; ++c) y[r * out + c0 + c] = tmp[r - r0][c] + b[c0 + c];
    }
  }

  void run() {  // take blocks until none is left
    for (int64_t j; (j = next.fetch_add(1)) < blocks;) {
      block(j);
      done.fetch_add(1, std::memory_order_release);
    }
  }
};

ffi::Error RowsDense(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> w, ffi::Buffer<ffi::F32> b,
                     ffi::ResultBuffer<ffi::F32> y) {
  const auto xd = x.dimensions(), wd = w.dimensions(), bd = b.dimensions(), yd = y->dimensions();
  if (xd.size() != 2 || wd.size() != 3 || bd.size() != 1 || yd.size() != 2 || wd[2] != kBlock)
    return ffi::Error::InvalidArgument("magjax_rows_dense: x [N, in], packed w [ceil(out / 32), in, 32], b [out] -> y [N, out]");
  const int64_t n = xd[0], in = xd[1], out = bd[0];
  if (wd[1] != in || wd[0] != (out + kBlock - 1) / kBlock || yd[0] != n || yd[1] != out)
    return ffi::Error::InvalidArgument("magjax_rows_dense: shapes do not match (x [N, in], w [ceil(out / 32), in, 32], b [out])");
  auto work = std::make_shared<Work>();
  work->x = x.typed_data();
  work->w = w.typed_data();
  work->b = b.typed_data();
  work->y = y->typed_data();
  work->n = n;
  work->in = in;
  work->out = out;
  work->blocks = wd[0];
  const int64_t helpers = std::min<int64_t>(pool.num_threads(), work->blocks - 1);
  for (int64_t i = 0; i < helpers; ++i) pool.Schedule([work] { work->run(); });
  work->run();
  while (work->done.load(std::memory_order_acquire) < work->blocks) std::this_thread::yield();
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(MagjaxRowsDense, RowsDense,
                              ffi::Ffi::Bind()
                                  .Ctx<ffi::ThreadPool>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());
