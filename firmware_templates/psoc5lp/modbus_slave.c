/*
 * modbus_slave.c - Modbus RTU slave of the operator panel (docs/modbus.md). See modbus_slave.h
 * for the split between the main loop and the tick ISR.
 *
 * Frame: ADDRESS FUNCTION DATA CRC(lo, hi), CRC-16/MODBUS (poly 0xA001 reflected, init
 * 0xFFFF, low byte first), delimited by >= 3.5 characters of silence. Requests to another
 * address and broadcasts (address 0) are never answered and never executed: a panel on a
 * multi-drop line must not change every controller at once. A bad CRC drops the frame.
 *
 * One file, a little over the ~500-line guideline on purpose: it is one request/response path
 * (frame -> function -> register map or guarded write -> reply) over one reply buffer and one
 * snapshot of the core, and the register map (register_value) is the larger half of it;
 * splitting it off would make the reply state and the snapshot external for no second user.
 */
#include "modbus_slave.h"

#include "project.h"        /* the UART component API of MODBUS_UART_INSTANCE */
#include "shaper_tick.h"    /* SG_TICK_US, sg_default_table (not the table's header) */
#include "bench_version.h"  /* BENCH_FW_MAJOR/MINOR */
#include "modbus_config.h"  /* rendered: instance, address, baud, t3.5, register map */

#define MB_CAT_(a, b) a##_##b
#define MB_CAT(a, b) MB_CAT_(a, b)
#define MB_UART(fn) MB_CAT(MODBUS_UART_INSTANCE, fn)

#define MB_FC_READ_HOLDING 0x03u
#define MB_FC_READ_INPUT 0x04u
#define MB_FC_WRITE_SINGLE 0x06u
#define MB_FC_WRITE_MULTIPLE 0x10u
#define MB_EXC_ILLEGAL_FUNCTION 0x01u
#define MB_EXC_ILLEGAL_ADDRESS 0x02u
#define MB_EXC_ILLEGAL_VALUE 0x03u
#define MB_EXC_DEVICE_FAILURE 0x04u
#define MB_MAX_READ 125u
#define MB_MAX_WRITE 123u
#define MB_U16_MAX 0xFFFFu

/* Mode masks for the tick ISR, one aligned halfword so that it reads both at once:
 * in = (in & low byte) | high byte. */
#define MB_MASKS(and_, or_) ((uint16_t)((uint16_t)(and_) | (uint16_t)((uint16_t)(or_) << 8)))

/* ---- state ------------------------------------------------------------------------- */

static uint8_t rx_frame[MODBUS_MAX_FRAME];
static uint16_t rx_len;
static bool rx_overrun;             /* this frame lost bytes: drop it */
static uint32_t rx_last_tick;
static uint8_t tx_frame[MODBUS_MAX_FRAME];
static bool table_fault;
static uint16_t frames_ok;
static uint16_t frames_bad;
static uint8_t mode_select;          /* MB_MODE_* */
static uint16_t segment_reg = MB_NO_SEGMENT;
static uint16_t hoist_reg = MB_NO_HOIST_READING;

/* Written by the tick ISR only (main loop reads halfwords: atomic on Cortex-M3). */
static volatile uint16_t isr_maneuvers;
static volatile uint16_t isr_estops;
static volatile uint8_t isr_last_in;
static uint8_t isr_prev_state;
static uint8_t isr_prev_safe;
/* Counter bases: "clear counters" moves these instead of writing the ISR's counters. */
static uint16_t base_maneuvers;
static uint16_t base_estops;
static volatile uint16_t lost_ticks;
static uint16_t base_lost;
/* Written by the main loop only. */
static volatile uint16_t isr_masks = MB_MASKS(0xFFu, 0u);

/* One consistent copy of what the status registers are made of. */
typedef struct {
    uint32_t now;
    uint8_t state;
    bool press_done;
    bool shaped;
    uint8_t out_bits;
    uint32_t press_tick;
    uint32_t release_tick;
    uint32_t learned;
    uint32_t last_hold;
    uint32_t min_safe_hold;
    uint32_t duration;              /* last toggle instant of the active table */
    bool default_table;
    uint16_t crc;
    uint16_t count;
} mb_snapshot_t;

