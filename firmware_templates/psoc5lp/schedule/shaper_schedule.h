/*
 * shaper_schedule.h - hoist-length scheduling of the toggle core (issue 15): one table per
 * hoisting-length segment plus the full-envelope table as the fallback.
 *
 * Where the work happens (the tick handler stays sg_core_tick_bits(), unchanged: O(1) and
 * exactly as cheap as an unscheduled tick):
 *  - main loop, each reading: sg_schedule_update() takes the hoist-encoder reading
 *    (millimetres, a valid flag, the core tick it was taken on) and finds its segment (a
 *    search over the boundaries: the main loop can afford it). An invalid reading, or one
 *    outside the envelope [bounds_mm[0], bounds_mm[n]], selects the fallback.
 *  - main loop, every pass: sg_schedule_poll() selects the reading's table, or the fallback
 *    when the reading is older than max_age_ticks (the encoder stopped delivering), and,
 *    only while the core is at a standstill (sg_core_idle), installs it in the core: four
 *    precomputed words, O(1). The caller masks the tick interrupt around the call (main.c),
 *    so the standstill check and the install are one step for the ISR: a press always starts
 *    with the table installed on its tick, and the table is never switched while a maneuver
 *    (press transition, hold, release transition) runs - the segment is latched at the press
 *    until the standstill.
 *
 * Every table is verified (sg_table_verify) once at start-up by sg_schedule_init(); the tick
 * only switches among verified tables by copying four precomputed words into the core (the
 * same fields sg_core_set_table() sets), so no tick recomputes a CRC.
 *
 * Segment i (1..n) covers bounds_mm[i-1] <= l < bounds_mm[i]; the last one includes
 * bounds_mm[n]. Index 0 is the fallback.
 *
 * A reading is therefore used at most max_age_ticks plus one main-loop pass after it was
 * taken. The learned hold (paper sec. 4.3) is kept across segment switches: it describes the
 * operator's move, not the table. A single table committed over the bench link while
 * scheduled suspends the schedule (the upload stays active; sg_schedule_selected() reports
 * SG_SCHEDULE_SUSPENDED) until a schedule is committed or the next start-up.
 *
 * A whole schedule committed over the bench link replaces the configuration in two steps, so
 * that the core never runs a table of a half-replaced schedule: sg_schedule_stage() (main
 * loop) verifies every table of the new configuration and precomputes its images into the
 * spare bank; the next sg_schedule_poll() adopts it - only at a standstill, in the same
 * masked step that installs its selected table - or refuses it (a maneuver runs). The bank
 * flip is O(1); the old configuration's tables are unreferenced from then on.
 */
#ifndef SHAPER_SCHEDULE_H
#define SHAPER_SCHEDULE_H

#include <stdint.h>
#include <stdbool.h>
#include "shaper_core.h"

/* Tables a schedule holds: the fallback plus at most this many - 1 segments. */
#define SG_SCHEDULE_MAX_TABLES 16u

/* What a table switch writes into the core: the fields sg_core_set_table() would copy from
 * the table, precomputed at start-up. */
typedef struct {
    const uint32_t *ticks;
    const uint32_t *ticks_end;
    uint32_t min_safe_hold_ticks;
    uint32_t first_gap_ticks;
    const sg_table_t *table;
    uint8_t index;               /* 0 = fallback, 1..n = segment */
} sg_schedule_image_t;

/* The generated schedule (shaper_schedule_table.c). */
typedef struct {
    const sg_table_t *const *tables;   /* [0] fallback, [1..segments] */
    const uint32_t *bounds_mm;         /* segments + 1 increasing boundaries */
    uint8_t segments;
    uint32_t max_age_ticks;            /* a reading older than this selects the fallback */
} sg_schedule_config_t;

#define SG_SCHEDULE_SUSPENDED 0xFFu

/* sg_schedule_stage_state(): what became of the last sg_schedule_stage(). */
#define SG_STAGE_NONE     0u
#define SG_STAGE_PENDING  1u   /* waiting for the next sg_schedule_poll() */
#define SG_STAGE_ADOPTED  2u   /* in use; its selected table is installed in the core */
#define SG_STAGE_REFUSED  3u   /* a maneuver ran at that poll: the old schedule stays */

typedef struct {
    sg_schedule_image_t images[2][SG_SCHEDULE_MAX_TABLES];   /* [bank]: cfg's, the spare */
    const sg_schedule_config_t *cfg;
    const sg_schedule_config_t *staged_cfg;
    uint8_t bank;
    uint8_t stage;                         /* SG_STAGE_* */
    uint32_t max_age_ticks;
    /* the last reading */
    const sg_schedule_image_t *wanted;    /* its table */
    uint32_t reading_tick;                /* core tick it was taken on */
    uint32_t hoist_mm;
    bool hoist_valid;
    /* what the core runs (moving) or the next press latches (standstill) */
    const sg_schedule_image_t *active;
    bool suspended;                       /* a bench-link upload replaced the table */
} sg_schedule_t;

/* Start-up, before the tick interrupt: verifies every table, initialises the core with the
 * fallback (dead time as sg_core_init). False if a table does not verify or the configuration
 * is malformed (then the tick interrupt must not start). Until the first reading arrives the
 * fallback is used. */
bool sg_schedule_init(sg_schedule_t *s, sg_core_t *c, const sg_schedule_config_t *cfg,
                      uint32_t dead_time_ticks);

/* Main loop: one hoist-encoder reading taken on core tick now. */
void sg_schedule_update(sg_schedule_t *s, uint32_t now, uint32_t hoist_mm, bool valid);

/* The segment a reading of hoist_mm selects (0 = fallback), without posting it. */
uint8_t sg_schedule_segment_of(const sg_schedule_t *s, uint32_t hoist_mm, bool valid);

/* Main loop, every pass, tick interrupt masked: install the selected table if the core is at
 * a standstill. O(1). Returns sg_schedule_selected(). */
uint8_t sg_schedule_poll(sg_schedule_t *s, sg_core_t *c);

/* The segment the running maneuver latched, or (standstill) the one a press takes now:
 * 0 = fallback, 1..n; SG_SCHEDULE_SUSPENDED after a bench-link upload. */
uint8_t sg_schedule_selected(const sg_schedule_t *s);

/* Main loop: verify a replacement configuration (every table with sg_table_verify, the
 * boundaries increasing; O(sum of count^2)) and precompute its images in the spare bank; the
 * next sg_schedule_poll() adopts it at a standstill or refuses it. False (and nothing staged)
 * if it does not verify. The configuration and its tables must stay unchanged while staged
 * or in use. */
bool sg_schedule_stage(sg_schedule_t *s, const sg_schedule_config_t *cfg);

/* SG_STAGE_*; a final state (ADOPTED, REFUSED) is reported once, then reads NONE. */
uint8_t sg_schedule_stage_state(sg_schedule_t *s);

/* The configuration in use (compiled-in or adopted). */
const sg_schedule_config_t *sg_schedule_config(const sg_schedule_t *s);

/* The last reading: millimetres, the encoder's valid flag, and whether it is fresh (no older
 * than max_age_ticks at core tick now). */
uint32_t sg_schedule_hoist_mm(const sg_schedule_t *s);
bool sg_schedule_hoist_valid(const sg_schedule_t *s);
bool sg_schedule_hoist_fresh(const sg_schedule_t *s, uint32_t now);

/* sizeof(sg_schedule_t), for ctypes users. */
uint32_t sg_schedule_sizeof(void);

#endif /* SHAPER_SCHEDULE_H */
