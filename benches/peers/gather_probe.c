// What one table look-up costs on this core (docs/performance.md, the attention goal on Zen 5):
// 2^20 random indices into i32 tables of 16 KiB (L1), 256 KiB, 820 KiB (the exponential table
// of the shipped model's 625-token attention rows) and 16 MiB, as 16-lane `vpgatherdd` and as
// scalar loads. Best of five, ns per element.
//
//     cc -O2 -march=native -fno-tree-vectorize benches/peers/gather_probe.c -o target/gather_probe
//     target/gather_probe
//
// (`-fno-tree-vectorize` keeps the scalar loop scalar.) Needs AVX-512 F.
#include <immintrin.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + t.tv_nsec * 1e-9;
}

int main(void) {
  const int m = 1 << 20, largest = 1 << 22;
  int32_t *idx = aligned_alloc(64, (size_t)m * 4);
  int32_t *out = aligned_alloc(64, (size_t)m * 4);
  int32_t *table = aligned_alloc(64, (size_t)largest * 4);
  if (!idx || !out || !table) return 1;
  for (int i = 0; i < largest; i++) table[i] = i * 7;
  const int sizes[] = {4096, 65536, 210000, largest};
  for (int s = 0; s < 4; s++) {
    const int n = sizes[s];
    srand(1);
    for (int i = 0; i < m; i++) idx[i] = rand() % n;
    double gather = 1e9, scalar = 1e9;
    for (int r = 0; r < 5; r++) {
      double t0 = now();
      for (int i = 0; i < m; i += 16) {
        __m512i at = _mm512_load_si512(idx + i);
        _mm512_store_si512(out + i, _mm512_i32gather_epi32(at, table, 4));
      }
      double t = now() - t0;
      if (t < gather) gather = t;
      t0 = now();
      for (int i = 0; i < m; i++) out[i] = table[idx[i]];
      t = now() - t0;
      if (t < scalar) scalar = t;
    }
    printf("table %8d entries (%6d KiB): gather %.2f ns/element, scalar %.2f ns/element\n", n,
           n / 256, gather / m * 1e9, scalar / m * 1e9);
  }
  printf("(checksum %d)\n", out[5]);
  return 0;
}