/* ---- helpers ----------------------------------------------------------------------- */

static uint16_t crc16_modbus(const uint8_t *p, uint16_t n)
{
    uint16_t crc = 0xFFFFu;
    uint16_t i;
    uint8_t bit;
    for (i = 0u; i < n; i++) {
        crc ^= p[i];
        for (bit = 0u; bit < 8u; bit++) {
            crc = ((crc & 1u) != 0u) ? (uint16_t)((crc >> 1) ^ 0xA001u) : (uint16_t)(crc >> 1);
        }
    }
    return crc;
}

static uint16_t get_be16(const uint8_t *p)
{
    return (uint16_t)((uint16_t)((uint16_t)p[0] << 8) | p[1]);
}

static void put_be16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v >> 8);
    p[1] = (uint8_t)(v & 0xFFu);
}

/* Ticks -> milliseconds, saturating at 65535 (the registers' unit whatever the tick). */
static uint16_t ticks_ms(uint32_t ticks)
{
    uint32_t ms;
#if (SG_TICK_US % 1000u) == 0u
    /* a whole number of milliseconds per tick (the usual 1 ms): no division at run time */
    if (ticks > (uint32_t)MB_U16_MAX / (SG_TICK_US / 1000u)) {
        return MB_U16_MAX;
    }
    ms = ticks * (SG_TICK_US / 1000u);
#else
    if (ticks > 0xFFFFFFFFu / SG_TICK_US) {
        return MB_U16_MAX;
    }
    ms = (ticks * SG_TICK_US) / 1000u;
#endif
    return (ms > MB_U16_MAX) ? (uint16_t)MB_U16_MAX : (uint16_t)ms;
}

/* The core's fields between two equal reads of its tick counter (modbus_slave.h). Tries a
 * few times; a main loop preempted by a tick on every try is so slow that the stale copy of
 * the last try (one tick old at most) is still a state the core had. */
static void snapshot(const sg_core_t *core, mb_snapshot_t *s)
{
    const volatile sg_core_t *c = core;
    uint8_t tries;
    for (tries = 0u; tries < 4u; tries++) {
        const uint32_t t0 = c->now;
        const sg_table_t *table = c->table;
        s->state = (uint8_t)c->state;
        s->press_done = (c->press_at == c->ticks_end);
        s->shaped = c->shaped_maneuver;
        s->out_bits = ((s->state == (uint8_t)SG_PRESSED) || (s->state == (uint8_t)SG_RELEASING))
                      ? (uint8_t)(c->dir_out | ((uint32_t)(c->press_at - c->release_at) & SG_OUT_RUN))
                      : 0u;
        s->press_tick = c->press_tick;
        s->release_tick = c->release_tick;
        s->learned = c->learned_hold_ticks;
        s->last_hold = c->last_hold_ticks;
        s->min_safe_hold = c->min_safe_hold_ticks;
        s->duration = *(c->ticks_end - 1);
        s->default_table = (table == &sg_default_table);
        s->crc = table->crc;
        s->count = table->count;
        s->now = c->now;
        if (s->now == t0) {
            return;
        }
    }
}

static uint8_t state_register(const mb_snapshot_t *s)
{
    if (table_fault) {
        return MB_STATE_FAULT;
    }
    switch (s->state) {
    case SG_PRESSED:
        return s->press_done ? MB_STATE_HOLDING : MB_STATE_PRESSING;
    case SG_RELEASING:
        return MB_STATE_RELEASING;
    case SG_LOCKOUT:
        return MB_STATE_LOCKOUT;
    default:
        return MB_STATE_IDLE;
    }
}

static uint32_t max_u32(uint32_t a, uint32_t b)
{
    return (a > b) ? a : b;
}

