// The int8 roofline of this core, measured (docs/performance.md, "Machine"): the clock from a
// chain of dependent adds, and `vpdpbusd zmm` rates in loops of the conv tile's shape.
//
//     cc -O2 -march=native benches/peers/vnni_peak.c -o target/vnni_peak && target/vnni_peak
//
// Needs AVX-512 VNNI. Prints the best of five runs per loop, in GMAC/s (64 MACs per vpdpbusd).
// The loops:
// - `same sources`: 16 accumulators, every vpdpbusd on the same two source registers;
// - `registers PxB`: P broadcast operands and B weight vectors held in registers, P·B
//   accumulators (what the tile's products would run at with free operands);
// - `tile PxB`: per dword of k, P `vpbroadcastd` loads (the pixels' patch dwords) and B 64-byte
//   weight loads from L1, P·B accumulators: the broadcast tile of kernels/conv/vnni.rs.
#include <immintrin.h>
#include <stdint.h>
#include <stdio.h>
#include <time.h>

// Rows off a 4 KiB multiple, so that the pixels' and blocks' loads do not alias in L1.
static uint8_t patch[16][4160] __attribute__((aligned(64)));
static int8_t weights[8][4160] __attribute__((aligned(64)));

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + t.tv_nsec * 1e-9;
}

static double clock_ghz(void) {
  const long n = 1000000000L;
  long x = 0;
  double t0 = now();
  for (long i = 0; i < n; i += 8) {
    __asm__ volatile(
        "add $1,%0\n add $1,%0\n add $1,%0\n add $1,%0\n"
        "add $1,%0\n add $1,%0\n add $1,%0\n add $1,%0\n"
        : "+r"(x));
  }
  return n / (now() - t0) / 1e9;
}

#define D(k) a##k = _mm512_dpbusd_epi32(a##k, x, w);
__attribute__((noinline)) static int same_sources(long n) {
  // Named accumulators: an array of them was kept in memory by GCC.
  __m512i a0 = _mm512_set1_epi32(0), a1 = a0, a2 = a0, a3 = a0, a4 = a0, a5 = a0, a6 = a0,
          a7 = a0, a8 = a0, a9 = a0, a10 = a0, a11 = a0, a12 = a0, a13 = a0, a14 = a0, a15 = a0;
  __m512i x = _mm512_set1_epi8(3), w = _mm512_set1_epi8(5);
  for (long i = 0; i < n; i++) {
    __asm__ volatile("" : "+v"(x), "+v"(w));
    D(0) D(1) D(2) D(3) D(4) D(5) D(6) D(7) D(8) D(9) D(10) D(11) D(12) D(13) D(14) D(15)
  }
  __m512i t = _mm512_add_epi32(_mm512_add_epi32(_mm512_add_epi32(a0, a1), _mm512_add_epi32(a2, a3)),
                               _mm512_add_epi32(_mm512_add_epi32(a4, a5), _mm512_add_epi32(a6, a7)));
  t = _mm512_add_epi32(t, _mm512_add_epi32(_mm512_add_epi32(_mm512_add_epi32(a8, a9), _mm512_add_epi32(a10, a11)),
                                           _mm512_add_epi32(_mm512_add_epi32(a12, a13), _mm512_add_epi32(a14, a15))));
  return _mm512_reduce_add_epi32(t);
}

// P broadcasts × B weight vectors; FROM_MEMORY selects the tile's loads or registers.
#define LOOP(NAME, P, B, FROM_MEMORY)                                              \
  __attribute__((noinline)) static int NAME(long n, int kd_n) {                    \
    __m512i acc[P][B], xr[P], wr[B];                                               \
    for (int p = 0; p < P; p++) xr[p] = _mm512_set1_epi32(p + 1);                  \
    for (int b = 0; b < B; b++) wr[b] = _mm512_set1_epi32(b + 7);                  \
    for (int p = 0; p < P; p++)                                                    \
      for (int b = 0; b < B; b++) acc[p][b] = _mm512_setzero_si512();              \
    for (long r = 0; r < n; r++) {                                                 \
      for (int kd = 0; kd < kd_n; kd++) {                                          \
        __m512i w[B];                                                              \
        _Pragma("GCC unroll 8") for (int b = 0; b < B; b++) w[b] =                 \
            FROM_MEMORY ? _mm512_load_si512((const void *)&weights[b][kd * 64])    \
                        : wr[b];                                                   \
        _Pragma("GCC unroll 16") for (int p = 0; p < P; p++) {                     \
          __m512i x = FROM_MEMORY                                                  \
                          ? _mm512_set1_epi32(*(const int *)&patch[p][kd * 4])     \
                          : xr[p];                                                 \
          _Pragma("GCC unroll 8") for (int b = 0; b < B; b++) acc[p][b] =          \
              _mm512_dpbusd_epi32(acc[p][b], x, w[b]);                             \
        }                                                                          \
      }                                                                            \
    }                                                                              \
    __m512i t = _mm512_setzero_si512();                                            \
    for (int p = 0; p < P; p++)                                                    \
      for (int b = 0; b < B; b++) t = _mm512_add_epi32(t, acc[p][b]);              \
    return _mm512_reduce_add_epi32(t);                                             \
  }

LOOP(registers_8x2, 8, 2, 0)
LOOP(tile_4x4, 4, 4, 1)
LOOP(tile_8x2, 8, 2, 1)
LOOP(tile_5x4, 5, 4, 1)
LOOP(tile_6x4, 6, 4, 1)
LOOP(tile_12x2, 12, 2, 1)

static int check;

static void report(const char *name, int (*f)(long, int), int macs_per_kd) {
  const long n = 40000;
  const int kd_n = 64;  // 16 KiB of weights per block: L1
  double best = 0;
  for (int r = 0; r < 5; r++) {
    double t0 = now();
    check += f(n, kd_n);
    double g = (double)n * kd_n * macs_per_kd * 64 / (now() - t0) / 1e9;
    if (g > best) best = g;
  }
  printf("%-16s %7.1f GMAC/s\n", name, best);
}

int main(void) {
  printf("clock (dependent adds): %.2f GHz\n", clock_ghz());
  double best = 0;
  for (int r = 0; r < 5; r++) {
    const long n = 50000000L;
    double t0 = now();
    check += same_sources(n);
    double g = (double)n * 16 * 64 / (now() - t0) / 1e9;
    if (g > best) best = g;
  }
  printf("%-16s %7.1f GMAC/s\n", "same sources", best);
  report("registers 8x2", registers_8x2, 16);
  report("tile 4x4", tile_4x4, 16);
  report("tile 8x2", tile_8x2, 16);
  report("tile 5x4", tile_5x4, 20);
  report("tile 6x4", tile_6x4, 24);
  report("tile 12x2", tile_12x2, 24);
  printf("(checksum %d)\n", check);
  return 0;
}
