/*
 * bench_tick.c - the bench link's side that runs in the tick ISR, and the state it shares
 * with the main loop: the mailbox (one request at a time), the bench stand-ins for the
 * joystick and the arm switch, the status snapshot and the trace ring of the last maneuver.
 * Kept apart because everything here is on the tick ISR's budget (O(1), measured by
 * `shapegen build`), while the rest of the link is main-loop work of any length.
 */
#include "bench_internal.h"

/* Mailbox main loop -> tick ISR (bench_internal.h says the hand-over order). */
volatile uint8_t bench_mbox_req;
volatile uint8_t bench_mbox_done;
volatile uint8_t bench_mbox_result;
const sg_table_t *volatile bench_mbox_table;

volatile bool bench_fwd;
volatile bool bench_rev;
volatile bool bench_armed;

volatile bench_snapshot_t bench_snap;

/* Trace ring of the last maneuver: written by the tick ISR, read by the main loop. */
typedef struct {
    uint32_t tick;   /* relative to the maneuver's press tick */
    uint8_t bits;    /* run | dir_fwd << 1 | dir_rev << 2 */
} bench_edge_t;
static volatile bench_edge_t trace[BENCH_TRACE_CAPACITY];
static volatile uint16_t trace_count;
static volatile uint16_t trace_dropped;
static volatile uint16_t trace_gen;
static volatile uint32_t trace_press_tick;
static volatile uint32_t trace_release_tick;
static volatile uint8_t trace_mflags;   /* bit0: pressed, bit1: release seen */
static uint8_t trace_prev_bits;
static uint8_t trace_prev_state;

void bench_tick_init(const sg_core_t *core)
{
    bench_mbox_req = REQ_NONE;
    bench_mbox_done = 0u;
    bench_fwd = false;
    bench_rev = false;
    bench_armed = false;
    trace_count = 0u;
    trace_dropped = 0u;
    trace_gen = 0u;
    trace_mflags = 0u;
    trace_prev_bits = 0u;
    trace_prev_state = (uint8_t)core->state;
}

/* ---- trace read-back (main loop) --------------------------------------------------- */

void bench_cmd_trace_info(void)
{
    uint8_t pos = bench_reply_begin(OP_TRACE_INFO, R_OK);
    uint16_t gen;
    uint16_t count, dropped;
    uint32_t press, release;
    uint8_t mflags;
    do {   /* a consistent view: the ISR may start a new maneuver meanwhile */
        gen = trace_gen;
        count = trace_count;
        dropped = trace_dropped;
        press = trace_press_tick;
        release = trace_release_tick;
        mflags = trace_mflags;
    } while (gen != trace_gen);
    pos = bench_put_u16(pos, gen);
    pos = bench_put_u16(pos, count);
    pos = bench_put_u16(pos, dropped);
    pos = bench_put_u32(pos, press);
    pos = bench_put_u32(pos, release);
    pos = bench_put_u8(pos, mflags);
    bench_send_reply(pos);
}

void bench_cmd_trace_read(const uint8_t *arg, uint8_t n)
{
    uint16_t gen = trace_gen;
    uint16_t count = trace_count;   /* entries below count are complete (written first) */
    uint16_t index, k = 0u, i;
    uint8_t pos;
    if (n != 2u) {
        bench_send_reply(bench_reply_begin(OP_TRACE_READ, R_BAD_LENGTH));
        return;
    }
    index = bench_get_u16(arg);
    if (index < count) {
        k = (uint16_t)(count - index);
        k = (k > TRACE_CHUNK) ? (uint16_t)TRACE_CHUNK : k;
    }
    pos = bench_reply_begin(OP_TRACE_READ, (index <= count) ? (uint8_t)R_OK : (uint8_t)R_BAD_ARGUMENT);
    pos = bench_put_u16(pos, gen);
    pos = bench_put_u16(pos, index);
    pos = bench_put_u8(pos, (uint8_t)k);
    for (i = 0u; i < k; i++) {
        pos = bench_put_u32(pos, trace[index + i].tick);
        pos = bench_put_u8(pos, trace[index + i].bits);
    }
    if (gen != trace_gen) {
        /* A new maneuver began while reading: report the new generation with no entries;
         * the host restarts the read. */
        pos = bench_reply_begin(OP_TRACE_READ, R_OK);
        pos = bench_put_u16(pos, trace_gen);
        pos = bench_put_u16(pos, index);
        pos = bench_put_u8(pos, 0u);
    }
    bench_send_reply(pos);
}

/* ---- tick ISR hooks: O(1) ---------------------------------------------------------- */