/* The value of register addr (status registers from the snapshot). */
static uint16_t register_value(const mb_snapshot_t *s, uint16_t addr)
{
    const uint32_t held = s->now - s->press_tick;
    const bool holding_shaped = (s->state == (uint8_t)SG_PRESSED) && s->shaped && !table_fault;
    const bool cue_now = holding_shaped && (s->learned != 0u) && (held >= s->learned);
    uint16_t v = 0u;
    switch (addr) {
    case MB_REG_STATE:
        v = state_register(s);
        break;
    case MB_REG_FLAGS: {
        const uint8_t in = isr_last_in;
        uint16_t f = 0u;
        f |= ((in & SG_IN_SAFETY_OK) != 0u) ? MB_FLAG_SAFETY_OK : 0u;
        f |= cue_now ? MB_FLAG_RELEASE_NOW : 0u;
        f |= s->shaped ? MB_FLAG_MANEUVER_SHAPED : 0u;
        f |= ((in & SG_IN_SHAPED) != 0u) ? MB_FLAG_MODE_INPUT_SHAPED : 0u;
        f |= ((s->out_bits & SG_OUT_RUN) != 0u) ? MB_FLAG_RUN : 0u;
        f |= ((s->out_bits & SG_OUT_DIR_FWD) != 0u) ? MB_FLAG_DIR_FWD : 0u;
        f |= ((s->out_bits & SG_OUT_DIR_REV) != 0u) ? MB_FLAG_DIR_REV : 0u;
        f |= (s->learned != 0u) ? MB_FLAG_LEARNED_VALID : 0u;
        f |= (mode_select != MB_MODE_MODE_INPUT) ? MB_FLAG_MODE_FORCED : 0u;
        f |= (s->state == (uint8_t)SG_DEAD_TIME) ? MB_FLAG_DEAD_TIME : 0u;
        v = f;
        break;
    }
    case MB_REG_LEARNED_S:
        v = ticks_ms(s->learned);
        break;
    case MB_REG_REMAINING_S:
        if (holding_shaped) {
            /* release at the cue (or now, if it has passed), deferred to the min safe hold */
            const uint32_t release = max_u32(max_u32(s->learned, held), s->min_safe_hold);
            v = ticks_ms(release - held + s->duration);
        } else if ((s->state == (uint8_t)SG_RELEASING) && !table_fault) {
            const int32_t left = (int32_t)(s->release_tick + s->duration - s->now);
            v = ticks_ms((left > 0) ? (uint32_t)left : 0u);
        }
        break;
    case MB_REG_RELEASE_CUE:
        if (holding_shaped && (s->learned > held)) {
            v = ticks_ms(s->learned - held);
        }
        break;
    case MB_REG_RELEASE_NOW:
        v = cue_now ? 1u : 0u;
        break;
    case MB_REG_LAST_HOLD_S:
        v = ticks_ms(s->last_hold);
        break;
    case MB_REG_MANEUVERS:
        v = (uint16_t)(isr_maneuvers - base_maneuvers);
        break;
    case MB_REG_ESTOPS:
        v = (uint16_t)(isr_estops - base_estops);
        break;
    case MB_REG_LOST_TICKS:
        v = (uint16_t)(lost_ticks - base_lost);
        break;
    case MB_REG_TABLE_ID:
        v = s->default_table ? 0u : 1u;
        break;
    case MB_REG_TABLE_CRC:
        v = s->crc;
        break;
    case MB_REG_TABLE_COUNT:
        v = s->count;
        break;
    case MB_REG_SEGMENT:
        v = segment_reg;
        break;
    case MB_REG_HOIST_MM:
        v = hoist_reg;
        break;
    case MB_REG_FALLBACK_IN_USE:
        v = (segment_reg == 0u) ? 1u : 0u;     /* segment 0 is the fallback command */
        break;
    case MB_REG_TICK_US:
        v = (SG_TICK_US > MB_U16_MAX) ? (uint16_t)MB_U16_MAX : (uint16_t)SG_TICK_US;
        break;
    case MB_REG_FIRMWARE_VERSION:
        v = (uint16_t)((BENCH_FW_MAJOR * 256u) + BENCH_FW_MINOR);
        break;
    case MB_REG_MAP_VERSION:
        v = MODBUS_MAP_VERSION;
        break;
    case MB_REG_MODE_SELECT:
        v = mode_select;
        break;
    default:                         /* MB_REG_COMMAND reads 0 */
        break;
    }
    return v;
}

