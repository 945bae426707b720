/*
 * sg_schedule_harness.c - host harness for a GENERATED hoist-length-scheduled tree: what
 * main.c does per main-loop pass (a hoist-encoder reading, sg_schedule_poll) and per tick
 * (sg_core_tick), minus the pins, over N tick-ISR invocations. Compiled with the tree only
 * when it has shaper_schedule.h (emulator/targets/psoc5lp.py).
 *
 * The encoder (sgh_sched_run's hoist_mm, fault):
 *   fault 0 (none)    a valid reading of hoist_mm before every tick (the encoder's resolution
 *                     is the caller's rounding to whole millimetres);
 *   fault 1 (stale)   one valid reading of hoist_mm taken max_age + 1 ticks before the first
 *                     tick, none after: the encoder has stopped delivering;
 *   fault 2 (invalid) a reading with the encoder's error flag before every tick.
 * The segment the first press latched is reported through *segment (0 = fallback;
 * 0xFF if no press was seen).
 */
#include <stddef.h>
#include <stdint.h>
#include <stdbool.h>
#include "shaper_core.h"
#include "shaper_table.h"
#include "shaper_schedule.h"
#include "shaper_schedule_table.h"
#include "sg_harness.h"

#define SGH_FAULT_STALE 1u
#define SGH_FAULT_INVALID 2u

int32_t sgh_sched_run(uint32_t n_invocations, uint8_t initial_inputs, uint32_t n_events,
                      const uint32_t *event_index, const uint8_t *event_inputs,
                      uint32_t hoist_mm, uint8_t fault, uint32_t max_out,
                      uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out, uint8_t *segment);

int32_t sgh_sched_run(uint32_t n_invocations, uint8_t initial_inputs, uint32_t n_events,
                      const uint32_t *event_index, const uint8_t *event_inputs,
                      uint32_t hoist_mm, uint8_t fault, uint32_t max_out,
                      uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out, uint8_t *segment)
{
    static sg_core_t core;
    static sg_schedule_t sched;
    uint8_t in = initial_inputs;
    uint32_t n;
    uint32_t e = 0u;
    sgh_edges_t log = sgh_edges(max_out, out_index, out_bits, n_out);

    *segment = 0xFFu;
    if (!sgh_events_sorted(n_events, event_index)) {
        return SGH_EVENTS_UNSORTED;
    }
    if (!sg_schedule_init(&sched, &core, &sg_default_schedule, (uint32_t)SG_DEAD_TIME_TICKS)) {
        return SGH_SCHEDULE_INVALID;
    }
    if (fault == SGH_FAULT_STALE) {
        sg_schedule_update(&sched, core.now - sg_default_schedule.max_age_ticks - 1u, hoist_mm, true);
    }
    for (n = 0u; n < n_invocations; ++n) {
        uint8_t bits;
        while (e < n_events && event_index[e] <= n) {
            in = event_inputs[e];
            ++e;
        }
        if (fault != SGH_FAULT_STALE) {
            sg_schedule_update(&sched, core.now, hoist_mm, fault != SGH_FAULT_INVALID);
        }
        (void)sg_schedule_poll(&sched, &core);
        bits = sg_core_tick_bits(&core, in);
        if ((*segment == 0xFFu) && !sg_core_idle(&core)) {
            *segment = sg_schedule_selected(&sched);
        }
        if (sgh_record(&log, n, bits) != SGH_OK) {
            return SGH_OUT_FULL;
        }
    }
    return SGH_OK;
}
