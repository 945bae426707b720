/*
 * cm3_thumb.h - the one instruction-count rule of the Cortex-M3 kernels (cm3_count.c for
 * shapegen build, emulator/targets/harness/cm3_pil.c for the processor in the loop), so the
 * two cannot drift apart: a Thumb-2 instruction is 32-bit when its first halfword starts
 * 0b11101, 0b11110 or 0b11111, else 16-bit. shapegen.firmware.build.native puts this header
 * next to every kernel it compiles.
 */
#ifndef CM3_THUMB_H
#define CM3_THUMB_H

#include <stdint.h>

/* Instructions in the Thumb-2 code of `size` bytes at `code`. */
static inline uint32_t cm3_thumb_count(const uint8_t *code, uint32_t size)
{
    uint32_t i = 0u, n = 0u;
    while (i + 1u < size) {
        uint16_t hw = (uint16_t)(code[i] | (code[i + 1u] << 8));
        i += ((hw >> 11) >= 0x1Du) ? 4u : 2u;
        n++;
    }
    return n;
}

#endif