/* ---- writes: only the parameter block, never motion, never the safety input --------- */

static bool writable(uint16_t addr)
{
    return (addr >= MODBUS_STATUS_COUNT) && (addr < MODBUS_REGISTER_COUNT);
}

static bool value_ok(uint16_t addr, uint16_t value)
{
    if (addr == MB_REG_COMMAND) {
        return value <= MB_CMD_CLEAR_COUNTERS;
    }
    return value <= MB_MODE_UNSHAPED;   /* MB_REG_MODE_SELECT */
}

/* 0, or the exception: a learned-time reset or a mode change while a maneuver runs is
 * refused (04), so that the operator's cue and the latched mode never change mid-move. */
static uint8_t apply(sg_core_t *core, uint16_t addr, uint16_t value)
{
    if (addr == MB_REG_COMMAND) {
        if (value == MB_CMD_RESET_LEARNED) {
            uint8_t ok;
            const uint8 saved = CyEnterCriticalSection();   /* a few instructions */
            ok = sg_core_idle(core) ? 1u : 0u;
            if (ok != 0u) {
                core->learned_hold_ticks = 0u;
                core->maneuvers_learned = 0u;
            }
            CyExitCriticalSection(saved);
            return (ok != 0u) ? 0u : MB_EXC_DEVICE_FAILURE;
        }
        if (value == MB_CMD_CLEAR_COUNTERS) {
            base_maneuvers = isr_maneuvers;
            base_estops = isr_estops;
            base_lost = lost_ticks;
        }
        return 0u;
    }
    if (value != mode_select) {
        if (!sg_core_idle(core)) {   /* state is one aligned word */
            return MB_EXC_DEVICE_FAILURE;
        }
        mode_select = (uint8_t)value;
        isr_masks = (value == MB_MODE_SHAPED) ? MB_MASKS((uint8_t)~SG_IN_SHAPED, SG_IN_SHAPED)
                    : (value == MB_MODE_UNSHAPED) ? MB_MASKS((uint8_t)~SG_IN_SHAPED, 0u)
                    : MB_MASKS(0xFFu, 0u);
    }
    return 0u;
}

/* ---- request handling -------------------------------------------------------------- */

static void send(uint16_t n)
{
    const uint16_t crc = crc16_modbus(tx_frame, n);
    tx_frame[n] = (uint8_t)(crc & 0xFFu);
    tx_frame[n + 1u] = (uint8_t)(crc >> 8);
    MB_UART(PutArray)(tx_frame, (uint8)(n + 2u));
}

static void send_exception(uint8_t fc, uint8_t code)
{
    tx_frame[0] = MODBUS_SLAVE_ADDRESS;
    tx_frame[1] = (uint8_t)(fc | 0x80u);
    tx_frame[2] = code;
    send(3u);
}

static void read_registers(sg_core_t *core, uint8_t fc, const uint8_t *f, uint16_t n)
{
    mb_snapshot_t s;
    uint16_t start, qty, i;
    if (n != 8u) {
        send_exception(fc, MB_EXC_ILLEGAL_VALUE);
        return;
    }
    start = get_be16(&f[2]);
    qty = get_be16(&f[4]);
    if ((qty == 0u) || (qty > MB_MAX_READ)) {
        send_exception(fc, MB_EXC_ILLEGAL_VALUE);
        return;
    }
    if ((start >= MODBUS_REGISTER_COUNT) || (qty > (uint16_t)(MODBUS_REGISTER_COUNT - start))) {
        send_exception(fc, MB_EXC_ILLEGAL_ADDRESS);
        return;
    }
    snapshot(core, &s);
    tx_frame[0] = MODBUS_SLAVE_ADDRESS;
    tx_frame[1] = fc;
    tx_frame[2] = (uint8_t)(2u * qty);
    for (i = 0u; i < qty; i++) {
        put_be16(&tx_frame[3u + 2u * i], register_value(&s, (uint16_t)(start + i)));
    }
    send((uint16_t)(3u + 2u * qty));
}

