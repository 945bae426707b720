/* fir_shaper.c - online FIR convolution of the joystick command (see fir_shaper.h). */
#include "fir_shaper.h"
#include "shaper_table.h"

#define SG_FIR_HISTORY_TICKS (1ul << SG_FIR_HISTORY_LOG2)
#define SG_FIR_HISTORY_BYTES (SG_FIR_HISTORY_TICKS / 8u)
#define SG_FIR_MASK ((uint32_t)(SG_FIR_HISTORY_TICKS - 1u))

static const uint32_t fir_delays[SG_TABLE_COUNT] = SG_TABLE_TICKS_INIT;
static const int8_t fir_amplitudes[SG_TABLE_COUNT] = SG_TABLE_AMPLITUDES_INIT;

struct fir_shaper {
    uint8_t history[SG_FIR_HISTORY_BYTES]; /* u[k] at bit (k mod 2^LOG2) */
    uint32_t k;                            /* tick counter, wraps at 2^32 */
};

/* Unreferenced (and dropped by --gc-sections) unless the FIR comparison is built. */
fir_shaper_t g_fir;

void fir_shaper_init(fir_shaper_t *f)
{
    uint32_t i;
    for (i = 0u; i < SG_FIR_HISTORY_BYTES; i++) {
        f->history[i] = 0u;
    }
    f->k = 0u;
}

int32_t fir_shaper_tick(fir_shaper_t *f, bool u)
{
    const uint32_t k = ++f->k;
    const uint32_t slot = k & SG_FIR_MASK;
    const uint8_t bit = (uint8_t)(1u << (slot & 7u));
    int32_t y = 0;
    uint32_t i;

    if (u) {
        f->history[slot >> 3] |= bit;
    } else {
        f->history[slot >> 3] &= (uint8_t)~bit;
    }
    for (i = 0u; i < SG_TABLE_COUNT; i++) {
        const uint32_t j = (k - fir_delays[i]) & SG_FIR_MASK;
        if ((f->history[j >> 3] & (1u << (j & 7u))) != 0u) {
            y += fir_amplitudes[i];
        }
    }
    return y;
}
