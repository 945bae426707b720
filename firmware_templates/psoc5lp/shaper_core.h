/*
 * shaper_core.h - portable unity-magnitude toggle core (C99, no hardware access).
 *
 * CONTRACT shared by firmware (main.c), the host emulator (emulator/) and the bench
 * link (bench_link.c). Change it only together with all three.
 *
 * The active table holds the press-transition toggle instants t_0 = 0 < t_1 < ... < t_{n-1}
 * in timer ticks (n odd: +1 -1 ... +1). The press transition p(t) flips at press + t_i;
 * the release transition r(t) flips at release + t_i. The run output is the exact
 * superposition p - r, which for a safe hold equals p XOR r and stays in {0, 1}.
 *
 * Only <stdint.h>, <stdbool.h> and this project's headers. All state lives in sg_core_t;
 * sg_core_tick() does O(1) work per call whatever the table length: the table must hold
 * distinct ticks (at most one toggle per cursor per tick), which the generator guarantees.
 * Tick arithmetic is wrap-safe: (int32_t)(a - b) < 0 means "a before b".
 */
#ifndef SHAPER_CORE_H
#define SHAPER_CORE_H

#include <stdint.h>
#include <stdbool.h>

/* A toggle table: instants relative to the transition start, strictly increasing, t[0] == 0. */
typedef struct {
    const uint32_t *toggle_ticks;
    uint16_t count;              /* odd, >= 1 */
    uint32_t min_safe_hold_ticks;/* every hold >= this keeps p - r in {0,1} (computed offline) */
    uint16_t crc;                /* CRC-16/CCITT-FALSE over count(u16 LE) + ticks(u32 LE) */
} sg_table_t;

/* Inputs sampled once per tick (already debounced by the caller). */
typedef struct {
    bool joy_fwd;     /* joystick forward pressed */
    bool joy_rev;     /* joystick reverse pressed */
    bool shaped;      /* mode input: true = shaped, false = unshaped (direct) */
    bool safety_ok;   /* safety relay closed; false = E-stop */
} sg_inputs_t;

/* Outputs for this tick. run and the direction outputs are never on in a forbidden mix:
 * dir_fwd && dir_rev is never true, and run is only true with exactly one direction on. */
typedef struct {
    bool run;
    bool dir_fwd;
    bool dir_rev;
} sg_outputs_t;

typedef enum {
    SG_IDLE = 0,       /* standstill, direction relays off */
    SG_DEAD_TIME,      /* standstill, waiting out the direction-change dead time */
    SG_PRESSED,        /* press transition running or done, joystick held */
    SG_RELEASING,      /* release transition running */
    SG_LOCKOUT         /* E-stop seen: run off until safety ok and joystick neutral */
} sg_state_t;

typedef struct {
    /* configuration */
    const sg_table_t *table;     /* active table; swap only via sg_core_set_table() */
    uint32_t dead_time_ticks;    /* direction interlock dead time after standstill */
    /* time */
    uint32_t now;                /* tick counter, wraps at 2^32 */
    /* maneuver */
    sg_state_t state;
    bool shaped_maneuver;        /* mode latched at press */
    bool dir_is_fwd;
    uint32_t press_tick;
    uint32_t release_tick;       /* effective release start (after early-release deferral) */
    uint16_t press_idx;          /* next press-transition toggle */
    uint16_t release_idx;        /* next release-transition toggle */
    bool p_bit, r_bit;           /* p(t) and r(t) */
    bool release_requested;
    uint32_t standstill_tick;    /* when the last maneuver ended (for the dead time) */
    /* learned maneuver timing (paper §4.3) */
    uint32_t learned_hold_ticks; /* 0 = nothing learned yet */
    uint16_t maneuvers_learned;
    uint32_t last_hold_ticks;
} sg_core_t;

void sg_core_init(sg_core_t *c, const sg_table_t *table, uint32_t dead_time_ticks);

/* One call per timer tick: advances the clock by one tick, then evaluates the inputs. */
sg_outputs_t sg_core_tick(sg_core_t *c, sg_inputs_t in);

/* Swap the active table; refused (returns false) unless the core is idle. */
bool sg_core_set_table(sg_core_t *c, const sg_table_t *table);

bool sg_core_idle(const sg_core_t *c);

/* Abort (bench link / HMI): run off on this call, then as an E-stop: locked out until the
 * joystick is back to neutral. */
void sg_core_abort(sg_core_t *c);

/* For an HMI / the bench link: the learned hold time, and the ticks left until the
 * operator should release (0 when not holding or nothing learned yet). */
uint32_t sg_core_learned_hold_ticks(const sg_core_t *c);
uint32_t sg_core_remaining_to_release_ticks(const sg_core_t *c);

/* Table integrity: CRC-16/CCITT-FALSE over count (u16 LE) then each instant (u32 LE). */
uint16_t sg_table_crc(const uint32_t *toggle_ticks, uint16_t count);

/* Checks a table's shape (count odd, t[0]==0, strictly increasing). */
bool sg_table_valid(const uint32_t *toggle_ticks, uint16_t count);

#endif /* SHAPER_CORE_H */