static void write_single(sg_core_t *core, const uint8_t *f, uint16_t n)
{
    uint16_t addr, value, i;
    uint8_t exc;
    if (n != 8u) {
        send_exception(MB_FC_WRITE_SINGLE, MB_EXC_ILLEGAL_VALUE);
        return;
    }
    addr = get_be16(&f[2]);
    value = get_be16(&f[4]);
    if (!writable(addr)) {
        send_exception(MB_FC_WRITE_SINGLE, MB_EXC_ILLEGAL_ADDRESS);
        return;
    }
    if (!value_ok(addr, value)) {
        send_exception(MB_FC_WRITE_SINGLE, MB_EXC_ILLEGAL_VALUE);
        return;
    }
    exc = apply(core, addr, value);
    if (exc != 0u) {
        send_exception(MB_FC_WRITE_SINGLE, exc);
        return;
    }
    for (i = 0u; i < 6u; i++) {      /* the echo of the request */
        tx_frame[i] = f[i];
    }
    send(6u);
}

static void write_multiple(sg_core_t *core, const uint8_t *f, uint16_t n)
{
    uint16_t start, qty, i;
    if (n < 9u) {
        send_exception(MB_FC_WRITE_MULTIPLE, MB_EXC_ILLEGAL_VALUE);
        return;
    }
    start = get_be16(&f[2]);
    qty = get_be16(&f[4]);
    if ((qty == 0u) || (qty > MB_MAX_WRITE) || (f[6] != 2u * qty) || (n != (uint16_t)(9u + 2u * qty))) {
        send_exception(MB_FC_WRITE_MULTIPLE, MB_EXC_ILLEGAL_VALUE);
        return;
    }
    for (i = 0u; i < qty; i++) {     /* all or nothing: every address, then every value */
        if (!writable((uint16_t)(start + i)) || ((uint16_t)(start + i) < start)) {
            send_exception(MB_FC_WRITE_MULTIPLE, MB_EXC_ILLEGAL_ADDRESS);
            return;
        }
    }
    for (i = 0u; i < qty; i++) {
        if (!value_ok((uint16_t)(start + i), get_be16(&f[7u + 2u * i]))) {
            send_exception(MB_FC_WRITE_MULTIPLE, MB_EXC_ILLEGAL_VALUE);
            return;
        }
    }
    if (!sg_core_idle(core)) {       /* every write of the block is idle-only but "clear" */
        for (i = 0u; i < qty; i++) {
            const uint16_t a = (uint16_t)(start + i);
            const uint16_t v = get_be16(&f[7u + 2u * i]);
            if (((a == MB_REG_COMMAND) && (v == MB_CMD_RESET_LEARNED))
                || ((a == MB_REG_MODE_SELECT) && (v != mode_select))) {
                send_exception(MB_FC_WRITE_MULTIPLE, MB_EXC_DEVICE_FAILURE);
                return;
            }
        }
    }
    for (i = 0u; i < qty; i++) {
        const uint8_t exc = apply(core, (uint16_t)(start + i), get_be16(&f[7u + 2u * i]));
        if (exc != 0u) {             /* a press between the check and here */
            send_exception(MB_FC_WRITE_MULTIPLE, exc);
            return;
        }
    }
    tx_frame[0] = MODBUS_SLAVE_ADDRESS;
    tx_frame[1] = MB_FC_WRITE_MULTIPLE;
    put_be16(&tx_frame[2], start);
    put_be16(&tx_frame[4], qty);
    send(6u);
}

/* A frame delimited by silence. */
static void on_frame(sg_core_t *core, const uint8_t *f, uint16_t n)
{
    if ((n < 4u) || (crc16_modbus(f, (uint16_t)(n - 2u))
                     != (uint16_t)((uint16_t)f[n - 2u] | (uint16_t)((uint16_t)f[n - 1u] << 8)))) {
        frames_bad++;
        return;
    }
    if (f[0] != MODBUS_SLAVE_ADDRESS) {
        return;                      /* another slave's, or a broadcast (address 0) */
    }
    frames_ok++;
    switch (f[1]) {
    case MB_FC_READ_HOLDING:
    case MB_FC_READ_INPUT:
        read_registers(core, f[1], f, n);
        break;
    case MB_FC_WRITE_SINGLE:
        write_single(core, f, n);
        break;
    case MB_FC_WRITE_MULTIPLE:
        write_multiple(core, f, n);
        break;
    default:
        send_exception(f[1], MB_EXC_ILLEGAL_FUNCTION);
        break;
    }
}

