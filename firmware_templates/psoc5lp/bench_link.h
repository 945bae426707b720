/*
 * bench_link.h - the bench serial link, controller side (protocol v1, docs/protocol.md).
 *
 * Division of work between the two execution contexts of the firmware:
 *
 *   UART RX ISR (the UART component's own)  buffers received bytes; nothing else.
 *   main loop:  bench_link_poll()           parses frames, answers, stages uploads and
 *                                           verifies them (sg_core_verify_table: shape and
 *                                           CRC, O(n)), writes the EEPROM; never touches
 *                                           the rest of the core's state.
 *   tick ISR:   bench_link_tick_inputs()    merges the bench press/release into the
 *                                           joystick inputs and executes the ONE pending
 *                                           core request (abort, commit = the O(1) swap
 *                                           sg_core_set_table, arm, ...): O(1);
 *               bench_link_tick_outputs()   appends an output edge to the trace ring: O(1).
 *
 * The main loop hands core requests to the tick ISR through a one-slot mailbox instead of
 * masking the tick interrupt (shaper_core.h: calls on the core outside the ISR need it
 * masked). A request therefore takes effect on the next tick (<= 1 tick period after its
 * frame was parsed) and the tick ISR is never delayed by communication: its bench work is
 * a fixed, table-independent number of instructions (measured in docs/bench.md).
 *
 * main.c:
 *     sg_core_init(&g_core, &sg_default_table, dead_time);
 *     bench_link_init(&g_core);                 -- before the tick interrupt starts
 *     for (;;) { bench_link_poll(&g_core); }
 *   tick ISR (inputs and outputs as the SG_IN_* / SG_OUT_* bits of shaper_core.h):
 *     in  = bench_link_tick_inputs(&g_core, in);   -- before sg_core_tick_bits()
 *     out = sg_core_tick_bits(&g_core, in);
 *     bench_link_tick_outputs(&g_core, out);       -- after
 *
 * Bench press/release are stand-ins for the joystick: the core sees joy_fwd = physical fwd
 * OR bench fwd (likewise rev). A bench press is refused while the physical joystick is
 * deflected, while disarmed and while locked out; the physical joystick always acts, and
 * a conflicting deflection is a reversal attempt, which the core resolves safely.
 *
 * Only <stdint.h>, <stdbool.h>, the PSoC component API (UART, EEPROM via project.h) and
 * this project's headers. C99.
 */
#ifndef BENCH_LINK_H
#define BENCH_LINK_H

#include <stdint.h>
#include <stdbool.h>

#include "shaper_core.h"
#include "bench_version.h"   /* rendered: BENCH_SCHEDULE in a tree with a hoist-length schedule */

#define BENCH_PROTOCOL_MAJOR 1u
#define BENCH_PROTOCOL_MINOR 2u

/* Component instance names in the PSoC Creator schematic (the API prefix). */
#ifndef BENCH_UART_INSTANCE
#define BENCH_UART_INSTANCE UART
#endif
#ifndef BENCH_EEPROM_INSTANCE
#define BENCH_EEPROM_INSTANCE EEPROM
#endif

/* Where the committed table lives in the EEPROM (a row boundary; 16-byte rows). */
#ifndef BENCH_EEPROM_ROW0
#define BENCH_EEPROM_ROW0 0u
#endif

/* Trace ring: a whole maneuver of the largest table (press and release edges plus the
 * direction relays) fits; later edges are counted as dropped, never overwrite the start. */
#ifndef BENCH_TRACE_CAPACITY
#define BENCH_TRACE_CAPACITY (2u * SG_TABLE_CAPACITY + 8u)
#endif

/* A frame whose bytes stop arriving for this many ticks is dropped (inter-byte timeout). */
#ifndef BENCH_RX_TIMEOUT_TICKS
#define BENCH_RX_TIMEOUT_TICKS 20u
#endif

/* At most this many received bytes are parsed per bench_link_poll() call, so one call
 * has a bounded duration whatever arrives. */
#ifndef BENCH_POLL_MAX_BYTES
#define BENCH_POLL_MAX_BYTES 64u
#endif

#define BENCH_MAX_BLOCK 64u

/* Flags reported by identify/status (docs/protocol.md). */
#define BENCH_FLAG_ARMED          0x01u
#define BENCH_FLAG_BENCH_FWD      0x02u
#define BENCH_FLAG_BENCH_REV      0x04u
#define BENCH_FLAG_TABLE_STORED   0x08u
#define BENCH_FLAG_STORE_CORRUPT  0x10u
#define BENCH_FLAG_TABLE_DEFAULT  0x20u
#define BENCH_FLAG_RX_OVERFLOW    0x40u

#if defined(BENCH_SCHEDULE)
#include "shaper_schedule.h"

/* A stored or uploaded schedule: at most SG_SCHEDULE_MAX_TABLES tables (the fallback
 * included) holding BENCH_SCHED_POOL instants together - what one EEPROM slot holds. */
#define BENCH_SCHED_SLOT_ROWS 64u
#define BENCH_SCHED_POOL ((BENCH_SCHED_SLOT_ROWS * 16u - 14u - 12u * SG_SCHEDULE_MAX_TABLES) / 4u)

/* Before bench_link_init(), scheduled trees: the schedule the link reports, replaces (a
 * committed schedule) and suspends (a committed single table). NULL: none (its tables did
 * not verify; the tick interrupt does not run then). */
void bench_link_attach_schedule(sg_schedule_t *schedule);
#endif

/* Once at start-up, after sg_core_init() and before the tick interrupt runs: starts the
 * UART and EEPROM, and activates the stored table if its image verifies (else the
 * compiled-in table stays active and BENCH_FLAG_STORE_CORRUPT says why). */
void bench_link_init(sg_core_t *core);

/* Main loop: parse what the UART buffered, answer, do the slow work (EEPROM). */
void bench_link_poll(sg_core_t *core);

/* Tick ISR, before sg_core_tick_bits(): physical input bits in, the core's out. O(1). */
uint8_t bench_link_tick_inputs(sg_core_t *core, uint8_t physical_bits);

/* Tick ISR, after sg_core_tick_bits(): records an output edge of the maneuver. O(1). */
void bench_link_tick_outputs(const sg_core_t *core, uint8_t out_bits);

/* Link diagnostics (for tests and an HMI). */
uint16_t bench_link_frame_errors(void);
uint8_t bench_link_flags(void);

#endif /* BENCH_LINK_H */
