/*
 * shaper_core.c - the unity-magnitude toggle core: the operator's press/release
 * superposition executed as timed toggles, no convolution (paper sec. 3, 4.3, 5).
 * Semantics: see shaper_core.h. C99, <stdint.h>/<stdbool.h> only, no globals.
 */
#include "shaper_core.h"

/* "at" has been reached: wrap-safe, valid while |now - at| < 2^31 ticks. */
static bool sg_due(uint32_t now, uint32_t at)
{
    return (int32_t)(now - at) >= 0;
}

static bool sg_moving(const sg_core_t *c)
{
    return (c->state == SG_PRESSED) || (c->state == SG_RELEASING);
}

sg_outputs_t sg_core_outputs(const sg_core_t *c)
{
    sg_outputs_t out = { false, false, false };
    if (sg_moving(c)) {
        out.run = (c->p_bit != c->r_bit);   /* p XOR r == p - r in the safe region */
        out.dir_fwd = c->dir_is_fwd;
        out.dir_rev = !c->dir_is_fwd;
    }
    return out;
}

/* Every direction output off at once; the next start needs safety ok + joystick neutral. */
static void sg_lockout(sg_core_t *c)
{
    c->state = SG_LOCKOUT;
    c->p_bit = false;
    c->r_bit = false;
    c->release_requested = false;
}

/* Running mean of the first SG_LEARN_WINDOW holds, then L += (h - L) / SG_LEARN_WINDOW. */
static void sg_learn(sg_core_t *c, uint32_t hold_ticks)
{
    int32_t weight;
    c->last_hold_ticks = hold_ticks;
    if (c->maneuvers_learned < UINT16_MAX) {
        c->maneuvers_learned++;
    }
    weight = (c->maneuvers_learned < SG_LEARN_WINDOW) ? (int32_t)c->maneuvers_learned
                                                      : (int32_t)SG_LEARN_WINDOW;
    c->learned_hold_ticks += (uint32_t)((int32_t)(hold_ticks - c->learned_hold_ticks) / weight);
}

/* The maneuver is over: relays open on this tick, dead time starts. */
static void sg_standstill(sg_core_t *c, uint32_t now)
{
    c->state = SG_DEAD_TIME;
    c->standstill_tick = now;
    if (c->shaped_maneuver) {
        sg_learn(c, c->release_tick - c->press_tick);
    }
}

static void sg_start_press(sg_core_t *c, uint32_t now, bool fwd, bool shaped)
{
    c->state = SG_PRESSED;
    c->dir_is_fwd = fwd;
    c->shaped_maneuver = shaped;
    c->press_tick = now;
    c->release_tick = now;
    c->press_idx = 0u;
    c->release_idx = 0u;
    c->p_bit = !shaped;        /* shaped: t_0 = 0 flips p on this tick below */
    c->r_bit = false;
    c->release_requested = false;
}

static void sg_request_release(sg_core_t *c, uint32_t now)
{
    c->release_requested = true;
    if (!c->shaped_maneuver) {
        c->r_bit = true;       /* unshaped: run follows the joystick */
        sg_standstill(c, now);
        return;
    }
    c->state = SG_RELEASING;
    /* Early release: defer it to the shortest hold that keeps p - r in {0,1}. */
    if ((uint32_t)(now - c->press_tick) < c->table->min_safe_hold_ticks) {
        c->release_tick = c->press_tick + c->table->min_safe_hold_ticks;
    } else {
        c->release_tick = now;
    }
}

