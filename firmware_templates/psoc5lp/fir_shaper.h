/*
 * fir_shaper.h - the conventional implementation, for comparison: the shaper evaluated
 * online as an FIR convolution at every tick,
 *
 *     y[k] = sum_i A_i u[k - t_i]        (i = 0 .. n-1)
 *
 * with u the joystick command (0/1) and a history buffer of u over the last
 * 2^SG_FIR_HISTORY_LOG2 ticks (bit-packed). O(n) work per tick, against the toggle core's
 * O(1). Same command as shaper_core.c for every safe hold; for an early release the
 * convolution leaves {0,1} (y = -1 asks for reverse motion), which the toggle core avoids
 * by deferring the release. C99, <stdint.h>/<stdbool.h> only.
 */
#ifndef FIR_SHAPER_H
#define FIR_SHAPER_H

#include <stdint.h>
#include <stdbool.h>

/* Incomplete here: the history's size is the table's (SG_FIR_HISTORY_LOG2), so the structure
 * and its one instance g_fir are defined in fir_shaper.c, and a file that only calls the FIR
 * (main.c, the measurement harness) does not depend on shaper_table.h. */
typedef struct fir_shaper fir_shaper_t;
extern fir_shaper_t g_fir;

void fir_shaper_init(fir_shaper_t *f);

/* One call per tick: stores u[k] and returns y[k] (in {-1, 0, 1} for a UM table). */
int32_t fir_shaper_tick(fir_shaper_t *f, bool u);

#endif /* FIR_SHAPER_H */