static uint8_t isr_execute(sg_core_t *core, uint8_t physical, uint8_t req)
{
    const uint8_t joy = (uint8_t)(physical & SG_IN_JOY_MASK);
    bool deflected = (joy == SG_IN_JOY_FWD) || (joy == SG_IN_JOY_REV);
    switch (req) {
    case REQ_SNAPSHOT:
        bench_snap.state = (uint8_t)core->state;
        bench_snap.outputs = sg_core_output_bits(core);
        bench_snap.now = core->now;
        bench_snap.learned_hold = sg_core_learned_hold_ticks(core);
        bench_snap.maneuvers_learned = core->maneuvers_learned;
        bench_snap.last_hold = core->last_hold_ticks;
        bench_snap.remaining = sg_core_remaining_to_release_ticks(core);
        return R_OK;
    case REQ_COMMIT:
        /* O(1): the main loop verified shape and CRC (sg_core_verify_table, bench_cmd_commit);
         * the swap activates only that verified candidate, and only when idle. */
        if (!sg_core_idle(core)) {
            return R_NOT_IDLE;
        }
        return sg_core_set_table(core, bench_mbox_table) ? (uint8_t)R_OK : (uint8_t)R_INVALID_TABLE;
    case REQ_ARM:
        bench_armed = true;
        return R_OK;
    case REQ_DISARM:
        bench_armed = false;
        bench_fwd = false;             /* a bench press ends as a release, not an abort */
        bench_rev = false;
        return R_OK;
    case REQ_PRESS_FWD:
    case REQ_PRESS_REV:
        if (!bench_armed) {
            return R_NOT_ARMED;
        }
        if (deflected) {
            return R_JOYSTICK_ACTIVE;
        }
        if (core->state == SG_LOCKOUT) {
            return R_LOCKED_OUT;
        }
        bench_fwd = (req == REQ_PRESS_FWD);
        bench_rev = (req == REQ_PRESS_REV);
        return R_OK;
    case REQ_RELEASE:
        bench_fwd = false;
        bench_rev = false;
        return R_OK;
    case REQ_ABORT:
        sg_core_abort(core);           /* run off on this tick; locked out until neutral */
        bench_fwd = false;
        bench_rev = false;
        bench_armed = false;
        return R_OK;
    default:
        return R_UNKNOWN_OPCODE;
    }
}

uint8_t bench_link_tick_inputs(sg_core_t *core, uint8_t physical_bits)
{
    uint8_t req = bench_mbox_req;
    uint8_t in = physical_bits;
    if ((req != REQ_NONE) && (bench_mbox_done == 0u)) {
        bench_mbox_result = isr_execute(core, physical_bits, req);
        bench_mbox_done = 1u;
    }
    if (bench_fwd) {
        in = (uint8_t)(in | SG_IN_JOY_FWD);
    }
    if (bench_rev) {
        in = (uint8_t)(in | SG_IN_JOY_REV);
    }
    return in;
}

void bench_link_tick_outputs(const sg_core_t *core, uint8_t out_bits)
{
    uint8_t bits = (uint8_t)(out_bits & (SG_OUT_RUN | SG_OUT_DIR_FWD | SG_OUT_DIR_REV));
    uint8_t state = (uint8_t)core->state;
    bool moving_before = (trace_prev_state == (uint8_t)SG_PRESSED)
                         || (trace_prev_state == (uint8_t)SG_RELEASING);
    if ((state == (uint8_t)SG_PRESSED) && !moving_before) {
        /* A new maneuver: the ring restarts (O(1)); readers see the new generation. */
        trace_gen = (uint16_t)(trace_gen + 1u);
        trace_count = 0u;
        trace_dropped = 0u;
        trace_press_tick = core->press_tick;
        trace_release_tick = 0u;
        trace_mflags = 1u;
    }
    if ((state == (uint8_t)SG_RELEASING) && ((trace_mflags & 2u) == 0u)) {
        trace_release_tick = core->release_tick - trace_press_tick;
        trace_mflags = (uint8_t)(trace_mflags | 2u);
    }
    if (bits != trace_prev_bits) {
        uint16_t i = trace_count;
        if (i < BENCH_TRACE_CAPACITY) {
            trace[i].tick = core->now - trace_press_tick;
            trace[i].bits = bits;
            trace_count = (uint16_t)(i + 1u);   /* after the entry: readers see it whole */
        } else {
            trace_dropped = (uint16_t)(trace_dropped + 1u);
        }
        trace_prev_bits = bits;
    }
    trace_prev_state = state;
}