sg_outputs_t sg_core_tick(sg_core_t *c, sg_inputs_t in)
{
    const bool fwd = in.joy_fwd && !in.joy_rev;   /* both pressed = neutral (fail safe) */
    const bool rev = in.joy_rev && !in.joy_fwd;
    const uint32_t now = ++c->now;
    const sg_table_t *table = c->table;

    if (!in.safety_ok) {
        sg_lockout(c);
        return sg_core_outputs(c);
    }

    switch (c->state) {
    case SG_LOCKOUT:
        if (!fwd && !rev) {
            c->state = SG_DEAD_TIME;
            c->standstill_tick = now;
        }
        return sg_core_outputs(c);
    case SG_DEAD_TIME:
        if ((uint32_t)(now - c->standstill_tick) >= c->dead_time_ticks) {
            c->state = SG_IDLE;
        } else if (fwd != c->dir_is_fwd) {
            return sg_core_outputs(c);   /* a reversal waits out the dead time */
        } else {
            /* same direction as the last maneuver: no interlock needed */
        }
        /* fall through */
    case SG_IDLE:
        if (!fwd && !rev) {
            return sg_core_outputs(c);
        }
        sg_start_press(c, now, fwd, in.shaped);
        break;
    case SG_PRESSED:
        if (!(c->dir_is_fwd ? fwd : rev)) {
            sg_request_release(c, now);
        }
        break;
    case SG_RELEASING:
    default:
        break;
    }

    if (c->shaped_maneuver && sg_moving(c)) {
        /* At most one toggle per cursor per tick: the instants are distinct ticks. */
        if ((c->press_idx < table->count)
            && sg_due(now, c->press_tick + table->toggle_ticks[c->press_idx])) {
            c->p_bit = !c->p_bit;
            c->press_idx++;
        }
        if ((c->state == SG_RELEASING)
            && sg_due(now, c->release_tick + table->toggle_ticks[c->release_idx])) {
            c->r_bit = !c->r_bit;
            c->release_idx++;
            if (c->release_idx >= table->count) {
                sg_standstill(c, now);
            }
        }
    }
    return sg_core_outputs(c);
}

void sg_core_init(sg_core_t *c, const sg_table_t *table, uint32_t dead_time_ticks)
{
    c->table = table;
    c->dead_time_ticks = dead_time_ticks;
    c->now = 0u;
    c->state = SG_IDLE;
    c->shaped_maneuver = true;
    c->dir_is_fwd = true;
    c->press_tick = 0u;
    c->release_tick = 0u;
    c->press_idx = 0u;
    c->release_idx = 0u;
    c->p_bit = false;
    c->r_bit = false;
    c->release_requested = false;
    c->standstill_tick = 0u;
    c->learned_hold_ticks = 0u;
    c->maneuvers_learned = 0u;
    c->last_hold_ticks = 0u;
}

bool sg_core_idle(const sg_core_t *c)
{
    return !sg_moving(c);
}

bool sg_core_set_table(sg_core_t *c, const sg_table_t *table)
{
    if (!sg_core_idle(c) || (table == 0) || !sg_table_valid(table->toggle_ticks, table->count)
        || (sg_table_crc(table->toggle_ticks, table->count) != table->crc)) {
        return false;
    }
    c->table = table;
    c->learned_hold_ticks = 0u;
    c->maneuvers_learned = 0u;
    c->last_hold_ticks = 0u;
    return true;
}

void sg_core_abort(sg_core_t *c)
{
    sg_lockout(c);
}

uint32_t sg_core_learned_hold_ticks(const sg_core_t *c)
{
    return c->learned_hold_ticks;
}

uint32_t sg_core_remaining_to_release_ticks(const sg_core_t *c)
{
    uint32_t held;
    if ((c->state != SG_PRESSED) || !c->shaped_maneuver || (c->learned_hold_ticks == 0u)) {
        return 0u;
    }
    held = c->now - c->press_tick;
    return (held < c->learned_hold_ticks) ? (c->learned_hold_ticks - held) : 0u;
}

static uint16_t sg_crc_byte(uint16_t crc, uint8_t byte)
{
    uint8_t bit;
    crc ^= (uint16_t)((uint16_t)byte << 8);
    for (bit = 0u; bit < 8u; bit++) {
        crc = ((crc & 0x8000u) != 0u) ? (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u)
                                      : (uint16_t)(crc << 1);
    }
    return crc;
}

uint16_t sg_table_crc(const uint32_t *toggle_ticks, uint16_t count)
{
    uint16_t crc = 0xFFFFu;
    uint16_t i;
    uint8_t shift;
    crc = sg_crc_byte(crc, (uint8_t)(count & 0xFFu));
    crc = sg_crc_byte(crc, (uint8_t)(count >> 8));
    for (i = 0u; i < count; i++) {
        for (shift = 0u; shift < 32u; shift += 8u) {
            crc = sg_crc_byte(crc, (uint8_t)((toggle_ticks[i] >> shift) & 0xFFu));
        }
    }
    return crc;
}

bool sg_table_valid(const uint32_t *toggle_ticks, uint16_t count)
{
    uint16_t i;
    if ((toggle_ticks == 0) || (count == 0u) || ((count & 1u) == 0u)
        || (count > SG_TABLE_CAPACITY) || (toggle_ticks[0] != 0u)
        || (toggle_ticks[count - 1u] >= 0x80000000u)) {
        return false;
    }
    for (i = 1u; i < count; i++) {
        if (toggle_ticks[i] <= toggle_ticks[i - 1u]) {
            return false;
        }
    }
    return true;
}
