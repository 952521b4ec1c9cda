/* Integrating xalign from C: load a .xam model, size and bind the arena, fill the inputs,
 * invoke, read the outputs. Usage: run_model MODEL.xam — prints each output's FNV-1a hash. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "xalign.h"

static uint8_t *read_aligned(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    *len = (size_t)ftell(f);
    fseek(f, 0, SEEK_SET);
    uint8_t *buf = aligned_alloc(16, (*len + 15) / 16 * 16);
    if (buf && fread(buf, 1, *len, f) != *len) { free(buf); buf = NULL; }
    fclose(f);
    return buf;
}

int main(int argc, char **argv) {
    if (argc != 2) { fprintf(stderr, "usage: %s MODEL.xam\n", argv[0]); return 2; }
    size_t model_len = 0;
    uint8_t *model = read_aligned(argv[1], &model_len);
    if (!model) { perror(argv[1]); return 1; }
    size_t arena_len = xalign_arena_needed(model, model_len);
    if (arena_len == 0) { fprintf(stderr, "not a valid model\n"); return 1; }
    uint8_t *arena = aligned_alloc(16, (arena_len + 15) / 16 * 16);
    void *h = NULL;
    size_t needed = 0;
    XalignStatus s = xalign_init(model, model_len, arena, arena_len, &h, &needed);
    if (s != XALIGN_STATUS_OK) { fprintf(stderr, "init: %s\n", xalign_status_message(s)); return 1; }
    XalignTensor t;
    for (uint32_t i = 0; xalign_input(h, i, &t) == XALIGN_STATUS_OK; i++)  /* a deterministic test pattern */
        for (size_t k = 0; k < t.bytes; k++) t.data[k] = (uint8_t)(k * 7 + i);
    if ((s = xalign_invoke(h)) != XALIGN_STATUS_OK) { fprintf(stderr, "invoke: %s\n", xalign_status_message(s)); return 1; }
    for (uint32_t i = 0; xalign_output(h, i, &t) == XALIGN_STATUS_OK; i++) {
        uint64_t fnv = 1469598103934665603ull;
        for (size_t k = 0; k < t.bytes; k++) fnv = (fnv ^ t.data[k]) * 1099511628211ull;
        printf("output %u: %zu bytes, scale %g, zero point %d, FNV-1a %016llx\n", i, t.bytes,
               (double)t.scale, t.zero_point, (unsigned long long)fnv);
    }
    free(arena);
    free(model);
    return 0;
}
