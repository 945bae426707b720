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
    uint16_t n = c->maneuvers_learned;
    if (n < UINT16_MAX) {
        n++;
        c->maneuvers_learned = n;
    }
    if (n > SG_LEARN_WINDOW) {
        n = SG_LEARN_WINDOW;
    }
    c->last_hold_ticks = hold_ticks;
    c->learned_hold_ticks += (uint32_t)((int32_t)(hold_ticks - c->learned_hold_ticks) / (int32_t)n);
}

/* The maneuver is over on this tick: relays open, the dead time starts. */
static sg_state_t sg_standstill(sg_core_t *c, uint32_t now)
{
    c->standstill_tick = now;
    c->learn_pending = c->shaped_maneuver;
    return SG_DEAD_TIME;
}

/* Press from standstill: the press transition's first toggle (t_0 = 0) is executed on this
 * very tick, so run goes ON now. Unshaped: run = joystick, p = 1 until the release. */
static void sg_core_on_press(sg_core_t *c, uint32_t now, bool fwd, bool shaped)
{
    c->state = SG_PRESSED;
    c->dir_is_fwd = fwd;
    c->shaped_maneuver = shaped;
    c->press_tick = now;
    c->release_tick = now;
    c->press_idx = shaped ? 1u : c->table->count;   /* unshaped: no press transition */
    c->release_idx = 0u;
    c->press_next_tick = (shaped && (c->table->count > 1u)) ? (now + c->table->toggle_ticks[1])
                                                             : (now + (uint32_t)INT32_MAX);
    c->p_bit = true;
    c->r_bit = false;
    c->release_requested = false;
}

/* The joystick left the maneuver's direction. */
static sg_state_t sg_core_on_release(sg_core_t *c, uint32_t now)
{
    const sg_table_t *table = c->table;
    const uint32_t min_hold = table->min_safe_hold_ticks;
    c->release_requested = true;
    if (!c->shaped_maneuver) {
        c->r_bit = true;       /* unshaped: run follows the joystick */
        return sg_standstill(c, now);
    }
    if ((uint32_t)(now - c->press_tick) < min_hold) {
        /* Early release: deferred to the shortest hold that keeps p - r in {0,1}. */
        c->release_tick = c->press_tick + min_hold;
        c->release_next_tick = c->release_tick;
    } else {
        /* The release transition's first toggle (t_0 = 0) is executed on this very tick. */
        c->release_tick = now;
        c->r_bit = true;
        c->release_idx = 1u;
        if (table->count <= 1u) {
            return sg_standstill(c, now);
        }
        c->release_next_tick = now + table->toggle_ticks[1];
    }
    return SG_RELEASING;
}

/* Standstill states (IDLE, DEAD_TIME, LOCKOUT): learn the last hold, leave LOCKOUT on
 * neutral, wait out the dead time, accept a press. Run and direction stay off this tick.
 * joy: 1 = forward, 2 = reverse, 0 or 3 = neutral. */
static void sg_core_on_standstill(sg_core_t *c, uint32_t now, uint8_t joy, bool shaped)
{
    const sg_state_t st = c->state;
    if (c->learn_pending) {
        c->learn_pending = false;
        sg_learn(c, c->release_tick - c->press_tick);
    }
    if (st == SG_LOCKOUT) {
        if ((joy == 0u) || (joy == 3u)) {
            c->standstill_tick = now;
            c->state = SG_DEAD_TIME;
        }
        return;
    }
    if ((st == SG_DEAD_TIME) && ((uint32_t)(now - c->standstill_tick) >= c->dead_time_ticks)) {
        c->state = SG_IDLE;
    }
    if (((joy == 1u) || (joy == 2u))
        && ((c->state == SG_IDLE) || ((joy == 1u) == c->dir_is_fwd))) {
        sg_core_on_press(c, now, joy == 1u, shaped);   /* a reversal waits out the dead time */
    }
}

sg_outputs_t sg_core_tick(sg_core_t *c, sg_inputs_t in)
{
    sg_outputs_t out = { false, false, false };
    const uint32_t now = c->now + 1u;
    const sg_state_t st = c->state;
    c->now = now;

    if (!in.safety_ok) {
        sg_lockout(c);
        return out;
    }
    if ((st == SG_PRESSED) || (st == SG_RELEASING)) {
        sg_state_t next = st;
        const bool fwd = c->dir_is_fwd;
        if ((st == SG_PRESSED) && ((in.joy_fwd != fwd) || (in.joy_rev == fwd))) {
            next = sg_core_on_release(c, now);
        }
        if (sg_due(now, c->press_next_tick)) {
            const sg_table_t *table = c->table;
            const uint16_t i = c->press_idx;
            c->press_next_tick = now + (uint32_t)INT32_MAX;
            if (i < table->count) {
                c->p_bit = !c->p_bit;
                c->press_idx = (uint16_t)(i + 1u);
                if ((uint16_t)(i + 1u) < table->count) {
                    c->press_next_tick = c->press_tick + table->toggle_ticks[i + 1u];
                }
            }
        }
        if ((next == SG_RELEASING) && sg_due(now, c->release_next_tick)) {
            const sg_table_t *table = c->table;
            const uint16_t i = (uint16_t)(c->release_idx + 1u);
            c->r_bit = !c->r_bit;
            c->release_idx = i;
            if (i < table->count) {
                c->release_next_tick = c->release_tick + table->toggle_ticks[i];
            } else {
                next = sg_standstill(c, now);
            }
        }
        c->state = next;
        if (next == SG_DEAD_TIME) {
            return out;
        }
        out.run = (c->p_bit != c->r_bit);
        out.dir_fwd = fwd;
        out.dir_rev = !fwd;
        return out;
    }
    {
        const uint8_t joy = (uint8_t)((in.joy_fwd ? 1u : 0u) | (in.joy_rev ? 2u : 0u));
        sg_core_on_standstill(c, now, joy, in.shaped);
    }
    if (c->state == SG_PRESSED) {
        out.run = true;
        out.dir_fwd = c->dir_is_fwd;
        out.dir_rev = !c->dir_is_fwd;
    }
    return out;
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
    c->press_next_tick = 0u;
    c->release_next_tick = 0u;
    c->learn_pending = false;
}

uint32_t sg_core_sizeof(void)
{
    return (uint32_t)sizeof(sg_core_t);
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
    c->learn_pending = false;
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
