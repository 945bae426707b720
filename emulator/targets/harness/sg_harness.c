/*
 * sg_harness.c - host harness that runs the GENERATED toggle core over N tick-ISR invocations.
 *
 * Compiled together with a rendered psoc5lp tree (shaper_core.c, shaper_table.c, ...) by
 * shapegen.firmware.hostbuild.build_host_library, with the same strict flags as the target
 * build. It does what main.c's sg_app_init() and sg_tick_isr() do, minus the pins:
 *   - sg_core_init() with the tree's sg_default_table and SG_DEAD_TIME_TICKS;
 *   - the table check main.c makes before it starts the tick interrupt (shape and CRC): a table
 *     that fails it never runs, and the harness reports why;
 *   - one sg_core_tick() per invocation, inputs changed at given invocation indices, and every
 *     change of the outputs recorded as (invocation index, output bits).
 * The Python side (emulator/psoc_target.py) maps invocation indices to real times with the
 * timer model; nothing of the controller's logic is re-implemented there.
 *
 * Input bits:  0 joy_fwd, 1 joy_rev, 2 shaped, 3 safety_ok.
 * Output bits: 0 run, 1 dir_fwd, 2 dir_rev.
 */
#include <stddef.h>
#include <stdint.h>
#include <stdbool.h>
#include "shaper_core.h"
#include "shaper_table.h"
#include "sg_harness.h"

int32_t sgh_table_check(void);
uint32_t sgh_table_info(uint32_t *tick_us, uint32_t *dead_time_ticks, uint32_t *min_safe_hold_ticks,
                        uint32_t *crc_stored, uint32_t *crc_computed, uint32_t *ticks_out,
                        uint32_t max_ticks);
int32_t sgh_run(uint32_t n_invocations, uint8_t initial_inputs, uint32_t n_events,
                const uint32_t *event_index, const uint8_t *event_inputs, uint32_t max_out,
                uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out);
int32_t sgh_run_ex(uint32_t n_invocations, uint8_t initial_inputs, uint32_t start_now,
                   uint32_t n_events, const uint32_t *event_index, const uint8_t *event_inputs,
                   uint32_t n_aborts, const uint32_t *abort_index, uint32_t max_out,
                   uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out);

sgh_edges_t sgh_edges(uint32_t max_out, uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out)
{
    sgh_edges_t log;
    log.max_out = max_out;
    log.out_index = out_index;
    log.out_bits = out_bits;
    log.n_out = n_out;
    log.prev = 0u;
    *n_out = 0u;
    return log;
}

int32_t sgh_record(sgh_edges_t *log, uint32_t n, uint8_t bits)
{
    if (bits == log->prev) {
        return SGH_OK;
    }
    if (*log->n_out >= log->max_out) {
        return SGH_OUT_FULL;
    }
    log->out_index[*log->n_out] = n;
    log->out_bits[*log->n_out] = bits;
    ++*log->n_out;
    log->prev = bits;
    return SGH_OK;
}

bool sgh_events_sorted(uint32_t n_events, const uint32_t *event_index)
{
    uint32_t n;
    for (n = 1u; n < n_events; ++n) {
        if (event_index[n] < event_index[n - 1u]) {
            return false;
        }
    }
    return true;
}

/* The check main.c makes before it starts the tick interrupt. */
int32_t sgh_table_check(void)
{
    if (!sg_table_valid(sg_default_table.toggle_ticks, sg_default_table.count)) {
        return SGH_TABLE_INVALID;
    }
    if (sg_table_crc(sg_default_table.toggle_ticks, sg_default_table.count) != sg_default_table.crc) {
        return SGH_TABLE_CRC;
    }
    return SGH_OK;
}

/* What the compiled tree holds: tick, dead time, safe hold, CRCs, and the toggle instants. */
uint32_t sgh_table_info(uint32_t *tick_us, uint32_t *dead_time_ticks, uint32_t *min_safe_hold_ticks,
                        uint32_t *crc_stored, uint32_t *crc_computed, uint32_t *ticks_out,
                        uint32_t max_ticks)
{
    uint32_t i;
    *tick_us = (uint32_t)SG_TICK_US;
    *dead_time_ticks = (uint32_t)SG_DEAD_TIME_TICKS;
    *min_safe_hold_ticks = sg_default_table.min_safe_hold_ticks;
    *crc_stored = sg_default_table.crc;
    *crc_computed = sg_table_crc(sg_default_table.toggle_ticks, sg_default_table.count);
    for (i = 0u; i < sg_default_table.count && i < max_ticks; ++i) {
        ticks_out[i] = sg_default_table.toggle_ticks[i];
    }
    return sg_default_table.count;
}

static sg_inputs_t decode_inputs(uint8_t bits)
{
    sg_inputs_t in;
    in.joy_fwd = (bits & 1u) != 0u;
    in.joy_rev = (bits & 2u) != 0u;
    in.shaped = (bits & 4u) != 0u;
    in.safety_ok = (bits & 8u) != 0u;
    return in;
}

static uint8_t encode_outputs(sg_outputs_t out)
{
    return (uint8_t)((out.run ? 1u : 0u) | (out.dir_fwd ? 2u : 0u) | (out.dir_rev ? 4u : 0u));
}

/*
 * Runs invocations 0 .. n_invocations-1. Before invocation n, every event with
 * event_index <= n has been applied (events sorted by index). Records each output change.
 */
int32_t sgh_run(uint32_t n_invocations, uint8_t initial_inputs, uint32_t n_events,
                const uint32_t *event_index, const uint8_t *event_inputs, uint32_t max_out,
                uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out)
{
    return sgh_run_ex(n_invocations, initial_inputs, 0u, n_events, event_index, event_inputs,
                      0u, NULL, max_out, out_index, out_bits, n_out);
}

/*
 * sgh_run() with the core's tick counter starting at start_now (the 2^32 wrap) and
 * sg_core_abort() just before each invocation in abort_index (sorted): what the bench
 * link's abort does on the tick after its frame was parsed.
 */
int32_t sgh_run_ex(uint32_t n_invocations, uint8_t initial_inputs, uint32_t start_now,
                   uint32_t n_events, const uint32_t *event_index, const uint8_t *event_inputs,
                   uint32_t n_aborts, const uint32_t *abort_index, uint32_t max_out,
                   uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out)
{
    uint32_t a = 0u;
    sg_core_t core;
    sg_inputs_t in;
    uint32_t n;
    uint32_t e = 0u;
    sgh_edges_t log = sgh_edges(max_out, out_index, out_bits, n_out);
    int32_t check = sgh_table_check();

    if (check != SGH_OK) {
        return check;
    }
    if (!sgh_events_sorted(n_events, event_index)) {
        return SGH_EVENTS_UNSORTED;
    }
    sg_core_init(&core, &sg_default_table, (uint32_t)SG_DEAD_TIME_TICKS);
    core.now = start_now;
    in = decode_inputs(initial_inputs);
    for (n = 0u; n < n_invocations; ++n) {
        sg_outputs_t out;
        while (e < n_events && event_index[e] <= n) {
            in = decode_inputs(event_inputs[e]);
            ++e;
        }
        while (a < n_aborts && abort_index[a] <= n) {
            if (abort_index[a] == n) {
                sg_core_abort(&core);
            }
            ++a;
        }
        out = sg_core_tick(&core, in);
        if (sgh_record(&log, n, encode_outputs(out)) != SGH_OK) {
            return SGH_OUT_FULL;
        }
    }
    return SGH_OK;
}