void modbus_slave_poll(sg_core_t *core)
{
    const uint32_t now = ((const volatile sg_core_t *)core)->now;
    uint8_t budget = MODBUS_POLL_MAX_BYTES;
    const uint8_t status = MB_UART(ReadRxStatus)();
    if ((status & (MB_UART(RX_STS_SOFT_BUFF_OVER) | MB_UART(RX_STS_OVERRUN))) != 0u) {
        rx_overrun = true;
    }
    while ((budget > 0u) && (MB_UART(GetRxBufferSize)() > 0u)) {
        /* ReadRxData: 0x00 is data */
        const uint8_t b = MB_UART(ReadRxData)();
        if (rx_len < MODBUS_MAX_FRAME) {
            rx_frame[rx_len] = b;
            rx_len++;
        } else {
            rx_overrun = true;       /* longer than any RTU frame: garbage */
        }
        rx_last_tick = now;
        budget--;
    }
    if ((rx_len != 0u) && ((uint32_t)(now - rx_last_tick) >= MODBUS_SILENCE_TICKS)) {
        if (rx_overrun) {
            frames_bad++;
        } else {
            on_frame(core, rx_frame, rx_len);
        }
        rx_len = 0u;
        rx_overrun = false;
    }
}

/* ---- tick ISR hook: O(1) ------------------------------------------------------------ */

uint8_t modbus_slave_tick_inputs(const sg_core_t *core, uint8_t in_bits)
{
    const uint8_t st = (uint8_t)core->state;
    const uint8_t safe = (uint8_t)(in_bits & SG_IN_SAFETY_OK);
    const uint16_t masks = isr_masks;
    if (st != isr_prev_state) {
        if (st == (uint8_t)SG_PRESSED) {
            isr_maneuvers = (uint16_t)(isr_maneuvers + 1u);
        }
        isr_prev_state = st;
    }
    if (safe != isr_prev_safe) {
        if (safe == 0u) {
            isr_estops = (uint16_t)(isr_estops + 1u);
        }
        isr_prev_safe = safe;
    }
    isr_last_in = in_bits;
    return (uint8_t)((in_bits & (uint8_t)masks) | (uint8_t)(masks >> 8));
}

void modbus_slave_set_segment(uint8_t segment)
{
    segment_reg = segment;
}

void modbus_slave_set_hoist(uint32_t hoist_mm, bool reading_ok)
{
    if (!reading_ok) {
        hoist_reg = MB_NO_HOIST_READING;
    } else {
        hoist_reg = (hoist_mm >= (uint32_t)(MB_NO_HOIST_READING - 1u))
                    ? (uint16_t)(MB_NO_HOIST_READING - 1u) : (uint16_t)hoist_mm;
    }
}

void modbus_slave_add_lost_ticks(uint16_t n)
{
    lost_ticks = (uint16_t)(lost_ticks + n);
}

void modbus_slave_init(sg_core_t *core, bool table_ok)
{
    rx_len = 0u;
    rx_overrun = false;
    rx_last_tick = core->now;
    table_fault = !table_ok;
    frames_ok = 0u;
    frames_bad = 0u;
    mode_select = MB_MODE_MODE_INPUT;
    isr_masks = MB_MASKS(0xFFu, 0u);
    isr_maneuvers = 0u;
    isr_estops = 0u;
    isr_last_in = SG_IN_SAFETY_OK;
    isr_prev_state = (uint8_t)core->state;
    isr_prev_safe = SG_IN_SAFETY_OK;
    base_maneuvers = 0u;
    base_estops = 0u;
    lost_ticks = 0u;
    base_lost = 0u;
    segment_reg = MB_NO_SEGMENT;
    hoist_reg = MB_NO_HOIST_READING;
    MB_UART(Start)();
}

uint16_t modbus_slave_frames_ok(void)
{
    return frames_ok;
}

uint16_t modbus_slave_frames_bad(void)
{
    return frames_bad;
}
